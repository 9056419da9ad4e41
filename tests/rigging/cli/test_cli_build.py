"""``ema-rig build`` / ``ema-rig demo`` and the batch entry point (``blender -b --python batch.py -- …``).

A real ``blender`` binary is not available here: the batch script is run the
way Blender runs it (as a file, ``__name__ == "__main__"``, Blender's own
arguments before ``--``) by ``runpy`` and by a plain Python subprocess.
"""

from __future__ import annotations

import argparse
import json
import os
import runpy
import subprocess
import sys
import wave
from pathlib import Path

import numpy as np
import pytest

from ema_rig.ema_bvh import read_bvh, write_est
from ema_rig.ema_bvh.synth import synthetic_recording
from ema_rig.rigging import cli
from ema_rig.rigging.cli import batch
from ema_rig.rigging.cli.args import parse_axes, parse_units, spec_from_args

BATCH = Path(batch.__file__).resolve()
_PARTS = {"armature", "tongue", "mandible", "maxilla", "tongue_curve", "hook", "jaw_pivot", "marker"}


@pytest.fixture(scope="module")
def est_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("rec") / "utt.ema"
    write_est(synthetic_recording(duration_s=1.0), path)
    return path


def _open(bpy, path: Path):
    bpy.ops.wm.open_mainfile(filepath=str(path))
    return bpy.data


def _evaluated_vertices(bpy, ob, frame: int) -> np.ndarray:
    bpy.context.scene.frame_set(frame)
    evaluated = ob.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mesh = evaluated.to_mesh()
    co = np.empty(3 * len(mesh.vertices))
    mesh.vertices.foreach_get("co", co)
    evaluated.to_mesh_clear()
    return co.reshape(-1, 3)


def _error_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.startswith("ema-rig: error:") and err.count("\n") == 1, err
    return err


# --------------------------------------------------------------------- flags → RigSpec (no bpy)
def _args(*flags: str) -> argparse.Namespace:
    return cli.build_parser().parse_args(["build", "rec.ema", "-o", "x.blend", *flags])


def test_flags_map_onto_the_spec(tmp_path):
    rec = synthetic_recording(duration_s=0.5)
    spec = spec_from_args(_args(), rec)
    assert spec.roles["tongue_tip"] == "T1" and spec.chain_bones == 10 and spec.tongue_mesh is None
    assert spec.name == "EMA rec"
    mesh = tmp_path / "t.ply"
    mesh.write_text("ply\n")
    spec = spec_from_args(_args("--roles", "T1=T2,T2=T1,T3=T3", "--chain-bones", "7", "--bind-frame", "12",
                                "--tongue", str(mesh), "--tongue-units", "cm", "--tongue-axes", "artisynth",
                                "--mandible-axes", "0,1,0,-1,0,0,0,0,1", "--hinge", "0,80,-20",
                                "--no-markers", "--tongue-curve", "single", "--skin-weights", "envelope",
                                "--volume-preserve", "--no-root-follows-jaw"), rec)
    assert spec.roles == {"tongue_tip": "T2", "tongue_blade": "T1", "tongue_dorsum": "T3"}
    assert (spec.chain_bones, spec.bind_frame, spec.tongue_units, spec.tongue_axes) == (7, 12, "cm", "artisynth")
    assert spec.tongue_mesh == str(mesh.resolve())
    assert spec.mandible_axes == ((0.0, 1.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 0.0, 1.0))
    assert spec.hinge_mm == (0.0, 80.0, -20.0) and not spec.markers and spec.volume_preserve
    assert (spec.tongue_curve, spec.skin_weights, spec.root_follows_jaw) == ("single", "envelope", False)

    roles = tmp_path / "roles.toml"
    roles.write_text('references = ["nose"]\n[roles]\nT1 = "T3"\nT2 = "T2"\nT3 = "T1"\njaw = "jaw"\n')
    spec = spec_from_args(_args("--roles-file", str(roles)), rec)
    assert spec.roles["tongue_tip"] == "T3" and spec.references == ("nose",)


