"""Envelope weights (Blender's distfactor_to_bone), radii that cover a mesh, and the numpy skinning model."""

from __future__ import annotations

import numpy as np
import pytest

from ema_rig.rigging.geometry.envelope import (
    arc_length_weights,
    armature_deform,
    bone_frames,
    envelope_radii_from_mesh,
    envelope_weights,
)
from ema_rig.rigging.geometry.nurbs import eval_nurbs
from ema_rig.rigging.geometry.procedural import procedural_tongue
from ema_rig.rigging.geometry.tongue_curve import chain_along_curve, midline_points, tongue_control_points

HEAD, TAIL = np.array([[0.0, 0.0, 0.0]]), np.array([[0.0, 10.0, 0.0]])

# (vertex, head radius, tail radius, distance, expected weight), worked out by hand
CASES = [
    ((0.0, -3.0, 0.0), 2.0, 4.0, 3.0, 1 - (1 / 3) ** 2),  # behind the head: |p-h| = 3, r = r_h = 2
    ((0.0, 15.0, 0.0), 2.0, 4.0, 3.0, 1 - (1 / 3) ** 2),  # beyond the tail: |p-t| = 5, r = r_t = 4
    ((0.0, 18.0, 0.0), 2.0, 4.0, 3.0, 0.0),  # beyond the tail, past r_t + D
    ((1.0, 5.0, 0.0), 2.0, 4.0, 3.0, 1.0),  # inside: d = 1 < r = 2 + 0.5 * 2 = 3
    ((4.5, 5.0, 0.0), 2.0, 4.0, 3.0, 0.75),  # fall-off: d = 4.5, r = 3 -> 1 - (1.5/3)^2
    ((0.0, 2.5, 4.0), 2.0, 4.0, 3.0, 1 - (1.5 / 3) ** 2),  # r = 2.5 at a = 2.5, d = 4
    ((7.0, 5.0, 0.0), 2.0, 4.0, 3.0, 0.0),  # outside r + D = 6
    ((4.5, 5.0, 0.0), 2.0, 4.0, 0.0, 0.0),  # zero distance: no fall-off
    ((2.0, 5.0, 0.0), 2.0, 4.0, 0.0, 1.0),  # zero distance, still inside
    ((0.0, -1.0, 0.0), 2.0, 4.0, 0.0, 1.0),  # inside the head sphere
]


@pytest.mark.parametrize(("p", "rh", "rt", "dist", "expected"), CASES)
def test_envelope_weight_hand_cases(p, rh, rt, dist, expected):
    w = envelope_weights(np.array([p]), HEAD, TAIL, [rh], [rt], [dist])
    assert w.dtype == np.float32 and w.shape == (1, 1)
    assert w[0, 0] == pytest.approx(expected, abs=1e-6)


def test_envelope_weights_rotation_invariant_and_not_normalised():
    rng = np.random.default_rng(3)
    pts = rng.uniform(-8, 18, (200, 3))
    w = envelope_weights(pts, HEAD, TAIL, [2.0], [4.0], [3.0])
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    shift = np.array([5.0, -2.0, 7.0])
    w_rot = envelope_weights(pts @ q.T + shift, HEAD @ q.T + shift, TAIL @ q.T + shift, [2.0], [4.0], [3.0])
    np.testing.assert_allclose(w, w_rot, atol=1e-5)
    # two identical bones give the same weight twice: no normalisation across bones
    w2 = envelope_weights(pts, np.vstack([HEAD, HEAD]), np.vstack([TAIL, TAIL]), 2.0, 4.0, 3.0)
    np.testing.assert_allclose(w2[:, 0], w[:, 0])
    np.testing.assert_allclose(w2[:, 1], w[:, 0])
    assert (w2.sum(axis=1) > 1.5).any()


def test_shape_mismatch_rejected():
    with pytest.raises(ValueError, match="same shape"):
        envelope_weights(np.zeros((1, 3)), np.zeros((2, 3)), np.ones((3, 3)), 1, 1, 1)


def _tongue_and_chain(n_bones=10):
    t1, t2, t3 = np.array([0, 10, -5.0]), np.array([0, 28, 3.0]), np.array([0, 46, 2.0])
    q = midline_points(t1, t2, t3)
    verts, faces = procedural_tongue(q, target_vertices=3000)
    p, _ = tongue_control_points(t1, t2, t3)
    joints = chain_along_curve(eval_nurbs(p, 4, 400), n_bones)
    return verts, faces, joints


@pytest.mark.parametrize("radius_scale", [0.1, 0.5, 1.0])
def test_every_procedural_vertex_gets_weight(radius_scale):
    verts, _, joints = _tongue_and_chain()
    rh, rt, dist = envelope_radii_from_mesh(verts, joints[:-1], joints[1:], radius_scale=radius_scale)
    assert rh.shape == rt.shape == dist.shape == (10,)
    np.testing.assert_allclose(rh[1:], rt[:-1])  # connected bones share the joint radius (as Blender does)
    assert np.all(dist >= 10.0)
    w = envelope_weights(verts, joints[:-1], joints[1:], rh, rt, dist)
    assert w.max(axis=1).min() > 0.0


def test_radii_cover_a_far_vertex():
    verts, _, joints = _tongue_and_chain(4)
    far = np.vstack([verts, [[0.0, 30.0, -80.0]]])  # 80 mm under the tongue
    rh, rt, dist = envelope_radii_from_mesh(far, joints[:-1], joints[1:])
    w = envelope_weights(far, joints[:-1], joints[1:], rh, rt, dist)
    assert w[-1].max() > 0.0
    assert dist.max() > 60.0


