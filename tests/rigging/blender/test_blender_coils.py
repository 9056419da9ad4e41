"""Coil empties in Blender: keys at sample times, held gaps, replacement, armatures from BVH."""

from __future__ import annotations

import numpy as np
import pytest

from ema_rig.ema_bvh import Recording, readers

pytestmark = pytest.mark.blender


@pytest.fixture
def coils(bpy):
    from ema_rig.rigging.blender import coils as blender_coils

    return blender_coils


def _recording(n_frames: int = 120, rate: float = 200.0, t0: float = 1.25) -> Recording:
    rng = np.random.default_rng(7)
    t = t0 + np.arange(n_frames) / rate
    pos = rng.uniform(-40, 40, size=(n_frames, 4, 3))
    axes = rng.normal(size=(n_frames, 4, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    valid = np.ones((n_frames, 4), bool)
    valid[:5, 1] = False  # leading gap
    valid[40:52, 1] = False  # gap in the middle
    valid[:, 3] = False  # coil never tracked
    pos[~valid] = np.nan
    return Recording(coils=("T1", "T2", "JAW", "EMPTY"), times=t, positions=pos, orientations=axes,
                     valid=valid, sample_rate=rate, source="test")


def _at_sample(bpy, rec: Recording, k: int, frame_start: int = 1) -> None:
    """Set the scene to the exact (sub)frame of sample ``k``."""
    render = bpy.context.scene.render
    f = frame_start + (rec.times[k] - rec.times[0]) * render.fps / render.fps_base
    bpy.context.scene.frame_set(int(np.floor(f)), subframe=float(f - np.floor(f)))


_FLOAT_ATTRS = ("co", "handle_left", "handle_right")


def _keys(ob, data_path: str, index: int, attr: str = "co", width: int = 2):
    from bpy_extras import anim_utils

    anim = ob.animation_data
    bag = anim_utils.action_get_channelbag_for_slot(anim.action, anim.action_slot)
    fc = bag.fcurves.find(data_path, index=index)
    out = np.zeros(len(fc.keyframe_points) * width, np.float32 if attr in _FLOAT_ATTRS else np.int32)
    fc.keyframe_points.foreach_get(attr, out)
    return out.reshape(-1, width) if width > 1 else out


def test_collection_empties_and_metadata(bpy, coils):
    rec = _recording()
    coll = coils.add_recording(rec, name="utt1", roles={"T1": "tongue_tip", "JAW": "jaw"})
    assert coll.name == "EMA utt1"
    assert coll.name in bpy.context.scene.collection.children
    found = coils.find_coils(coll)
    assert set(found) == set(rec.coils)
    t1 = found["T1"]
    assert t1.name == "EMA T1" and t1.type == "EMPTY"
    assert t1.empty_display_type == "SINGLE_ARROW"
    assert t1.empty_display_size == pytest.approx(0.005)
    assert (t1["ema_coil"], t1["ema_role"], t1["ema_recording"]) == ("T1", "tongue_tip", "utt1")
    assert found["T2"]["ema_role"] == ""
    assert coils.objects_by_role(coll) == {"tongue_tip": t1, "jaw": found["JAW"]}
    info = coils.recording_info(coll)
    assert info["sample_rate_hz"] == 200.0 and info["n_frames"] == 120
    assert info["coils"] == list(rec.coils)
    assert info["duration_s"] == pytest.approx(rec.duration_s)
    assert info["invalid_fraction"] == pytest.approx(1.0 - rec.valid.mean())
    assert info["invalid_fraction_per_coil"]["T2"] == pytest.approx(17 / 120)
    assert info["never_valid"] == ["EMPTY"]
    assert coils.recording_collections(bpy.context.scene) == [coll]
    with pytest.raises(ValueError, match="unknown coils"):
        coils.add_recording(rec, name="utt2", roles={"T9": "tongue_tip"})
    with pytest.raises(ValueError, match="both"):
        coils.add_recording(rec, name="utt2", roles={"T1": "jaw", "JAW": "jaw"})
    assert len(bpy.data.collections) == 1  # the refused calls created nothing


@pytest.mark.parametrize(("fps", "fps_base"), [(24, 1.0), (30, 1.001)])
def test_keys_sit_at_sample_times_and_reproduce_positions(bpy, coils, fps, fps_base):
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = fps, fps_base
    rec = _recording()
    coll = coils.add_recording(rec, name="utt", frame_start=5)
    t1 = coils.find_coils(coll)["T1"]
    expected = 5 + (rec.times - rec.times[0]) * fps / fps_base
    for i in range(3):
        co = _keys(t1, "location", i)
        np.testing.assert_allclose(co[:, 0], expected, atol=1e-4)
        np.testing.assert_allclose(co[:, 1], rec.positions[:, 0, i] * 0.001, atol=1e-7)
    assert (_keys(t1, "location", 0, "interpolation", 1) == 1).all()  # LINEAR
    assert scene.frame_start == 5 and scene.frame_end == int(np.ceil(expected[-1]))
    for k in (0, 17, 119):
        _at_sample(bpy, rec, k, frame_start=5)
        np.testing.assert_allclose(t1.matrix_world.translation, rec.positions[k, 0] * 0.001, atol=1e-6)
        z_axis = np.array(t1.matrix_world.col[2][:3])
        np.testing.assert_allclose(z_axis / np.linalg.norm(z_axis), rec.orientations[k, 0], atol=1e-4)


def test_handles_sit_on_their_keys_for_every_curve(bpy, coils):
    """Linear keys with both handles on the key: nothing for fc.update() to redo, Graph Editor framing right."""
    rec = _recording()
    coll = coils.add_recording(rec, name="utt")
    for ob in coils.find_coils(coll).values():
        if ob.get("ema_never_valid"):
            continue
        for path, index in [("location", i) for i in range(3)] + [("rotation_quaternion", i) for i in range(3)]:
            co = _keys(ob, path, index)
            assert len(co) == rec.n_frames
            np.testing.assert_array_equal(_keys(ob, path, index, "handle_left"), co)
            np.testing.assert_array_equal(_keys(ob, path, index, "handle_right"), co)
            assert (_keys(ob, path, index, "interpolation", 1) == 1).all()


def test_invalid_samples_are_held_marked_and_never_nan(bpy, coils):
    rec = _recording()
    coll = coils.add_recording(rec, name="utt")
    found = coils.find_coils(coll)
    t2 = found["T2"]
    types = _keys(t2, "location", 0, "type", 1)
    np.testing.assert_array_equal(types == 3, ~rec.valid[:, 1])  # JITTER exactly on held samples
    assert (_keys(found["T1"], "location", 0, "type", 1) == 0).all()
    for path, n in (("location", 3), ("rotation_quaternion", 3)):
        for i in range(n):
            assert np.isfinite(_keys(t2, path, i)).all()
    first_valid, last_before_gap = rec.positions[5, 1], rec.positions[39, 1]
    for k, held in ((0, first_valid), (4, first_valid), (45, last_before_gap)):
        _at_sample(bpy, rec, k)
        np.testing.assert_allclose(t2.matrix_world.translation, held * 0.001, atol=1e-6)
        assert t2["ema_valid"] == 0
    _at_sample(bpy, rec, 60)
    assert t2["ema_valid"] == 1
    dead = found["EMPTY"]
    assert dead["ema_never_valid"] and dead.hide_viewport and dead.hide_render
    assert dead.animation_data is None
    assert tuple(dead.matrix_world.translation) == (0.0, 0.0, 0.0)


def test_reimport_replaces_and_failure_leaves_scene_unchanged(bpy, coils, monkeypatch):
    rec = _recording()
    first = coils.add_recording(rec, name="utt")
    other = coils.add_recording(rec.select(["T1"]), name="other")
    n_objects, n_actions = len(bpy.data.objects), len(bpy.data.actions)
    again = coils.add_recording(rec.frames(slice(0, 60)), name="utt")
    assert again.name == "EMA utt"
    assert len(bpy.data.objects) == n_objects and len(bpy.data.actions) == n_actions
    assert coils.recording_info(again)["n_frames"] == 60
    assert sorted(ob.name for ob in again.objects) == ["EMA EMPTY", "EMA JAW", "EMA T1", "EMA T2"]
    assert coils.recording_info(other)["coils"] == ["T1"]  # the other recording is untouched
    del first

    calls = {"n": 0}
    real = coils.write_fcurves

    def failing(*args, **kwargs):  # fails in the second coil, after the first is keyed
        calls["n"] += 1
        if calls["n"] == 3:
            raise RuntimeError("simulated failure")
        return real(*args, **kwargs)

    monkeypatch.setattr(coils, "write_fcurves", failing)
    with pytest.raises(RuntimeError, match="simulated"):
        coils.add_recording(rec, name="utt")
    assert len(bpy.data.objects) == n_objects and len(bpy.data.actions) == n_actions
    by_name = {coils.recording_info(c)["name"]: coils.recording_info(c) for c in coils.recording_collections()}
    assert set(by_name) == {"utt", "other"}
    assert by_name["utt"]["n_frames"] == 60  # the previous import of "utt" survived the failed one
    assert coils.remove_recording("utt") == 1
    assert [coils.recording_info(c)["name"] for c in coils.recording_collections()] == ["other"]


def _bvh_file(tmp_path, rec: Recording, single_root: bool):
    path = tmp_path / ("single.bvh" if single_root else "multi.bvh")
    try:
        from ema_rig.ema_bvh.bvh import write_bvh
    except ImportError:  # the writer arrives with another module; a tiny file does the same job
        lines = ["HIERARCHY"]
        for c in rec.coils:
            lines += [f"ROOT {c}", "{", "OFFSET 0 0 0", "CHANNELS 3 Xposition Yposition Zposition",
                      "End Site", "{", "OFFSET 0 5 0", "}", "}"]
        lines += ["MOTION", f"Frames: {rec.n_frames}", f"Frame Time: {1 / rec.sample_rate:.6f}"]
        bvh_xyz = rec.positions[..., [0, 2, 1]] * [1, 1, -1]  # canonical → Y-up BVH
        lines += [" ".join(f"{v:.5f}" for v in row.ravel()) for row in bvh_xyz]
        path.write_text("\n".join(lines) + "\n")
        return path, False
    write_bvh(rec, path, single_root=single_root, sign_continuity=False)  # random test axes: keep signs
    return path, True


@pytest.mark.parametrize(("single_root", "global_scale", "scale"), [(False, 0.001, 1.0), (True, 1.0, 0.001)])
def test_coils_from_blender_bvh_import_follow_bones(bpy, coils, tmp_path, single_root, global_scale, scale):
    from ema_rig.rigging.blender.armature_coils import coils_from_armature

    rec = _recording(n_frames=40).select(["T1", "T2", "JAW"])
    rec = rec.replace(valid=np.ones((40, 3), bool), positions=np.nan_to_num(rec.positions, nan=1.0))
    path, writer_encodes_axes = _bvh_file(tmp_path, rec, single_root)
    bpy.ops.import_anim.bvh(filepath=str(path), global_scale=global_scale, use_fps_scale=False)
    arm = next(ob for ob in bpy.data.objects if ob.type == "ARMATURE")
    coll = coils_from_armature(arm, scale=scale, roles={"JAW": "jaw"})
    found = coils.find_coils(coll)
    assert set(found) == {"T1", "T2", "JAW"}  # the dummy root __0 is not a coil
    assert coils.objects_by_role(coll)["jaw"] is found["JAW"]
    assert coils.recording_info(coll)["n_frames"] == 40
    for frame in (1, 13, 40):
        bpy.context.scene.frame_set(frame)
        for coil, ob in found.items():
            pb = arm.pose.bones[coil]
            head = arm.matrix_world @ pb.head
            tail = arm.matrix_world @ pb.tail
            np.testing.assert_allclose(ob.matrix_world.translation, np.array(head) * scale, atol=1e-6)
            np.testing.assert_allclose(  # the same coil positions as in the recording, in metres
                ob.matrix_world.translation, rec.position(coil)[frame - 1] * 0.001, atol=2e-5)
            z_axis = np.array(ob.matrix_world.col[2][:3])
            bone = np.array(tail - head)
            np.testing.assert_allclose(z_axis / np.linalg.norm(z_axis), bone / np.linalg.norm(bone), atol=1e-4)
            if writer_encodes_axes:
                np.testing.assert_allclose(z_axis / np.linalg.norm(z_axis), rec.orientation(coil)[frame - 1],
                                           atol=1e-3)
    with pytest.raises(ValueError, match="armature"):
        coils_from_armature(found["T1"])


def test_real_ag501_sweep_becomes_sixteen_empties(bpy, coils, shared_data):
    rec = readers.read_recording(shared_data / "ag501" / "0021.pos")
    assert (rec.n_frames, rec.n_coils, rec.sample_rate) == (5021, 16, 250.0)
    coll = coils.add_recording(rec, name="0021")
    found = coils.find_coils(coll)
    assert len(found) == 16
    info = coils.recording_info(coll)
    assert len(info["never_valid"]) == 8  # sockets 9-16 are empty in this sweep
    assert sum(ob.hide_viewport for ob in found.values()) == 8
    assert bpy.context.scene.frame_end == int(np.ceil(1 + (rec.times[-1] - rec.times[0]) * 24))
    live = [c for c in rec.coils if c not in info["never_valid"]]
    assert len(_keys(found[live[0]], "location", 0)) == 5021
    for k in (0, 2500, 5020):
        _at_sample(bpy, rec, k)
        for coil in live:
            expected = rec.position(coil)[k] * 0.001
            np.testing.assert_allclose(found[coil].matrix_world.translation, expected, atol=1e-6)
