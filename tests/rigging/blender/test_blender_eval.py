"""Evaluating a built rig in Blender: the paper's r and offsets, the CLI (JSON + PNG), the operator and panel."""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import pytest

from ema_rig.ema_bvh import read_recording, write_est
from ema_rig.ema_bvh.synth import synthetic_recording, synthetic_speaker
from ema_rig.rigging.geometry.roles import ROLE_PRESETS, TONGUE_ROLES

pytestmark = pytest.mark.blender


@pytest.fixture(scope="module")
def synth3():
    rec = synthetic_speaker(duration_s=3.0)[0]
    rec.meta["name"] = "synthetic"
    return rec


@pytest.fixture(scope="module")
def est_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "utt.ema"
    write_est(synthetic_recording(duration_s=1.0), path)
    return path


def _build(bpy, rec, **spec):
    from ema_rig.rigging.blender.scene import build_scene
    from ema_rig.rigging.plan.spec import RigSpec

    return build_scene(rec, RigSpec.from_recording(rec, **spec), name=rec.meta.get("name"),
                       scene=bpy.context.scene)


def _check_schema(result: dict, roles: list[str]) -> None:
    assert set(result) >= {"mean_r", "mean_offset_mm", "coils", "samples_used", "samples_total", "recording"}
    assert list(result["coils"]) == roles
    for c in result["coils"].values():
        assert set(c) == {"vertex", "r", "offset_mm", "rmse_mm"}
        assert isinstance(c["vertex"], int) and c["vertex"] >= 0
        assert len(c["r"]) == 3 and all(r is None or -1.0 <= r <= 1.0 for r in c["r"])
        assert c["offset_mm"] >= 0 and c["rmse_mm"] >= 0
    json.dumps(result, allow_nan=False)  # JSON-ready as it is


def test_synthetic_rig_tracks_its_coils(bpy, synth3):
    from scipy.spatial import cKDTree

    from ema_rig.rigging.blender.coils import find_coils
    from ema_rig.rigging.blender.evaluate import evaluate_rig, sample_rig

    coll, rig = _build(bpy, synth3)
    scene = bpy.context.scene
    scene.frame_set(33)
    result = evaluate_rig(rig)
    assert scene.frame_current == 33 and scene.frame_subframe == 0.0  # frame restored
    _check_schema(result, [*TONGUE_ROLES, "jaw"])
    assert result["mean_r"] >= 0.95, result
    assert result["mean_roles"] == list(TONGUE_ROLES)  # the jaw is reported, not averaged
    assert result["samples_used"] == result["samples_total"] == synth3.n_frames
    assert result["mean_offset_mm"] < 2.0
    # the followed vertex is the one nearest to the coil at the bind frame (checked independently)
    tracking = sample_rig(rig, frames=[rig.bind_frame, 0, 599])
    whole = math.floor(rig.bind_scene_frame)
    scene.frame_set(whole, subframe=rig.bind_scene_frame - whole)
    ev = rig.tongue.evaluated_get(bpy.context.evaluated_depsgraph_get()).data
    verts = np.array([v.co[:] for v in ev.vertices])
    coils = find_coils(coll)
    for role in TONGUE_ROLES:
        coil = np.array(coils[rig.spec.roles[role]].matrix_world.translation)
        assert tracking.vertex_index[role] == cKDTree(verts).query(coil)[1] == result["coils"][role]["vertex"]
    # coils in mm, at the recording's own samples, head-corrected (the default since issue 11)
    from ema_rig.rigging.geometry.head_frame import correct_for_rig

    corrected, hc = correct_for_rig(synth3, rig.spec.roles, rig.spec.references)
    assert hc.applied and rig.head_correction.applied
    t1 = synth3.coils.index(rig.spec.roles["tongue_tip"])
    np.testing.assert_allclose(tracking.coil_mm["tongue_tip"], corrected.positions[tracking.samples, t1], atol=1e-3)
    np.testing.assert_allclose(tracking.times_s, synth3.times[np.unique([0, rig.bind_frame, 599])])


