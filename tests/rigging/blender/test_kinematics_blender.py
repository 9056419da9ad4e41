"""Signals as custom-property F-curves on the rig, landmarks as timeline markers; the operators and panel."""

from __future__ import annotations

import importlib

import numpy as np
import pytest

from ema_rig.ema_bvh import write_est
from ema_rig.ema_bvh.labels import Label
from ema_rig.ema_bvh.synth import synthetic_recording

pytestmark = pytest.mark.blender

MODULE = "bl_ext.user_default.ema_rig"


@pytest.fixture(scope="module")
def recording():
    rec = synthetic_recording(duration_s=2.0)
    valid = rec.valid.copy()
    valid[100:104, rec.index("T1")] = False  # a gap: held and marked, never NaN
    return rec.replace(valid=valid)


def _keys(ob, data_path):
    from ema_rig.rigging.blender.anim import fcurve_keys

    return fcurve_keys(ob, data_path)


def _rigged(bpy, rec):
    from ema_rig.rigging.blender.coils import add_recording
    from ema_rig.rigging.blender.rig import build_rig

    scene = bpy.context.scene
    scene.render.fps = 25
    coll = add_recording(rec, scene=scene, name="syn")
    return coll, build_rig(coll)


def test_signals_are_keyed_on_the_armature_at_the_sample_times(bpy, recording):
    from ema_rig.ema_bvh.kinematics import compute_signals
    from ema_rig.rigging.blender.kinematics import SIGNALS_PROP, add_signal_curves
    from ema_rig.rigging.blender.rig_read import recording_from_collection, sample_frames

    coll, rig = _rigged(bpy, recording)
    names = add_signal_curves(coll, "T1.speed,upperlip-lowerlip")
    assert names == ["T1.speed (mm/s)", "upperlip-lowerlip (mm)"]
    ob = rig.armature
    assert sorted(ob[SIGNALS_PROP]) == sorted(names)
    frames = sample_frames(coll)
    read_back, _ = recording_from_collection(coll)
    expected = compute_signals(read_back, "T1.speed,upperlip-lowerlip")
    for name, sig in zip(names, expected, strict=True):
        k = _keys(ob, f'["{name}"]')
        assert k is not None and len(k) == recording.n_frames
        np.testing.assert_allclose(k[:, 0], frames, atol=1e-4)  # the coils' own key frames
        ok = np.isfinite(sig.values)
        np.testing.assert_allclose(k[ok, 1], sig.values[ok], rtol=1e-5, atol=1e-3)
    source = compute_signals(recording, "upperlip-lowerlip")[0].values  # the same from the recording itself
    np.testing.assert_allclose(expected[1].values, source, atol=1e-3)
    anim = ob.animation_data
    from bpy_extras import anim_utils

    fc = anim_utils.action_get_channelbag_for_slot(anim.action, anim.action_slot).fcurves.find('["T1.speed (mm/s)"]')
    types = [fc.keyframe_points[i].type for i in range(98, 106)]
    assert "JITTER" in types and types[0] == "KEYFRAME"  # the gap's samples are held keys
    # again: replaced, not doubled
    assert add_signal_curves(coll, "T1.z") == ["T1.z (mm)"]
    assert list(ob[SIGNALS_PROP]) == ["T1.z (mm)"] and "T1.speed (mm/s)" not in ob


def test_bad_signal_leaves_the_scene_unchanged(bpy, recording):
    from ema_rig.rigging.blender.kinematics import add_landmark_markers, add_signal_curves

    coll, rig = _rigged(bpy, recording)
    before = (len(bpy.data.actions), set(rig.armature.keys()), len(bpy.context.scene.timeline_markers))
    with pytest.raises(ValueError, match="no coil 'T9'"):
        add_signal_curves(coll, "T1.speed,T9.speed")
    with pytest.raises(ValueError, match="not an acceleration"):
        add_landmark_markers(coll, "T1.accel", windows=[(0.2, 1.0)])
    assert (len(bpy.data.actions), set(rig.armature.keys()), len(bpy.context.scene.timeline_markers)) == before


def test_no_rig_no_signals(bpy, recording):
    from ema_rig.rigging.blender.coils import add_recording
    from ema_rig.rigging.blender.kinematics import add_signal_curves

    coll = add_recording(recording, name="bare")
    with pytest.raises(ValueError, match="build the rig first"):
        add_signal_curves(coll, "T1.speed")