def test_arc_length_weights_local_at_surface_smooth_at_depth():
    verts, _, joints = _tongue_and_chain()
    w = arc_length_weights(verts, joints)
    assert w.dtype == np.float32 and w.shape == (len(verts), 10)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-5)
    assert w.max(axis=1).min() > 0
    on_joint = arc_length_weights(joints[3:4], joints)[0]  # a point on joint 3: bones 2 and 3
    assert on_joint[2] + on_joint[3] > 0.97 and on_joint[2] == pytest.approx(on_joint[3], abs=0.01)
    below = joints[3] + np.array([0.0, 0.0, -25.0])
    deep = arc_length_weights(below[None], joints)[0]
    assert (deep > 0.02).sum() > (on_joint > 0.02).sum()  # deeper: blended over more bones
    with pytest.raises(ValueError):
        arc_length_weights(verts, np.zeros((3, 3)))


def test_bone_frames_identity_and_rigid_motion():
    joints = np.array([[0, 0, 0], [0, 10, 0], [0, 20, 2.0]])
    rest = bone_frames(joints)
    np.testing.assert_allclose(rest, np.broadcast_to(np.eye(4), rest.shape), atol=1e-12)
    # rotate the whole chain by 30 deg about x and move it: every bone gets that same rigid motion
    a = np.radians(30)
    rot = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    moved = joints @ rot.T + [1.0, 2.0, 3.0]
    m = bone_frames(moved[None], joints)[0]
    pts = np.array([[0.0, 5.0, 1.0], [2.0, 15.0, -1.0]])
    for b in range(2):
        np.testing.assert_allclose(pts @ m[b, :3, :3].T + m[b, :3, 3], pts @ rot.T + [1, 2, 3], atol=1e-9)


def test_bone_frames_stretch_along_bone():
    joints = np.array([[0, 0, 0], [0, 10, 0.0]])
    m = bone_frames(np.array([[[0, 0, 0], [0, 15, 0.0]]]), joints)[0, 0]
    np.testing.assert_allclose(m[:3, :3] @ [0, 10, 0] + m[:3, 3], [0, 15, 0], atol=1e-12)
    np.testing.assert_allclose(m[:3, :3] @ [3, 0, 0] + m[:3, 3], [3, 0, 0], atol=1e-12)  # no XZ scaling


def test_armature_deform_normalises_and_keeps_unweighted_vertices():
    joints = np.array([[0, 0, 0], [0, 10, 0], [0, 20, 0.0]])
    posed = joints + np.array([0.0, 0.0, 5.0])
    mats = bone_frames(posed[None], joints)
    verts = np.array([[0, 5, 0], [0, 15, 0], [50, 50, 50.0]])
    weights = np.array([[2.0, 2.0], [0.3, 0.0], [0.0, 0.0]])
    out = armature_deform(verts, weights, mats)
    np.testing.assert_allclose(out[0, 0], [0, 5, 5])
    np.testing.assert_allclose(out[0, 1], [0, 15, 5])  # a single weight 0.3 still moves fully
    np.testing.assert_allclose(out[0, 2], verts[2])  # zero weight: stays at rest


@pytest.mark.blender
def test_weights_match_blender_operator(bpy):
    """parent_set(ARMATURE_ENVELOPE) writes exactly our weights; connected bones share joint radii."""
    arm = bpy.data.armatures.new("arm")
    arm_ob = bpy.data.objects.new("arm", arm)
    bpy.context.scene.collection.objects.link(arm_ob)
    bpy.context.view_layer.objects.active = arm_ob
    arm_ob.select_set(True)
    bpy.ops.object.mode_set(mode="EDIT")
    joints = np.array([[0, 0, 0], [0, 0.01, 0.002], [0, 0.02, 0.0], [0, 0.03, -0.004]])
    radii = np.array([0.003, 0.006, 0.002, 0.003])
    dist = [0.002, 0.004, 0.0]
    parent = None
    for i in range(3):
        eb = arm.edit_bones.new(f"b{i}")
        eb.head, eb.tail = joints[i], joints[i + 1]
        if parent is not None:
            eb.parent, eb.use_connect = parent, True
        eb.head_radius, eb.tail_radius, eb.envelope_distance = radii[i], radii[i + 1], dist[i]
        parent = eb
    bpy.ops.object.mode_set(mode="OBJECT")
    pts = np.random.default_rng(0).uniform([-0.012, -0.008, -0.012], [0.012, 0.04, 0.012], (2000, 3))
    me = bpy.data.meshes.new("m")
    me.from_pydata(pts.tolist(), [], [])
    mesh_ob = bpy.data.objects.new("m", me)
    bpy.context.scene.collection.objects.link(mesh_ob)
    mesh_ob.select_set(True)
    arm_ob.select_set(True)
    bpy.context.view_layer.objects.active = arm_ob
    bpy.ops.object.parent_set(type="ARMATURE_ENVELOPE")
    blender = np.zeros((len(pts), 3))
    for v in me.vertices:
        for g in v.groups:
            blender[v.index, int(mesh_ob.vertex_groups[g.group].name[1:])] = g.weight
    bones = arm.bones
    np.testing.assert_allclose([b.head_radius for b in bones], radii[:-1], atol=1e-9)
    np.testing.assert_allclose([b.tail_radius for b in bones], radii[1:], atol=1e-9)
    ours = envelope_weights(pts, [b.head_local[:] for b in bones], [b.tail_local[:] for b in bones],
                            [b.head_radius for b in bones], [b.tail_radius for b in bones],
                            [b.envelope_distance for b in bones])
    assert (blender > 0).sum() > 300
    np.testing.assert_allclose(ours, blender, atol=1e-5)