def test_flag_parsers():
    assert parse_units("CM") == "cm" and parse_units("0.5") == 0.5
    assert parse_axes("ArtiSynth") == "artisynth"
    for bad in ("inches", "-1", "0"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_units(bad)
    for bad in ("sideways", "1,2,3"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_axes(bad)


def test_script_args_follow_the_double_dash_convention():
    assert batch.script_args(["blender", "-b", "--python", "batch.py", "--", "build", "a", "--", "b"]) == [
        "build", "a", "--", "b"]
    assert batch.script_args(["/x/batch.py", "demo", "-o", "d"]) == ["demo", "-o", "d"]
    assert batch.script_args(["blender", "--"]) == []


# --------------------------------------------------------------------- build
def test_build_writes_a_rigged_blend(bpy, est_file, tmp_path, capsys):
    out = tmp_path / "scene.blend"
    assert cli.main(["build", str(est_file), "-o", str(out), "--chain-bones", "7",
                     "--roles", "tongue_tip=T1,tongue_blade=T2,tongue_dorsum=T3,jaw=jaw"]) == 0
    assert str(out) in capsys.readouterr().out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.blend"]  # no temporary file left

    data = _open(bpy, out)
    recordings = [c for c in data.collections if hasattr(c.get("ema_recording"), "to_dict")]
    assert [c.name for c in recordings] == ["EMA utt"]
    assert recordings[0]["ema_recording"]["n_frames"] == 200
    parts = {ob["ema_rig_part"] for ob in data.objects if "ema_rig_part" in ob}
    assert _PARTS <= parts
    rig_coll = next(c for c in recordings[0].children if "ema_rig_spec" in c)
    spec = json.loads(rig_coll["ema_rig_spec"])
    assert spec["chain_bones"] == 7 and spec["roles"] == {"tongue_tip": "T1", "tongue_blade": "T2",
                                                          "tongue_dorsum": "T3", "jaw": "jaw"}
    arm = next(ob for ob in data.objects if ob.get("ema_rig_part") == "armature")
    assert len(arm.data.bones) == 7
    scene = bpy.context.scene
    assert (scene.frame_start, scene.frame_end) == (1, 25)  # 1 s at 24 fps, the recording's range


def test_failed_build_writes_nothing(bpy, est_file, tmp_path, capsys):
    out = tmp_path / "scene.blend"
    assert cli.main(["build", str(est_file), "-o", str(out), "--tongue", str(tmp_path / "nope.ply")]) == 1
    assert "nope.ply" in _error_line(capsys)

    garbage = tmp_path / "garbage.ply"
    garbage.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n")
    assert cli.main(["build", str(est_file), "-o", str(out), "--maxilla", str(garbage)]) == 1
    assert "garbage.ply" in _error_line(capsys)  # failed inside build_rig, after the scene was made

    bad_rec = tmp_path / "broken.ema"
    bad_rec.write_bytes(b"EST_File Track\nDataType binary\nNumFrames 99\nNumChannels 3\nEST_Header_End\n1234")
    assert cli.main(["build", str(bad_rec), "-o", str(out)]) == 1
    assert "broken.ema" in _error_line(capsys)

    assert cli.main(["build", str(est_file), "-o", str(out), "--roles", "T1=T1,T2=T2,T3=nosuchcoil"]) == 1
    assert "nosuchcoil" in _error_line(capsys)
    assert cli.main(["build", str(est_file), "-o", str(tmp_path / "scene.txt")]) == 1
    assert ".blend" in _error_line(capsys)
    assert cli.main(["build", str(est_file), "-o", str(tmp_path / "no" / "dir.blend")]) == 1
    _error_line(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken.ema", "garbage.ply"]

    out.write_bytes(b"previous")  # an existing output survives a failed build untouched
    assert cli.main(["build", str(est_file), "-o", str(out), "--maxilla", str(garbage)]) == 1
    _error_line(capsys)
    assert out.read_bytes() == b"previous"


def test_save_blend_is_atomic(bpy, tmp_path, monkeypatch):
    from ema_rig.rigging.blender import scene as blender_scene

    out = tmp_path / "x.blend"
    out.write_bytes(b"previous")

    def fail(_src, _dst):
        raise OSError("disk full")

    monkeypatch.setattr(blender_scene.os, "replace", fail)
    with pytest.raises(OSError, match="disk full"):
        blender_scene.save_blend(out)
    assert out.read_bytes() == b"previous" and list(tmp_path.iterdir()) == [out]  # temporary file removed
    monkeypatch.undo()
    assert blender_scene.save_blend(out) == out.resolve()
    assert out.read_bytes()[:7] == b"BLENDER" or out.read_bytes()[:4] == b"\x28\xb5\x2f\xfd"  # or zstd
    assert list(tmp_path.iterdir()) == [out]


def test_keep_scene_adds_to_the_open_file(bpy, est_file, tmp_path, capsys):
    base = tmp_path / "base.blend"
    bpy.data.objects.new("my head", None)
    bpy.context.scene.collection.objects.link(bpy.data.objects["my head"])
    bpy.context.scene.frame_end = 500
    bpy.ops.wm.save_as_mainfile(filepath=str(base))
    out = tmp_path / "kept.blend"
    assert cli.main(["build", str(est_file), "-o", str(out), "--keep-scene", "--no-frame-range"]) == 0
    data = _open(bpy, out)
    assert "my head" in data.objects and "EMA utt" in data.collections
    assert bpy.context.scene.frame_end == 500


# --------------------------------------------------------------------- demo
def test_demo_writes_blend_bvh_and_wav(bpy, tmp_path, capsys):
    assert cli.main(["demo", "-o", str(tmp_path), "--duration", "1.5"]) == 0
    printed = capsys.readouterr().out
    assert "rig:" in printed and "demo done" in printed
    names = {p.name for p in tmp_path.iterdir()}  # later steps (evaluate, render, export) add their own files
    assert {"demo.blend", "synthetic.bvh", "synthetic.wav", "evaluation.json", "demo.glb", "demo.html"} <= names

    rec = read_bvh(tmp_path / "synthetic.bvh")
    assert rec.n_coils == 10 and rec.n_frames == 300
    with wave.open(str(tmp_path / "synthetic.wav")) as wav:
        assert wav.getframerate() == 16000 and wav.getnframes() == 24000

    data = _open(bpy, tmp_path / "demo.blend")
    scene = bpy.context.scene
    strips = [s for s in scene.sequence_editor.strips_all if s.type == "SOUND"]
    assert len(strips) == 1
    strip = strips[0]
    assert Path(bpy.path.abspath(strip.sound.filepath)).resolve() == (tmp_path / "synthetic.wav").resolve()
    assert strip.frame_start == scene.frame_start == 1  # EMA time 0 = the first sample = frame 1
    assert strip.frame_final_duration == 36  # 1.5 s at 24 fps
    assert {ob["ema_rig_part"] for ob in data.objects if "ema_rig_part" in ob} >= _PARTS
    tongue = next(ob for ob in data.objects if ob.get("ema_rig_part") == "tongue")
    moved = np.abs(_evaluated_vertices(bpy, tongue, 1) - _evaluated_vertices(bpy, tongue, 30)).max()
    assert moved > 0.001  # the reopened file is animated: the tongue moves by more than 1 mm


def test_demo_steps_can_be_extended(bpy, tmp_path):
    from ema_rig.rigging.cli.demo import DEMO_STEPS, run_demo

    seen = {}
    steps = [s for s in DEMO_STEPS if s[0] in ("speaker", "scene", "rig")]
    steps.append(("check", lambda demo: seen.update(bones=len(demo.rig.armature.data.bones))))
    demo = run_demo(tmp_path, duration_s=0.5, steps=steps)
    assert seen == {"bones": 10} and list(demo.timings_s) == ["speaker", "scene", "rig", "check"]
    assert not list(tmp_path.iterdir())  # only the steps asked for ran
    with pytest.raises(ValueError, match="duration"):
        run_demo(tmp_path, duration_s=0)


# --------------------------------------------------------------------- batch entry point
def test_batch_main_with_blender_arguments(bpy, est_file, tmp_path):
    out = tmp_path / "batch.blend"
    argv = ["blender", "-b", "--python", str(BATCH), "--", "build", str(est_file), "-o", str(out)]
    assert batch.main(argv) == 0
    assert out.is_file()
    with pytest.raises(SystemExit) as exc:  # argparse's usage error: no -o
        batch.main(["blender", "-b", "--python", str(BATCH), "--", "build", str(est_file)])
    assert exc.value.code == 2


def test_batch_script_run_as_blender_runs_it(bpy, est_file, tmp_path, monkeypatch):
    """``--python batch.py`` executes the file as ``__main__`` outside its package."""
    out = tmp_path / "script.blend"
    monkeypatch.setattr(sys, "argv", ["blender", "-b", "--python", str(BATCH), "--", "build", str(est_file),
                                      "-o", str(out), "--chain-bones", "5"])
    with pytest.raises(SystemExit) as exc:
        runpy.run_path(str(BATCH), run_name="__main__")
    assert exc.value.code == 0 and out.is_file()


def test_batch_script_in_a_fresh_interpreter(est_file, tmp_path):
    pytest.importorskip("bpy")
    out = tmp_path / "fresh.blend"
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"))
    run = subprocess.run([sys.executable, str(BATCH), "--", "build", str(est_file), "-o", str(out)],
                         capture_output=True, text=True, timeout=120, env=env, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert out.is_file()
    run = subprocess.run([sys.executable, str(BATCH), "--", "build", str(est_file), "-o", str(out),
                          "--tongue", "missing.ply"], capture_output=True, text=True, timeout=120, env=env,
                         cwd=tmp_path)
    assert run.returncode == 1 and "missing.ply" in run.stderr