def test_landmarks_become_markers_on_their_frames(bpy, recording):
    from ema_rig.rigging.blender.coils import add_recording
    from ema_rig.rigging.blender.kinematics import LANDMARK_MARKERS_PROP, add_landmark_markers

    scene = bpy.context.scene
    scene.render.fps = 25
    coll = add_recording(recording, scene=scene, name="syn")
    scene.timeline_markers.new("mine", frame=3)
    labels = [Label(a, a + 0.25, "c") for a in np.arange(0.0, 1.75, 0.25)]
    gestures = add_landmark_markers(coll, "upperlip-lowerlip", labels=labels)
    found = [g for g in gestures if g.found]
    assert found
    names = [m.name for m in scene.timeline_markers]
    assert names.count("MAXC c") == len(found) and "mine" in names
    maxc = sorted(m.frame for m in scene.timeline_markers if m.name == "MAXC c")
    assert maxc == sorted(round(1 + g.time["maxc"] * 25) for g in found)
    assert len(scene[LANDMARK_MARKERS_PROP]) == 7 * len(found)
    add_landmark_markers(coll, "T1.speed", windows=[(0.2, 1.2)])  # replaces only its own markers
    assert "mine" in [m.name for m in scene.timeline_markers]
    assert not any(m.name == "MAXC c" for m in scene.timeline_markers)


# --------------------------------------------------------------------- operators and panel
@pytest.fixture
def imported(bpy, installed_extension, tmp_path, recording):
    path = tmp_path / "syn.ema"
    write_est(recording, path)
    (tmp_path / "syn.lab").write_text("".join(f"{a:.2f} {a + 0.25:.2f} c\n" for a in np.arange(0, 1.75, 0.25)))
    assert bpy.ops.ema.import_recording(filepath=str(path)) == {"FINISHED"}
    return bpy.context.scene.ema_rig.recording


def _reported(excinfo) -> str:
    text = str(excinfo.value)
    assert text.startswith("Error: ") and "Traceback" not in text, text
    return text


def test_operators_and_panel(bpy, imported, draw_panel):
    kin = importlib.import_module(f"{MODULE}.rigging.blender.kinematics")
    log = draw_panel(bpy.types.EMA_PT_kinematics)
    ops = [args[0] for name, args, _ in log if name == "operator"]
    assert ops == ["ema.add_landmarks"]  # no rig yet: no signals
    with pytest.raises(RuntimeError, match="build the rig first") as exc:
        bpy.ops.ema.add_signals(signals="T1.speed")
    _reported(exc)
    assert bpy.ops.ema.build_rig() == {"FINISHED"}
    counts = (len(bpy.data.actions), len(bpy.context.scene.timeline_markers))
    with pytest.raises(RuntimeError, match="unknown quantity") as exc:
        bpy.ops.ema.add_signals(signals="T1.sped")
    _reported(exc)
    assert (len(bpy.data.actions), len(bpy.context.scene.timeline_markers)) == counts
    assert bpy.ops.ema.add_signals(signals="T1.speed,jaw.opening") == {"FINISHED"}
    arm = kin.signal_target(imported)
    assert "T1.speed (mm/s)" in arm and "jaw.opening (mm)" in arm
    assert bpy.ops.ema.add_landmarks(signal="upperlip-lowerlip", source="LABELS") == {"FINISHED"}  # syn.lab beside
    assert any(m.name.startswith("MAXC") for m in bpy.context.scene.timeline_markers)
    assert bpy.ops.ema.add_landmarks(signal="T1.speed", source="WINDOW", window_start=0.2,
                                     window_end=1.2) == {"FINISHED"}
    with pytest.raises(RuntimeError, match="no tier") as exc:
        bpy.ops.ema.add_landmarks(signal="T1.speed", source="LABELS", tier="words")
    _reported(exc)
    log = draw_panel(bpy.types.EMA_PT_kinematics)
    ops = [args[0] for name, args, _ in log if name == "operator"]
    assert ops == ["ema.add_signals", "ema.add_landmarks"]
    texts = [kw.get("text", "") for name, _, kw in log if name == "label"]
    assert any("T1.speed (mm/s)" in t for t in texts) and any("landmark markers" in t for t in texts)
    assert bpy.types.EMA_PT_kinematics.bl_parent_id == "EMA_PT_recording"
