"""write_bvh output imported with Blender's own BVH importer lands on the canonical coordinates."""

from __future__ import annotations

import numpy as np
import pytest

from ema_rig.ema_bvh import Recording
from ema_rig.ema_bvh.bvh import read_bvh, write_bvh

pytestmark = pytest.mark.blender

FRAMES = (0, 7, 18, 39)


def _recording() -> Recording:
    n, names = 40, ("T1", "T2", "jaw", "upper lip")
    t = np.arange(n) / 200.0
    rng = np.random.default_rng(4)
    pos = rng.uniform(-60, 60, (1, 4, 3)) + 8 * np.sin(t[:, None, None] * rng.uniform(5, 20, (1, 4, 3)))
    # axes turning through large angles, one of them passing all three canonical axes
    phase = t[:, None] * np.array([3.0, 8.0, 20.0, 40.0])
    ori = np.stack([np.cos(phase), np.sin(phase), 0.4 * np.cos(2 * phase) + 0.2], -1)
    ori[:, 1] = np.stack([0.3 + 0 * t, np.cos(phase[:, 1]), np.sin(phase[:, 1])], -1)  # pole: canonical x
    ori[:, 3] = np.stack([np.cos(phase[:, 3]), np.sin(phase[:, 3]) * np.cos(phase[:, 3] / 3),
                          np.sin(phase[:, 3]) * np.sin(phase[:, 3] / 3)], -1)
    ori /= np.linalg.norm(ori, axis=-1, keepdims=True)
    return Recording(names, t, pos, ori, np.ones((n, 4), bool), 200.0)


def _import(bpy, path):
    result = bpy.ops.import_anim.bvh(
        filepath=str(path), target="ARMATURE", global_scale=0.001,
        use_fps_scale=False, update_scene_fps=False, rotate_mode="NATIVE",
    )
    assert result == {"FINISHED"}
    armatures = [o for o in bpy.context.scene.objects if o.type == "ARMATURE"]
    assert len(armatures) == 1
    return armatures[0]


def _world_head_and_direction(arm, bone_name):
    pbone = arm.pose.bones[bone_name]
    head = np.array(arm.matrix_world @ pbone.head, np.float64)
    tail = np.array(arm.matrix_world @ pbone.tail, np.float64)
    d = tail - head
    return head, d / np.linalg.norm(d)


def _angle_deg(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b)), np.dot(a, b))))


@pytest.mark.parametrize("single_root", [False, True])
def test_blender_import_puts_coils_on_canonical_coordinates(bpy, tmp_path, single_root):
    rec = _recording()
    path = tmp_path / "coils.bvh"
    report = write_bvh(rec, path, single_root=single_root)
    arm = _import(bpy, path)
    assert set(report.rotation_orders.values()) == {"XZY", "YXZ", "ZYX"}  # all three pole axes used
    names = [report.names[c] for c in rec.coils]
    bones = set(arm.data.bones.keys())
    assert bones == set(names) | ({"__0"} if single_root else set())
    scene = bpy.context.scene
    worst_pos = worst_angle = 0.0
    for f in FRAMES:
        scene.frame_set(f + 1)  # ARMATURE import puts file frame 0 on frame_start = 1
        for i, name in enumerate(names):
            head, direction = _world_head_and_direction(arm, name)
            worst_pos = max(worst_pos, np.abs(head - rec.positions[f, i] * 0.001).max())
            worst_angle = max(worst_angle, _angle_deg(direction, rec.orientations[f, i]))
    assert worst_pos < 1e-6  # metres: 0.001 mm
    assert worst_angle < 0.01


def test_blender_forward_kinematics_matches_read_bvh(bpy, shared_data):
    """Nested skeleton (Example1.bvh): read_bvh's world positions and bone directions equal Blender's."""
    path = shared_data / "ematoblender" / "Example1.bvh"
    rec = read_bvh(path, up="y", scale=0.001)
    arm = _import(bpy, path)
    assert set(arm.data.bones.keys()) == set(rec.coils)
    scene = bpy.context.scene
    for f in range(rec.n_frames):
        scene.frame_set(f + 1)
        for i, name in enumerate(rec.coils):
            head, direction = _world_head_and_direction(arm, name)
            assert np.abs(head - rec.positions[f, i]).max() < 1e-6
            assert _angle_deg(direction, rec.orientations[f, i]) < 0.01
