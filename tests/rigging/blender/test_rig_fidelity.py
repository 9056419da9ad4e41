"""Issue 11 in Blender: the jaw follows its coil in all axes, head correction by default, 2 and 4 tongue
coils, and the leave-one-coil-out evaluation (rig vs interpolation baselines)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ema_rig.rigging.geometry.roles import REFERENCE_PRESETS, parse_roles
from ema_rig.rigging.plan.spec import RigSpec

MOCHA = "mocha/fsew0_001_reconstructed_binary.ema"
AG501 = "ag501/0021.pos"


def _recording(shared_data, which: str):
    from ema_rig.ema_bvh.readers import read_recording
    from ema_rig.ema_bvh.synth import synthetic_speaker

    if which == "synthetic":
        return synthetic_speaker()[0], {}
    path, preset = {"mocha": (MOCHA, "mocha"), "ag501": (AG501, "ag501-reidy")}[which]
    return read_recording(shared_data / path), {"roles": parse_roles(preset), "references": REFERENCE_PRESETS[preset]}


def _build(bpy, rec, **fields):
    from ema_rig.rigging.blender.scene import build_scene

    spec = RigSpec.from_recording(rec, collision=False, **fields)
    return build_scene(rec, spec, name="rec")


@pytest.mark.parametrize("which", ["mocha", "ag501", "synthetic"])
def test_jaw_follows_its_coil_on_every_axis(bpy, shared_data, which):
    from ema_rig.rigging.blender.anim import object_fcurves
    from ema_rig.rigging.blender.evaluate import sample_rig
    from ema_rig.rigging.blender.jaw_keys import JAW_PROPS

    rec, fields = _recording(shared_data, which)
    _, rig = _build(bpy, rec, **fields)
    assert rig.head_correction.applied and "residual" in rig.head_correction.message
    tracking = sample_rig(rig, frames=1500, penetration=False)
    result = tracking.evaluate()
    jaw = result["coils"]["jaw"]
    coil = tracking.coil_mm["jaw"][tracking.valid["jaw"]]
    moves = np.ptp(coil, axis=0) > 1.0
    assert moves[1:].all()  # the jaw moves in y and z in all three recordings
    for axis in np.flatnonzero(moves):
        assert jaw["r"][axis] >= 0.98, (which, jaw)
    assert jaw["offset_mm"] <= 0.5, (which, jaw)
    # the decomposition is on the mandible as keyed custom properties; nothing is driven by Python
    fcurves = object_fcurves(rig.mandible)
    assert {f'["{p}"]' for p in JAW_PROPS} <= {fc.data_path for fc in fcurves.fcurves}
    assert rig.mandible.animation_data.drivers.__len__() == 0 and not rig.jaw_pivot.constraints
    assert rig.jaw_pivot.animation_data.drivers.__len__() == 0


def test_hinge_option_from_the_command_line(bpy, tmp_path, capsys, shared_data):
    from ema_rig.rigging.cli import main

    out = tmp_path / "a.blend"
    assert main(["build", str(shared_data / AG501), "-o", str(out), "--roles", "ag501-reidy", "--jaw", "hinge",
                 "--no-collision"]) == 0
    printed = capsys.readouterr().out
    # the AG501 glasses (Ch1, Ch2) give the head correction, reported with the references' residual
    assert "head correction: head-corrected on Ch1, Ch2" in printed and "residual median" in printed
    assert "jaw hinge: (" in printed and "; jaw hinge" in printed  # the hinge (fit or default) is reported
    spec = RigSpec.from_dict(json.loads(bpy.data.collections["EMA rig 0021"]["ema_rig_spec"]))
    assert spec.jaw == "hinge" and spec.head_correct
    assert [c.type for c in bpy.data.objects["EMA jaw hinge"].constraints] == ["LOCKED_TRACK"]
    assert main(["build", str(shared_data / AG501), "-o", str(out), "--roles", "ag501-reidy",
                 "--no-head-correct", "--no-collision"]) == 0
    assert "head correction: head correction off" in capsys.readouterr().out


def _four_coil_recording():
    """The built-in speaker with a fourth tongue coil behind T3, on its tongue surface (130°)."""
    from ema_rig.ema_bvh.recording import Recording
    from ema_rig.ema_bvh.synth import synthetic_speaker

    rec, truth = synthetic_speaker(duration_s=2.0)
    t4 = truth.tongue_curve(slice(None), 145, world=True)[:, 48]  # 178° → 34° in 1° steps: 130°
    c3 = rec.index("T3")
    return Recording(coils=(*rec.coils, "T4"), times=rec.times,
                     positions=np.concatenate([rec.positions, t4[:, None]], axis=1),
                     orientations=np.concatenate([rec.orientations, rec.orientations[:, c3:c3 + 1]], axis=1),
                     valid=np.concatenate([rec.valid, rec.valid[:, c3:c3 + 1]], axis=1),
                     sample_rate=rec.sample_rate, source=rec.source, meta=dict(rec.meta))


@pytest.mark.parametrize("n_coils", [2, 4])
def test_two_and_four_tongue_coils_build_play_and_evaluate(bpy, n_coils):
    from ema_rig.ema_bvh.synth import synthetic_speaker
    from ema_rig.rigging.blender.evaluate import evaluate_rig

    if n_coils == 2:
        rec = synthetic_speaker(duration_s=2.0)[0]
        roles = parse_roles("T1=T1,T2=T3,jaw=jaw")
    else:
        rec = _four_coil_recording()
        roles = parse_roles("T1=T1,T2=T2,T3=T3,T4=T4,jaw=jaw")
    _, rig = _build(bpy, rec, roles=roles)
    assert len(rig.hooks) == n_coils and len(rig.curves) == n_coils + 1  # one segment per gap, root included
    scene = bpy.context.scene
    for f in range(scene.frame_start, scene.frame_end + 1, 40):  # plays
        scene.frame_set(f)
    result = evaluate_rig(rig, frames=200, penetration=False)
    assert len(result["mean_roles"]) == n_coils
    assert result["mean_r"] >= 0.99 and result["mean_offset_mm"] < 1.0, result


def test_leave_out_cli_json(bpy, tmp_path, capsys):
    from ema_rig.ema_bvh import write_est
    from ema_rig.ema_bvh.synth import synthetic_recording
    from ema_rig.rigging.cli import main

    src = tmp_path / "utt.ema"
    write_est(synthetic_recording(duration_s=1.5), src)
    out, png = tmp_path / "lo.json", tmp_path / "lo.png"
    assert main(["evaluate", str(src), "--leave-out", "T2", "--json", str(out), "--plot", str(png),
                 "--no-collision"]) == 0
    printed = capsys.readouterr().out
    result = json.loads(out.read_text())
    lo = result["leave_out"]
    assert lo["role"] == "tongue_blade" and lo["neighbours"] == ["tongue_tip", "tongue_dorsum"]
    for key in ("rig", "interpolation", "interpolation_median", "mean_position"):
        assert set(lo[key]) == {"mean_mm", "median_mm", "p95_mm", "r"} and len(lo[key]["r"]) == 3
        assert 0 <= lo[key]["median_mm"] <= lo[key]["p95_mm"]
    assert lo["mean_position"]["r"] == [None, None, None]  # a coil held still has no correlation
    assert "tongue_blade" not in result["coils"] and "tongue_blade" not in result["mean_roles"]
    assert "left out tongue_blade" in printed and "interpolation" in printed
    assert png.read_bytes()[:4] == b"\x89PNG"
    # a built .blend: its rig is rebuilt without the coil for the evaluation (the file is not saved)
    blend = tmp_path / "utt.blend"
    assert main(["build", str(src), "-o", str(blend), "--no-collision"]) == 0
    assert main(["evaluate", str(blend), "--leave-out", "tongue_blade", "--json", str(out), "--samples", "80"]) == 0
    assert json.loads(out.read_text())["leave_out"]["role"] == "tongue_blade"
    assert main(["export", str(blend), "-o", str(tmp_path / "x.glb"), "--leave-out", "T2"]) == 1


@pytest.mark.parametrize("which", ["mocha", "ag501"])
def test_leave_out_on_real_data_against_the_baselines(bpy, shared_data, which):
    from ema_rig.rigging.blender.evaluate import evaluate_rig

    rec, fields = _recording(shared_data, which)
    _, rig = _build(bpy, rec, leave_out="T2", **fields)
    assert set(rig.hooks) == {"tongue_tip", "tongue_dorsum"} and rig.spec.roles["tongue_blade"] in rig.markers
    lo = evaluate_rig(rig, frames=1500, penetration=False)["leave_out"]
    rig_mm, interp = lo["rig"]["mean_mm"], lo["interpolation"]["mean_mm"]
    assert rig_mm <= 1.05 * interp, lo  # at least as good as interpolation between tip and dorsum
    assert lo["mean_position"]["mean_mm"] > interp


def test_evaluate_operator_leaves_a_coil_out(bpy, tmp_path):
    """The panel's Evaluate with Leave Out: the rig is rebuilt without the coil, evaluated, and put back."""
    from ema_rig.ema_bvh.synth import synthetic_speaker
    from ema_rig.rigging.blender.evaluate import save_evaluation
    from ema_rig.rigging.blender.rig import find_rig

    rec = synthetic_speaker(duration_s=1.0)[0]
    coll, _rig = _build(bpy, rec)
    result, _ = save_evaluation(coll, tmp_path / "e.json", None, frames=100, leave_out="tongue_blade")
    assert result["leave_out"]["role"] == "tongue_blade"
    again = find_rig(coll)
    assert again.spec.leave_out is None and len(again.hooks) == 3  # the rig as it was
