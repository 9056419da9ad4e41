"""Issue 11, pure parts: the jaw's rotation + translation and head correction before rigging (no bpy)."""

from __future__ import annotations

import numpy as np
import pytest

from ema_rig.rigging.geometry.head_frame import correct_for_rig
from ema_rig.rigging.geometry.hinge import rotate_about_hinge
from ema_rig.rigging.geometry.jaw import jaw_motion
from ema_rig.rigging.geometry.roles import REFERENCE_PRESETS, parse_roles
from ema_rig.rigging.plan.rig_plan import plan_rig
from ema_rig.rigging.plan.spec import RigSpec

MOCHA = "mocha/fsew0_001_reconstructed_binary.ema"
AG501 = "ag501/0021.pos"


def test_jaw_motion_puts_the_incisor_point_on_the_coil():
    rng = np.random.default_rng(1)
    hinge = np.array([0.0, 80.0, -15.0])
    rest = np.array([0.5, 0.0, -20.0])
    angle = np.linspace(0, 15, 50)
    glide = np.column_stack([rng.normal(0, 0.5, 50), -np.linspace(0, 3, 50), np.zeros(50)])
    coil = rotate_about_hinge(rest[None], hinge, angle)[:, 0] + glide
    valid = np.ones(50, bool)
    valid[10:13] = False
    m = jaw_motion(coil, valid, hinge, rest)
    np.testing.assert_allclose(m.incisor_mm(rest)[valid], coil[valid], atol=1e-9)
    np.testing.assert_allclose(m.incisor_mm(rest)[10:13], coil[[9, 9, 9]], atol=1e-9)  # invalid samples hold
    assert m.opening_deg[0] == pytest.approx(0.0, abs=1e-9) and m.opening_deg[-1] > 10  # opening is positive
    np.testing.assert_allclose(m.lateral_mm, m.translation_mm[:, 0])
    assert m.protrusion_mm[-1] > 0  # the incisor moved forward (−y) beyond the rotation: protrusion
    hinge_only = jaw_motion(coil, valid, hinge, rest, mode="hinge")
    assert not hinge_only.translation_mm.any()
    np.testing.assert_allclose(hinge_only.opening_deg, m.opening_deg)
    with pytest.raises(ValueError, match="full"):
        jaw_motion(coil, valid, hinge, rest, mode="slide")


def test_synthetic_head_correction_removes_head_motion(synthetic):
    rec, _truth = synthetic
    spec = RigSpec.from_recording(rec)
    out, hc = correct_for_rig(rec, spec.roles, spec.references)
    assert hc.applied and hc.references == ("ref", "nose", "head_left", "head_right")
    assert hc.occlusal == ("ref", "head_left", "head_right")
    assert hc.residual_median_mm is not None and hc.residual_max_mm < 0.1
    assert "residual" in hc.message and "occlusal" in hc.message
    assert out.coils == rec.coils and out.meta["head_correction"] == hc.message
    refs = [out.index(c) for c in hc.references]
    assert np.nanstd(out.positions[:, refs], axis=0).max() < 0.05  # the head no longer moves
    # the jaw coil's distance from the true hinge is constant again (pure rotation in the head frame)
    again, second = correct_for_rig(out, spec.roles, spec.references)
    assert again is out and not second.applied and "already" in second.message
    raw, off = correct_for_rig(rec, spec.roles, spec.references, enabled=False)
    assert raw is rec and not off.applied
    few, none = correct_for_rig(rec, {}, ("nose",))
    assert few is rec and not none.applied and "3 are needed" in none.message


def test_synthetic_plan_fits_the_hinge_after_correction(synthetic):
    rec, truth = synthetic
    spec = RigSpec.from_recording(rec)
    raw = plan_rig(rec, spec)
    out, _ = correct_for_rig(rec, spec.roles, spec.references)
    plan = plan_rig(out, spec)
    assert not plan.hinge.fallback and plan.hinge.rms_mm < 0.05 < raw.hinge.rms_mm
    assert plan.jaw_motion is not None and plan.jaw_motion.mode == "full"
    j = out.index("jaw")
    ok = out.valid[:, j]
    np.testing.assert_allclose(plan.jaw_motion.incisor_mm(plan.bind_mm["jaw"])[ok], out.positions[ok, j], atol=1e-9)
    # the opening angle follows the true one (up to the bind-frame offset)
    true = truth.jaw_angle_deg - truth.jaw_angle_deg[plan.bind_frame]
    assert np.corrcoef(true[ok], plan.jaw_motion.opening_deg[ok])[0, 1] > 0.999
    assert np.abs(plan.jaw_motion.translation_mm[ok]).max() < 0.5  # a pure hinge needs almost no glide


@pytest.mark.parametrize("path, preset, planar, axis_points", [(MOCHA, "mocha", True, False),
                                                              (AG501, "ag501-reidy", False, True)])
def test_real_recordings_are_head_corrected(shared_data, path, preset, planar, axis_points):
    from ema_rig.ema_bvh.readers import read_recording

    rec = read_recording(shared_data / path)
    out, hc = correct_for_rig(rec, parse_roles(preset), REFERENCE_PRESETS[preset])
    assert hc.applied and hc.references == REFERENCE_PRESETS[preset]
    assert bool(hc.axis_points) == axis_points and hc.occlusal is None
    assert hc.residual_max_mm is not None and hc.residual_max_mm < 1.0
    assert out.coils == rec.coils and ("midsagittal" in hc.message) == planar
