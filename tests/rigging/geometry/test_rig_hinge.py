"""Jaw hinge: circle fit, fallback, angle convention (LOCKED_TRACK), rotation of mandible points."""

from __future__ import annotations

import numpy as np
import pytest

from ema_rig.ema_bvh.synth import synthetic_speaker
from ema_rig.rigging.geometry.hinge import (
    DEFAULT_HINGE_OFFSET_MM,
    fit_circle_yz,
    fit_hinge,
    jaw_angle,
    rotate_about_hinge,
)

CENTRE = np.array([1.5, 80.0, 20.0])


def _arc(radius=90.0, start_deg=200.0, span_deg=15.0, n=200, noise=0.0, seed=0):
    a = np.radians(np.linspace(start_deg, start_deg + span_deg, n))
    rng = np.random.default_rng(seed)
    pts = np.column_stack([CENTRE[0] + rng.normal(0, 0.3, n), CENTRE[1] + radius * np.cos(a),
                           CENTRE[2] + radius * np.sin(a)])
    return pts + rng.normal(0, noise, pts.shape) * [0, 1, 1]


def test_circle_recovered_noise_free():
    pts = _arc()
    fit = fit_hinge(pts)
    assert not fit.fallback and fit.reason == ""
    np.testing.assert_allclose(fit.center_mm[1:], CENTRE[1:], atol=0.1)
    assert fit.center_mm[0] == pytest.approx(pts[:, 0].mean())
    assert fit.radius_mm == pytest.approx(90.0, abs=0.05)
    assert fit.rms_mm < 1e-6
    assert fit.arc_deg == pytest.approx(15.0 * 0.98, abs=0.2)  # 1st-99th percentile of the sweep
    assert fit.n_samples == 200


def test_circle_with_noise_and_invalid_samples():
    pts = _arc(noise=0.1, span_deg=25.0)
    pts[::7] = np.nan
    valid = np.ones(len(pts), bool)
    valid[5] = False
    pts[5] = [0, 0, 0]  # garbage at an invalid sample must be ignored
    fit = fit_hinge(pts, valid)
    assert not fit.fallback
    np.testing.assert_allclose(fit.center_mm[1:], CENTRE[1:], atol=3.0)
    assert 0.05 < fit.rms_mm < 0.2
    assert np.isnan(fit.angle_deg[0]) and np.isnan(fit.angle_deg[5])


def test_circle_fit_rejects_collinear():
    with pytest.raises(ValueError, match="collinear"):
        fit_circle_yz(np.column_stack([np.arange(10.0), 2 * np.arange(10.0)]))
    centre, radius, rms = fit_circle_yz(np.array([[1.0, 0], [0, 1], [-1, 0], [0, -1]]) * 5 + [3, 4])
    np.testing.assert_allclose(centre, [3, 4], atol=1e-9)
    assert radius == pytest.approx(5.0) and rms < 1e-9


@pytest.mark.parametrize(
    ("pts", "reason"),
    [
        (_arc(span_deg=1.5), "only"),  # < 3 deg of arc
        (_arc(radius=20.0, span_deg=40.0), "radius"),  # too tight
        (_arc(radius=400.0, span_deg=5.0), "radius"),  # nearly straight
        (np.tile([0.0, 2.0, -15.0], (50, 1)), "degenerate"),  # no motion at all
        (_arc(n=5), "valid jaw samples"),
        (_arc(start_deg=-10.0, span_deg=20.0), "behind"),  # incisor behind the hinge
    ],
)
def test_fallback_on_degenerate_motion(pts, reason):
    ref = np.array([0.0, 0.0, 0.0])
    fit = fit_hinge(pts, reference_mm=ref)
    assert fit.fallback
    assert reason in fit.reason
    np.testing.assert_allclose(fit.center_mm[1:], DEFAULT_HINGE_OFFSET_MM[1:])
    assert np.isfinite(fit.angle_deg).all()