def test_a_rig_that_does_not_deform_scores_nothing(bpy, synth3):
    from ema_rig.rigging.blender.evaluate import evaluate_rig

    _, rig = _build(bpy, synth3)
    good = evaluate_rig(rig, frames=120, jaw=False)
    assert good["samples_used"] == 120 and "jaw" not in good["coils"]
    rig.tongue.modifiers["EMA tongue rig"].show_viewport = False  # the evaluated mesh no longer moves
    bad = evaluate_rig(rig, frames=120, jaw=False)
    assert bad["mean_r"] is None  # a still vertex has no correlation
    assert bad["mean_offset_mm"] > good["mean_offset_mm"] + 0.5
    with pytest.raises(ValueError, match="at least 2"):
        evaluate_rig(rig, frames=1)
    with pytest.raises(ValueError, match="0…599"):
        evaluate_rig(rig, frames=[0, 600])


def test_cli_writes_json_and_plot(bpy, est_file, tmp_path, capsys):
    from ema_rig.rigging.cli import main

    out_json, out_png = tmp_path / "eval.json", tmp_path / "eval.png"
    assert main(["evaluate", str(est_file), "--json", str(out_json), "--plot", str(out_png)]) == 0
    printed = capsys.readouterr().out
    result = json.loads(out_json.read_text())
    _check_schema(result, [*TONGUE_ROLES, "jaw"])
    assert f"mean r {result['mean_r']:.4f}" in printed and "tongue_tip" in printed
    assert result["mean_r"] >= 0.95
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["evaluate", str(est_file), "--json", str(tmp_path / "eval.txt")]) == 1
    assert ".json" in capsys.readouterr().err


def test_cli_evaluates_a_built_blend(bpy, est_file, tmp_path, capsys):
    from ema_rig.rigging.cli import main

    blend = tmp_path / "utt.blend"
    assert main(["build", str(est_file), "-o", str(blend), "--chain-bones", "6"]) == 0
    out = tmp_path / "b.json"
    assert main(["evaluate", str(blend), "--json", str(out), "--samples", "50"]) == 0
    result = json.loads(out.read_text())
    assert result["samples_used"] == 50 and result["mean_r"] >= 0.95
    capsys.readouterr()
    assert main(["evaluate", str(blend), "--chain-bones", "8"]) == 1  # a .blend keeps its own rig
    assert "--chain-bones" in capsys.readouterr().err


def test_real_mocha_rig(bpy, shared_data):
    from ema_rig.rigging.blender.evaluate import evaluate_rig

    rec = read_recording(shared_data / "mocha" / "fsew0_001_reconstructed_binary.ema", layout="mocha")
    rec.meta["name"] = "fsew0_001"
    _, rig = _build(bpy, rec, roles=ROLE_PRESETS["mocha"])
    result = evaluate_rig(rig, frames=300)
    _check_schema(result, [*TONGUE_ROLES, "jaw"])
    for role in TONGUE_ROLES:  # midsagittal data: x is constant, so it has no r
        assert result["coils"][role]["r"][0] is None
    assert result["mean_r"] >= 0.9, result


# ----------------------------------------------------------------------------- operator and panel
def test_evaluate_operator_and_panel(bpy, installed_extension, est_file, tmp_path, draw_panel):
    assert bpy.ops.ema.import_recording(filepath=str(est_file)) == {"FINISHED"}
    panel = bpy.types.EMA_PT_evaluate
    assert panel.bl_order == 20 and panel.bl_category == "EMA"
    log = draw_panel(panel)
    assert any("Build a rig" in str(kw.get("text")) for _, _, kw in log)
    assert not bpy.ops.ema.evaluate_rig.poll()
    assert bpy.ops.ema.build_rig() == {"FINISHED"}

    out = tmp_path / "result.json"
    assert bpy.ops.ema.evaluate_rig(filepath=str(out), samples=80) == {"FINISHED"}
    result = json.loads(out.read_text())
    assert out.with_suffix(".png").is_file() == ("matplotlib" in sys.modules or _has_matplotlib())
    rig = sys.modules["bl_ext.user_default.ema_rig.rigging.blender.rig"].find_rig(
        bpy.context.scene.ema_rig.recording)
    assert rig.collection["ema_eval_mean_r"] == pytest.approx(result["mean_r"])
    texts = [str(kw.get("text")) for _, _, kw in draw_panel(panel)]
    assert f"Mean r {result['mean_r']:.3f}" in " ".join(texts) and "Export glTF" in texts

    before = rig.collection["ema_eval_mean_r"]
    with pytest.raises(RuntimeError, match="does not exist"):
        bpy.ops.ema.evaluate_rig(filepath=str(tmp_path / "nope" / "r.json"))
    assert rig.collection["ema_eval_mean_r"] == before and not (tmp_path / "nope").exists()


def _has_matplotlib() -> bool:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True
