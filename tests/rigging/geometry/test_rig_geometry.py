"""Tongue midline geometry: Blender-compatible NURBS, interpolating control points, bone joints, bind frame."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from ema_rig.ema_bvh.recording import Recording
from ema_rig.ema_bvh.synth import synthetic_speaker
from ema_rig.rigging.geometry.bind import bind_positions, choose_bind_frame
from ema_rig.rigging.geometry.envelope import (
    arc_length_weights,
    armature_deform,
    bone_frames,
    envelope_radii_from_mesh,
    envelope_weights,
)
from ema_rig.rigging.geometry.hinge import fit_hinge, jaw_angle, rotate_about_hinge
from ema_rig.rigging.geometry.nurbs import (
    blender_sample_count,
    eval_nurbs,
    interpolation_matrix,
    nurbs_basis,
    nurbs_knots,
)
from ema_rig.rigging.geometry.procedural import procedural_tongue
from ema_rig.rigging.geometry.tongue_curve import (
    chain_along_curve,
    hook_weights,
    hooked_control_points,
    midline_points,
    midline_tangents,
    move_segments,
    point_displacement,
    polyline_length,
    segment_bone_counts,
    segment_control_points,
    segmented_chain,
    tongue_control_points,
)

T1, T2, T3, JAW = np.array([0.3, 10.7, -5.3]), np.array([0.3, 27.9, 3.0]), np.array([0.3, 45.7, 2.0]), \
    np.array([0.3, 2.0, -15.0])
PTS = np.array([[0, 0, 0], [0, 10, 3], [0, 20, -2], [0, 30, 5], [0, 35, 15], [0, 38, 20.0]])
ROLES = {"tongue_tip": "T1", "tongue_blade": "T2", "tongue_dorsum": "T3", "jaw": "jaw"}


def test_knots_are_blenders_endpoint_knots():
    np.testing.assert_array_equal(nurbs_knots(6, 4), [0, 0, 0, 0, 1, 2, 3, 3, 3, 3])
    np.testing.assert_array_equal(nurbs_knots(3, 5), [0, 0, 0, 1, 1, 1])  # order clamped to the point count
    assert blender_sample_count(6, 4, 12) == 37
    assert blender_sample_count(4, 2, 7) == 22


@pytest.mark.parametrize(("order", "n"), [(2, 4), (3, 5), (4, 4), (4, 6), (5, 6)])
def test_basis_partition_of_unity_and_end_interpolation(order, n):
    u = np.linspace(0, n - min(order, n) + 1, 57)
    basis = nurbs_basis(n, order, u)
    np.testing.assert_allclose(basis.sum(axis=1), 1.0, atol=1e-12)
    assert basis.min() >= -1e-12
    curve = eval_nurbs(PTS[:n], order, 57)
    np.testing.assert_allclose(curve[[0, -1]], PTS[[0, n - 1]], atol=1e-12)


def test_order2_is_the_control_polygon():
    curve = eval_nurbs(PTS, 2, resolution_u=4)
    np.testing.assert_allclose(curve[::4], PTS, atol=1e-12)
    np.testing.assert_allclose(curve[2], 0.5 * (PTS[0] + PTS[1]), atol=1e-12)


@pytest.mark.parametrize("n", [3, 5, 8])
def test_interpolation_matrix_passes_through_points(n):
    rng = np.random.default_rng(n)
    q = np.cumsum(rng.uniform(5, 15, (n, 3)), axis=0)
    m = interpolation_matrix(n, 4)
    np.testing.assert_allclose(m.sum(axis=1), 1.0, atol=1e-12)  # affine: commutes with translation
    curve = eval_nurbs(m @ q, 4, 4001)
    dist, _ = cKDTree(curve).query(q)
    assert dist.max() < 0.05


def test_midline_points_root_goes_back_and_down():
    q = midline_points(T1, T2, T3, n_root=2)
    assert q.shape == (5, 3)
    np.testing.assert_allclose(q[-3:], [T3, T2, T1])
    assert q[0, 2] < q[1, 2] < T3[2]  # descending towards the hyoid
    assert q[0, 1] > T3[1] and q[1, 1] > T3[1]  # behind the dorsum
    root_len = np.linalg.norm(q[1] - q[2]) + np.linalg.norm(q[0] - q[1])
    span = np.linalg.norm(T2 - T1) + np.linalg.norm(T3 - T2)
    assert 0.8 * min(0.9 * span, 45) < root_len <= 0.9 * span + 1e-9
    # the root end points about 80 deg below the tip->dorsum chord
    chord = (T3 - T1) / np.linalg.norm(T3 - T1)
    end_dir = (q[0] - q[1]) / np.linalg.norm(q[0] - q[1])
    assert 50 < np.degrees(np.arccos(end_dir @ chord)) < 90


def test_midline_follows_a_pitched_head():
    """Rotating the coils about x rotates the extrapolated root with them."""
    a = np.radians(35)
    rot = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    q = midline_points(T1, T2, T3)
    q_rot = midline_points(T1 @ rot.T, T2 @ rot.T, T3 @ rot.T)
    np.testing.assert_allclose(q_rot, q @ rot.T, atol=1e-9)


def test_midline_rejects_coincident_coils():
    with pytest.raises(ValueError, match="coincide"):
        midline_points(T1, T1, T3)


def test_control_points_interpolate_coils_and_hooks():
    p, hooks = tongue_control_points(T1, T2, T3, JAW)
    assert p.shape == (5, 3)
    assert hooks == {0: "jaw", 1: "jaw", 2: "tongue_dorsum", 3: "tongue_blade", 4: "tongue_tip"}
    np.testing.assert_allclose(p[-1], T1)  # clamped end: exactly the tip coil
    curve = eval_nurbs(p, 4, 4001)
    dist, _ = cKDTree(curve).query([T1, T2, T3])
    assert dist.max() < 0.02
    _, no_jaw = tongue_control_points(T1, T2, T3)
    assert set(no_jaw) == {2, 3, 4}


def test_plain_hooks_move_points_by_their_coil():
    p, hooks = tongue_control_points(T1, T2, T3, JAW)
    q = midline_points(T1, T2, T3)
    d = np.array([[0.0, 1.0, 2.0], [0.0, -3.0, 0.5]])
    moved = hooked_control_points(p, q, hooks, {"tongue_tip": d, "tongue_blade": 2 * d})
    np.testing.assert_allclose(moved[:, 4] - p[4], d)
    np.testing.assert_allclose(moved[:, 3] - p[3], 2 * d)
    np.testing.assert_allclose(moved[:, :3], np.broadcast_to(p[:3], (2, 3, 3)))
    exact = hooked_control_points(p, q, hooks, {"tongue_blade": d}, exact=True)
    for f in range(2):
        dist, _ = cKDTree(eval_nurbs(exact[f], 4, 4001)).query(T2 + d[f])
        assert dist < 0.02


def test_hook_weights_share_the_root():
    _, hooks = tongue_control_points(T1, T2, T3, JAW)
    w = hook_weights(hooks, 0.3)
    assert w[0] == {"jaw": pytest.approx(0.7), "tongue_dorsum": pytest.approx(0.3)}
    assert w[4] == {"tongue_tip": 1.0}
    d = point_displacement(5, w, {"jaw": np.array([[0.0, 0.0, -10.0]]), "tongue_dorsum": np.array([[0, 10.0, 0]])})
    np.testing.assert_allclose(d[0, 0], [0, 3, -7])
    np.testing.assert_allclose(d[0, 2], [0, 10, 0])
    assert hook_weights(hooks, 0.0)[1] == {"jaw": 1.0}
    with pytest.raises(ValueError):
        hook_weights(hooks, 1.5)


def test_chain_joints_equally_spaced_on_curve():
    p, _ = tongue_control_points(T1, T2, T3, JAW)
    curve = eval_nurbs(p, 4, 2000)
    joints = chain_along_curve(curve, 10)
    assert joints.shape == (11, 3)
    np.testing.assert_allclose(joints[[0, -1]], curve[[0, -1]])
    fine = eval_nurbs(p, 4, 20001)
    assert cKDTree(fine).query(joints)[0].max() < 1e-2
    s = polyline_length(fine)
    arc_at_joint = s[cKDTree(fine).query(joints)[1]]
    np.testing.assert_allclose(np.diff(arc_at_joint), s[-1] / 10, atol=0.05)
    with pytest.raises(ValueError):
        chain_along_curve(curve, 0)


def test_segments_join_smoothly_and_keep_coils_at_joints():
    q = midline_points(T1, T2, T3)
    segs = segment_control_points(q)
    assert segs.shape == (4, 4, 3)
    np.testing.assert_allclose(segs[:, 0], q[:-1])
    np.testing.assert_allclose(segs[:, 3], q[1:])
    # G1 continuity: outgoing and incoming handles are collinear at every inner point
    t = midline_tangents(q)
    for k in range(3):
        out_dir = segs[k + 1, 1] - segs[k + 1, 0]
        in_dir = segs[k, 3] - segs[k, 2]
        np.testing.assert_allclose(np.cross(out_dir, in_dir), 0, atol=1e-9)
        assert out_dir @ t[k + 1] > 0
    counts = segment_bone_counts(q, 10)
    assert counts.sum() == 10 and counts.min() >= 1
    joints = segmented_chain(segs, counts)
    assert len(joints) == 11
    for qi in q:  # every through point is a joint
        assert np.linalg.norm(joints - qi, axis=1).min() < 1e-9
    with pytest.raises(ValueError, match="one bone per segment"):
        segment_bone_counts(q, 3)


def test_moved_segments_still_end_on_the_coils():
    q = midline_points(T1, T2, T3)
    segs = segment_control_points(q)
    d = np.random.default_rng(1).normal(0, 4, (3, len(q), 3))
    moved = move_segments(segs, d)
    np.testing.assert_allclose(moved[:, :, 0], q[None, :-1] + d[:, :-1])
    np.testing.assert_allclose(moved[:, :, 3], q[None, 1:] + d[:, 1:])


def _recording(positions: np.ndarray, valid: np.ndarray | None = None) -> Recording:
    n = len(positions)
    coils = ("T1", "T2", "T3", "jaw", "ref")
    return Recording(coils, np.arange(n) / 100.0, positions, None,
                     np.ones((n, 5), bool) if valid is None else valid, 100.0)


def test_bind_frame_picks_the_median_like_frame():
    rng = np.random.default_rng(7)
    base = np.array([T1, T2, T3, JAW, [0, 0, 0]])
    pos = base + rng.normal(0, 3, (41, 5, 3))
    pos[17] = base + 0.01  # the configuration nearest the median
    rec = _recording(pos)
    assert choose_bind_frame(rec, ROLES) == 17
    valid = np.ones((41, 5), bool)
    valid[17, 1] = False  # T2 missing there: frame 17 is no candidate
    choice = choose_bind_frame(_recording(pos, valid), ROLES)
    assert choice != 17
    med = np.median(np.delete(pos, 17, axis=0)[:, :4], axis=0)
    cost = ((np.delete(pos, 17, axis=0)[:, :4] - med) ** 2).sum(axis=(1, 2))
    assert choice == np.delete(np.arange(41), 17)[np.argmin(cost)]
    # the reference coil does not take part
    pos2 = pos.copy()
    pos2[17, 4] += 500.0
    assert choose_bind_frame(_recording(pos2), ROLES) == 17
    assert set(bind_positions(rec, ROLES, 17)) == set(ROLES)


def test_bind_frame_needs_valid_tongue():
    pos = np.tile(np.array([T1, T2, T3, JAW, [0, 0, 0]]), (5, 1, 1))
    valid = np.ones((5, 5), bool)
    valid[:, 2] = False
    with pytest.raises(ValueError, match="no frame"):
        choose_bind_frame(_recording(pos, valid), ROLES)
    with pytest.raises(ValueError, match="needed"):
        choose_bind_frame(_recording(pos), {"tongue_tip": "T1"})


def _simulate(segmented: bool, seed: int, arc_weights: bool = False) -> tuple[float, float]:
    """Worst per-axis correlation and mean distance between each coil and its nearest tongue vertex."""
    rec, _ = synthetic_speaker(head_motion=False, duration_s=3.0, seed=seed)
    b = choose_bind_frame(rec, ROLES)
    pos = rec.positions
    t1, t2, t3, jw = pos[b, :4]
    q = midline_points(t1, t2, t3)
    verts, _ = procedural_tongue(q, target_vertices=2500)
    hinge = fit_hinge(rec.position("jaw"))
    angle = jaw_angle(rec.position("jaw"), hinge.center_mm, jw)
    root = rotate_about_hinge(q[:2], hinge.center_mm, angle) - q[:2]
    frames = np.arange(0, rec.n_frames, 5)
    disp = {"tongue_tip": pos[frames, 0] - t1, "tongue_blade": pos[frames, 1] - t2,
            "tongue_dorsum": pos[frames, 2] - t3, "jaw": root[frames]}
    p, hooks = tongue_control_points(t1, t2, t3, jw)
    weights = hook_weights(hooks, 0.5)
    if segmented:
        segs = segment_control_points(q)
        counts = segment_bone_counts(q, 10)
        rest = segmented_chain(segs, counts)
        moved = move_segments(segs, point_displacement(len(q), weights, disp))
        joints = np.array([segmented_chain(m, counts) for m in moved])
    else:
        rest = chain_along_curve(eval_nurbs(p, 4, 400), 10)
        moved = hooked_control_points(p, q, weights, disp)
        joints = np.array([chain_along_curve(eval_nurbs(m, 4, 400), 10) for m in moved])
    if arc_weights:
        w = arc_length_weights(verts, rest)
    else:
        rh, rt, dist = envelope_radii_from_mesh(verts, rest[:-1], rest[1:], radius_scale=0.25)
        w = envelope_weights(verts, rest[:-1], rest[1:], rh, rt, dist)
    near = cKDTree(verts).query(pos[b, :3])[1]
    track = armature_deform(verts[near], w[near], bone_frames(joints, rest))
    coil = pos[frames, :3]
    corr = min(np.corrcoef(track[:, k, a], coil[:, k, a])[0, 1] for k in range(3) for a in (1, 2))
    return corr, float(np.linalg.norm(track - coil, axis=2).mean())


@pytest.mark.parametrize("seed", [0, 1])
def test_rig_model_tracks_coils(seed):
    """The numpy model of the whole rig: the vertex nearest each coil follows it (r >= 0.95)."""
    corr_seg, err_seg = _simulate(True, seed)
    assert corr_seg >= 0.98 and err_seg < 1.5
    corr_single, err_single = _simulate(False, seed)
    assert corr_single >= 0.9 and err_single < 2.0
    assert corr_seg > corr_single
    corr_arc, err_arc = _simulate(True, seed, arc_weights=True)
    assert corr_arc >= 0.995 and err_arc < 0.8


@pytest.mark.blender
def test_eval_nurbs_matches_blender(bpy):
    rng = np.random.default_rng(5)
    for order, n, res in [(2, 4, 5), (3, 5, 7), (4, 4, 8), (4, 6, 12), (4, 5, 9), (5, 6, 6)]:
        pts = np.cumsum(rng.uniform(-10, 20, (n, 3)), axis=0) * 0.01
        crv = bpy.data.curves.new("c", type="CURVE")
        crv.dimensions = "3D"
        spl = crv.splines.new("NURBS")
        spl.points.add(n - 1)
        spl.points.foreach_set("co", np.column_stack([pts, np.ones(n)]).ravel())
        spl.order_u, spl.use_endpoint_u, spl.resolution_u = order, True, res
        ob = bpy.data.objects.new("c", crv)
        bpy.context.scene.collection.objects.link(ob)
        ev = ob.evaluated_get(bpy.context.evaluated_depsgraph_get())
        me = ev.to_mesh()
        got = np.array([v.co[:] for v in me.vertices])
        ev.to_mesh_clear()
        ours = eval_nurbs(pts, order, resolution_u=res)
        assert got.shape == ours.shape
        np.testing.assert_allclose(got, ours, atol=2e-6)


def test_pure_modules_import_without_bpy():
    import subprocess
    import sys

    code = ("import sys; sys.modules['bpy'] = None; sys.modules['mathutils'] = None\n"
            "import ema_rig.rigging.geometry.bind, ema_rig.rigging.plan.spec, ema_rig.rigging.geometry.roles\n"
            "import ema_rig.rigging.geometry.procedural, ema_rig.rigging.geometry.placement\n")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


@pytest.mark.blender
def test_spline_ik_puts_equal_bones_at_equal_arc_length(bpy):
    """The numpy rig model's assumption: FIT_CURVE Spline IK joints = chain_along_curve on the curve."""
    scene = bpy.context.scene
    pts = np.array([[0, 0, 0], [0, 0.02, 0.015], [0, 0.04, -0.01], [0, 0.06, 0.02], [0, 0.07, 0.0]])
    crv = bpy.data.curves.new("c", type="CURVE")
    crv.dimensions = "3D"
    spl = crv.splines.new("NURBS")
    spl.points.add(len(pts) - 1)
    spl.points.foreach_set("co", np.column_stack([pts, np.ones(len(pts))]).ravel())
    spl.order_u, spl.use_endpoint_u, spl.resolution_u = 4, True, 64
    curve_ob = bpy.data.objects.new("c", crv)
    scene.collection.objects.link(curve_ob)
    arm = bpy.data.armatures.new("a")
    arm_ob = bpy.data.objects.new("a", arm)
    scene.collection.objects.link(arm_ob)
    bpy.context.view_layer.objects.active = arm_ob
    arm_ob.select_set(True)
    bpy.ops.object.mode_set(mode="EDIT")
    parent = None
    for i in range(6):  # bound along a straight line: Spline IK refits them to the curve
        eb = arm.edit_bones.new(f"b{i}")
        eb.head, eb.tail = (0, 0.012 * i, 0), (0, 0.012 * (i + 1), 0)
        if parent is not None:
            eb.parent, eb.use_connect = parent, True
        parent = eb
    bpy.ops.object.mode_set(mode="OBJECT")
    con = arm_ob.pose.bones["b5"].constraints.new("SPLINE_IK")
    con.target, con.chain_count, con.y_scale_mode, con.xz_scale_mode = curve_ob, 6, "FIT_CURVE", "NONE"
    bpy.context.view_layer.update()
    pose = arm_ob.pose.bones
    joints = np.array([pose[f"b{i}"].head[:] for i in range(6)] + [pose["b5"].tail[:]])
    np.testing.assert_allclose(joints, chain_along_curve(eval_nurbs(pts, 4, 5000), 6), atol=1e-5)