def test_fallback_without_reference_uses_closed_jaw():
    pts = _arc(span_deg=1.0)
    fit = fit_hinge(pts)
    closed = pts[np.argmax(pts[:, 2])]
    np.testing.assert_allclose(fit.center_mm[1:], closed[1:] + DEFAULT_HINGE_OFFSET_MM[1:])
    with pytest.raises(ValueError, match="no valid jaw samples"):
        fit_hinge(np.full((4, 3), np.nan))


def test_angle_sign_opening_is_positive():
    hinge = np.array([0.0, 80.0, 20.0])
    rest = np.array([0.0, 0.0, -10.0])  # incisor in front of and below the hinge
    opened = rotate_about_hinge(rest, hinge, np.array([0.0, 10.0]))
    assert opened[1, 0, 2] < rest[2]  # opening moves the incisor down
    rel = jaw_angle(opened[:, 0], hinge, rest)
    np.testing.assert_allclose(rel, [0.0, 10.0], atol=1e-9)
    absolute = jaw_angle(opened[:, 0], hinge)
    d = rest - hinge
    assert absolute[0] == pytest.approx(np.degrees(np.arctan2(d[2], d[1])))
    # sideways motion is ignored, as by a hinge
    assert jaw_angle(rest + np.array([5.0, 0, 0]), hinge, rest) == pytest.approx(0.0)


def test_relative_angle_has_no_wrap_near_180():
    hinge = np.zeros(3)
    pts = np.array([[0, -1.0, 0.01], [0, -1.0, -0.01]])  # on both sides of the 180 deg cut
    absolute = jaw_angle(pts, hinge)
    assert absolute[0] > 179 and absolute[1] < -179
    rel = jaw_angle(pts, hinge, pts[0])
    assert abs(rel[1]) < 1.2
    fit_angles = fit_hinge(_arc(start_deg=175.0, span_deg=12.0)).angle_deg
    assert np.ptp(fit_angles) == pytest.approx(12.0, abs=0.01)  # continuous across ±180


def test_synthetic_speaker_hinge_and_angles():
    rec, truth = synthetic_speaker(head_motion=False, duration_s=4.0)
    jaw = rec.position("jaw")
    fit = fit_hinge(jaw)
    assert not fit.fallback
    np.testing.assert_allclose(fit.center_mm[1:], truth.hinge_point[1:], atol=0.1)
    rel = jaw_angle(jaw, fit.center_mm, jaw[0])
    np.testing.assert_allclose(rel, truth.jaw_angle_deg - truth.jaw_angle_deg[0], atol=1e-3)


def test_real_ag501_jaw_falls_back(shared_data):
    from ema_rig.ema_bvh.carstens import read_pos

    rec = read_pos(shared_data / "ag501" / "0021.pos")
    fit = fit_hinge(rec.position("Ch8"), rec.valid[:, rec.index("Ch8")])
    # speech jaw paths are not circles about one axis: the free fit is implausible here
    assert fit.fallback and fit.n_samples == rec.n_frames
    assert fit.rms_mm < 5.0


@pytest.mark.blender
def test_locked_track_equals_jaw_angle(bpy):
    hinge = bpy.data.objects.new("hinge", None)
    target = bpy.data.objects.new("target", None)
    for ob in (hinge, target):
        bpy.context.scene.collection.objects.link(ob)
    hinge.location = (0.0, 0.08, 0.02)
    con = hinge.constraints.new("LOCKED_TRACK")
    con.target, con.track_axis, con.lock_axis = target, "TRACK_Y", "LOCK_X"
    for pos in ([0.01, 0.0, -0.01], [0.0, 0.02, -0.05], [-0.02, -0.01, 0.0]):
        target.location = pos
        bpy.context.view_layer.update()
        euler = hinge.matrix_world.to_euler()
        expected = jaw_angle(np.array(pos) * 1000, np.array(hinge.location) * 1000)
        assert np.degrees(euler.x) == pytest.approx(float(expected), abs=1e-3) or \
            abs(abs(np.degrees(euler.x) - float(expected)) - 360) < 1e-3
