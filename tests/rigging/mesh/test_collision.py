"""Tongue–maxilla collision: exact penetration depths (numpy), and the Shrinkwrap that removes them in Blender."""

from __future__ import annotations

import math
import types

import numpy as np
import pytest

from ema_rig.ema_bvh.synth import synthetic_speaker
from ema_rig.rigging.geometry.procedural import procedural_maxilla, uv_sphere
from ema_rig.rigging.mesh.collision import (
    MeshDistance,
    PenetrationTracker,
    closest_points_on_triangles,
    feature_of,
    penetration_summary,
)
from ema_rig.rigging.plan.spec import RigSpec


def _box(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """A closed axis-aligned box, outward normals (12 triangles)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    v = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    f = [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]
    return v, np.array(f)


BOX = _box([-10, -10, -10], [10, 10, 10])


# ----------------------------------------------------------------------------- numpy
def test_depth_inside_a_box_and_a_sphere():
    md = MeshDistance(*BOX)
    pts = np.array([[0, 0, 8.0], [0, 0, 13.0], [9.0, 9.0, 0.0], [9.5, 9.0, 8.0], [11, 12, 0], [0, 0, 0]])
    np.testing.assert_allclose(md.depth(pts), [2.0, 0.0, 1.0, 0.5, 0.0, 10.0], atol=1e-12)
    sd = md.signed_distance(pts)
    np.testing.assert_allclose(sd, [-2.0, 3.0, -1.0, -0.5, math.hypot(1, 2), -10.0], atol=1e-12)
    assert md.closed == [True]
    # a sphere of radius 20 mm: a point 2 mm under the surface is 2 mm deep, up to the facets' sagitta
    v, f = uv_sphere(20.0, 48)
    d = MeshDistance(v, f).depth(np.array([[0.0, 0.0, 18.0], [18.0, 0.0, 0.0], [0.0, 0.0, 22.0]]))
    sagitta = 20.0 * (1 - math.cos(math.pi / 48))
    assert np.all(np.abs(d[:2] - 2.0) <= sagitta) and d[2] == 0.0


def test_closest_points_match_dense_sampling():
    rng = np.random.default_rng(3)
    tri = rng.normal(size=(200, 3, 3)) * 5
    p = rng.normal(size=(200, 3)) * 8
    cp, feat = closest_points_on_triangles(p, tri[:, 0], tri[:, 1], tri[:, 2])
    d = np.linalg.norm(p - cp, axis=1)
    n = 60
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    keep = i + j <= n
    w = np.stack([1 - (i[keep] + j[keep]) / n, i[keep] / n, j[keep] / n], axis=1)
    dense = np.einsum("gk,tkd->tgd", w, tri)
    sampled = np.linalg.norm(dense - p[:, None], axis=2).min(axis=1)
    assert np.all(d <= sampled + 1e-9) and np.all(d >= sampled - 0.2)
    # the feature codes agree with the barycentric classification of the result
    assert np.mean(feature_of(tri, cp, eps=1e-9) == feat) > 0.97
    assert set(np.unique(feat)) == set(range(7))


def test_open_surface_and_overlapping_parts():
    sheet = (np.array([[0, 0, 0], [10, 0, 0], [10, 10, 0], [0, 10, 0.0]]), np.array([[0, 1, 2], [0, 2, 3]]))
    md = MeshDistance(*sheet)
    assert md.closed == [False]
    # behind the sheet (normal +z) over its interior: inside; beyond its edge: outside (nearest on the boundary)
    np.testing.assert_allclose(md.depth(np.array([[5, 5, -1.5], [5, 5, 1.0], [12, 5, -1.0]])), [1.5, 0, 0])
    # two overlapping boxes: the deeper part wins (2 mm into each at x = 8); inside only one is inside
    v1, f1 = _box([0, 0, 0], [10, 10, 10])
    v2, f2 = _box([6, 0, 0], [20, 10, 10])
    two = MeshDistance(np.vstack([v1, v2]), np.vstack([f1, f2 + len(v1)]))
    assert len(two.parts) == 2
    np.testing.assert_allclose(two.depth(np.array([[8, 5, 5.0], [2, 5, 1.0], [15, 5, 9.5], [25, 5, 5]])),
                               [2.0, 1.0, 0.5, 0.0])  # per part: not the depth into the union


def test_far_points_and_validation():
    md = MeshDistance(*BOX, max_distance_mm=5.0)
    sd = md.signed_distance(np.array([[0, 0, 14.0], [0, 0, 16.0], [1, 1, 1.0], [0, 0, 6.0]]))
    # beyond max_distance_mm of the surface a point is not looked up: outside, even 9 mm deep inside
    np.testing.assert_array_equal(sd, [4.0, np.inf, np.inf, -4.0])
    for bad in ((np.zeros((3, 2)), np.array([[0, 1, 2]])), (np.zeros((3, 3)), np.array([[0, 1, 5]])),
                (np.full((3, 3), np.nan), np.array([[0, 1, 2]])), (np.zeros((3, 3)), np.zeros((0, 3), int))):
        with pytest.raises(ValueError):
            MeshDistance(*bad)
    with pytest.raises(ValueError):
        MeshDistance(*BOX, resolution_mm=0)


def test_external_nearest_and_tracker_agree_with_exact():
    v, f = procedural_maxilla(np.zeros(3))
    md = MeshDistance(v, f)
    rng = np.random.default_rng(5)
    start = rng.uniform(v.min(axis=0), v.max(axis=0), (200, 3))
    exact = md.signed_distance(start)

    def nearest(i, p):  # the built-in search, perturbed like a float32 search would be
        rows, cp, tri, _ = md.closest(i, p)
        out, t = np.zeros((len(p), 3)), np.full(len(p), -1)
        out[rows], t[rows] = cp + rng.normal(0, 1e-7, cp.shape), tri
        return out, t

    np.testing.assert_allclose(md.signed_distance(start, nearest), exact, atol=1e-5)
    assert (exact < 0).sum() > 10  # some points are inside
    tracker = PenetrationTracker(md)
    walk = start + np.cumsum(rng.normal(0, 0.05, (15, *start.shape)), axis=0)
    for p in walk:
        np.testing.assert_array_equal(tracker.depth(p), md.depth(p))
    assert tracker.evaluated < 0.5 * walk.size / 3  # most points were skipped as far outside


def test_summary_and_spec_field():
    s = penetration_summary(np.array([0.0, 0.2, 0.0005, 0.0]))
    assert s == {"frames_with_penetration_share": 0.25, "max_depth_mm": 0.2, "frames": 4}
    spec = RigSpec(roles={"tongue_tip": "T1"}, collision=False)
    assert RigSpec.from_dict(spec.to_dict()).collision is False
    d = spec.to_dict()
    del d["collision"]  # a spec saved before the field existed
    assert RigSpec.from_dict(d).collision is True and RigSpec(roles={}).collision is True


def test_cli_flag():
    from ema_rig.rigging import cli
    from ema_rig.rigging.cli.args import spec_from_args

    rec = synthetic_speaker(duration_s=0.3)[0]
    parse = cli.build_parser().parse_args
    assert spec_from_args(parse(["build", "r.ema", "-o", "x.blend"]), rec).collision is True
    assert spec_from_args(parse(["build", "r.ema", "-o", "x.blend", "--no-collision"]), rec).collision is False


# ----------------------------------------------------------------------------- Blender
DROP_MM = 4.0  # the maxilla lowered this much: the synthetic tongue (>= 2.6 mm below its palate) presses in


@pytest.fixture
def bc(bpy):
    from ema_rig.rigging.blender import collision as blender_collision

    return blender_collision


@pytest.fixture
def pen(bpy):
    from ema_rig.rigging.blender import penetration

    return penetration


def _following(rig, samples) -> float:
    """Min per-axis r of each tongue coil vs its followed vertex (the rig evaluation, on those sample indices)."""
    from ema_rig.rigging.blender.evaluate import evaluate_rig

    coils = evaluate_rig(rig, frames=samples, jaw=False, penetration=False)["coils"]
    return min(r for c in coils.values() for r in c["r"] if r is not None)


def test_collision_removes_penetration(bpy, bc, pen):
    rig = _pressed_rig(2.0)
    rec = rig.recording
    assert [m.type for m in rig.tongue.modifiers] == ["ARMATURE"]
    before = pen.measure_penetration(rig)
    assert len(before["frames"]) == rec.n_frames and before["per_frame_max"].shape == (rec.n_frames,)
    assert before["frames_with_penetration_share"] > 0.3 and before["max_depth_mm"] > 1.0  # a real test case
    samples = np.arange(0, rec.n_frames, 5)
    r_before = _following(rig, samples)

    mods = bc.add_collision(rig)
    assert [m.type for m in rig.tongue.modifiers] == ["ARMATURE", "NODES"]
    assert bc.find_collision(rig) == mods and rig.tongue["ema_collision_method"] == "project"
    assert any(n.bl_idname == "GeometryNodeObjectInfo" and n.inputs["Object"].default_value == rig.maxilla
               for n in mods[0].node_group.nodes)
    groups = {g.name: g.index for g in rig.tongue.vertex_groups}
    members = {name: sum(1 for v in rig.tongue.data.vertices for g in v.groups if g.group == index)
               for name, index in groups.items() if name.startswith("EMA collision")}
    assert 0 < members[bc.COLLISION_PROJECT_GROUP] <= members[bc.COLLISION_GROUP] < len(rig.tongue.data.vertices)
    after = pen.measure_penetration(rig)
    print(f"\nsynthetic, maxilla {DROP_MM} mm low: before {before['frames_with_penetration_share']:.1%} of samples,"
          f" {before['max_depth_mm']:.2f} mm; after {after['frames_with_penetration_share']:.1%},"
          f" {after['max_depth_mm']:.3f} mm")
    assert after["frames_with_penetration_share"] <= 0.01 and after["max_depth_mm"] <= 0.5
    assert _following(rig, samples) >= r_before - 0.01
    tree = mods[0].node_group.name
    assert bc.remove_collision(rig) and [m.type for m in rig.tongue.modifiers] == ["ARMATURE"]
    assert bc.COLLISION_GROUP not in rig.tongue.vertex_groups
    assert tree not in bpy.data.node_groups
    assert not [a.name for a in rig.tongue.data.attributes if a.name.startswith("ema_collision_")]


def _pressed_rig(duration_s: float):
    """The synthetic speaker's rig without collision, its maxilla ``DROP_MM`` low (the tongue presses into it)."""
    from ema_rig.rigging.blender.rig import build_rig

    rec, truth = synthetic_speaker(duration_s=duration_s, head_motion=False)  # head frame = world, incisor at 0
    low = np.array([0.0, 0.0, DROP_MM])
    return build_rig(rec, RigSpec.from_recording(rec, collision=False),
                     meshes={"maxilla": procedural_maxilla(-low, truth.palate - low)})


def _evaluated(bpy, rig, frames) -> np.ndarray:
    from ema_rig.rigging.blender.anim import evaluated_vertices, goto_frame

    out = []
    for f in frames:
        goto_frame(bpy.context.scene, float(f))
        out.append(evaluated_vertices(rig.tongue, bpy.context.evaluated_depsgraph_get(), local=True))
    return np.array(out, dtype=np.float64)


def test_nodes_collision_moves_what_the_shrinkwraps_move(bpy, bc):
    """The Geometry Nodes collision (default) puts the tongue where the two Shrinkwraps put it, sample by sample.

    The safe-ball filter skips the rays of vertices that cannot be inside: no vertex the Shrinkwraps move is
    left; the rare differences are vertices the armature puts on the surface itself (within a micrometre),
    which either side of it resolves.
    """
    from ema_rig.rigging.blender.rig_read import sample_frames

    rig = _pressed_rig(2.0)
    frames = sample_frames(rig.recording_collection)[::2]
    armature = _evaluated(bpy, rig, frames)
    bc.add_collision(rig, method="shrinkwrap")
    assert [m.type for m in rig.tongue.modifiers] == ["ARMATURE", "SHRINKWRAP", "SHRINKWRAP"]
    ref = _evaluated(bpy, rig, frames)
    mods = bc.add_collision(rig)
    assert [m.type for m in rig.tongue.modifiers] == ["ARMATURE", "NODES"] and len(mods) == 1
    attrs = {a.name for a in rig.tongue.data.attributes if a.name.startswith("ema_collision_")}
    assert attrs == {f"ema_collision_{kind}{k}" for kind in ("ball", "radius") for k in range(1 + bc.SAFE_POSES)}
    got = _evaluated(bpy, rig, frames)
    moved_ref = np.linalg.norm(ref - armature, axis=2) > 1e-9
    moved = np.linalg.norm(got - armature, axis=2) > 1e-9
    assert moved_ref.sum() > 1000  # a real test: the tongue presses into the lowered palate
    np.testing.assert_array_equal(moved, moved_ref)
    diff = np.linalg.norm(got - ref, axis=2) / rig.scale
    assert np.mean(diff[moved_ref] < 1e-4) > 0.99 and diff.max() <= 0.3  # mm; at most about the offset
    # the filter holds for any motion: without the recording's poses (rest pose only) nothing changes
    bc.add_collision(rig, poses=0)
    np.testing.assert_allclose(_evaluated(bpy, rig, frames), got, atol=1e-9)


def test_nodes_collision_through_the_object_transforms(bpy, bc):
    """A maxilla object moved and turned, its mesh moved back (the same surface in the world): the tree then
    goes through the transform nodes and moves the tongue where the plain tree moved it."""
    from mathutils import Matrix

    from ema_rig.rigging.blender.rig_read import sample_frames

    rig = _pressed_rig(1.0)
    frames = sample_frames(rig.recording_collection)[::4]
    armature = _evaluated(bpy, rig, frames)
    bc.add_collision(rig)
    plain = _evaluated(bpy, rig, frames)
    turn = Matrix.Translation((0.01, -0.02, 0.005)) @ Matrix.Rotation(0.3, 4, "Z") @ Matrix.Rotation(-0.2, 4, "X")
    rig.maxilla.data.transform(turn.inverted())
    rig.maxilla.matrix_world = turn @ rig.maxilla.matrix_world
    mods = bc.add_collision(rig)
    assert any(n.bl_idname == "FunctionNodeTransformPoint" for n in mods[0].node_group.nodes)
    through = _evaluated(bpy, rig, frames)
    assert (np.linalg.norm(plain - armature, axis=2) > 1e-9).sum() > 100  # a real test: vertices move
    np.testing.assert_allclose(through, plain, atol=2e-6)  # metres: float32 rounding of the turned meshes


def test_build_rig_collision_flag_and_failure(bpy, bc, monkeypatch):
    from ema_rig.rigging.blender import rig as blender_rig

    rec = synthetic_speaker(duration_s=0.5)[0]
    rig = blender_rig.build_rig(rec, RigSpec.from_recording(rec, markers=False))
    assert [m.name for m in rig.tongue.modifiers] == ["EMA tongue rig", bc.COLLISION_MODIFIER]
    # the build adds the collision with the recording at hand: safe balls at the rest pose and at its poses
    radii = {a.name for a in rig.tongue.data.attributes if a.name.startswith("ema_collision_radius")}
    assert len(radii) == 1 + bc.SAFE_POSES
    coll = next(c for c in bpy.data.collections if rig.collection.name in c.children)
    assert rig.spec.collision and blender_rig.find_rig(coll).spec.collision
    off = blender_rig.build_rig(rec, RigSpec.from_recording(rec, markers=False, collision=False))
    assert not [m for m in off.tongue.modifiers if m.type == "SHRINKWRAP"] and not bc.find_collision(off)
    counts = {k: len(getattr(bpy.data, k)) for k in ("objects", "meshes", "collections", "armatures", "curves",
                                                      "actions")}

    def boom(*args, **kwargs):
        raise RuntimeError("collision failed")

    monkeypatch.setattr(blender_rig, "add_collision", boom)
    coll_off = next(c for c in bpy.data.collections if off.collection.name in c.children)
    with pytest.raises(RuntimeError, match="collision failed"):  # a rebuild fails: the old rig stays
        blender_rig.build_rig(coll_off, RigSpec.from_recording(rec, markers=False))
    assert {k: len(getattr(bpy.data, k)) for k in counts} == counts
    assert blender_rig.find_rig(coll_off).tongue == off.tongue
    with pytest.raises(ValueError, match="method"):
        bc.add_collision(rig, method="magic")


def test_measure_on_a_hand_made_case(bpy, bc, pen):
    """Tongue vertices placed 2 mm (and 0.5 mm) inside a box 'maxilla': measured as such, frame by frame."""
    from ema_rig.rigging.blender import parts

    s = 0.001
    coll = bpy.data.collections.new("hand")
    bpy.context.scene.collection.children.link(coll)
    created: list = []
    box = parts.new_mesh_object("box", "maxilla", "hand", BOX[0] * s, BOX[1], coll, created, smooth=False)
    pts = np.array([[0, 0, 8.0], [30, 0, 0], [0, 9.5, 0], [0, 0, -30]])
    tongue = parts.new_mesh_object("t", "tongue", "hand", pts * s, np.array([[0, 1, 2], [0, 2, 3]]), coll, created)
    rig = types.SimpleNamespace(tongue=tongue, maxilla=box, scale=s, collection=coll,
                                recording_collection=None)  # a hand-made rig, in no recording collection
    tongue.animation_data_create()
    tongue.location = (0.0, 0.0, 0.0)
    tongue.keyframe_insert("location", frame=1)
    tongue.location = (0.0, 0.0, 0.005)  # frame 3: 5 mm up, the first vertex now outside the box
    tongue.keyframe_insert("location", frame=3)
    m = pen.measure_penetration(rig, [1, 2, 3])
    np.testing.assert_allclose(m["per_frame_max"], [2.0, 0.5, 0.5], atol=1e-4)  # frame 2: 2.5 mm up
    np.testing.assert_array_equal(m["per_frame_count"], [2, 1, 1])
    assert m["frames_with_penetration_share"] == 1.0 and m["max_depth_mm"] == pytest.approx(2.0, abs=1e-4)
    with pytest.raises(ValueError, match="recording"):
        pen.measure_penetration(rig)


def test_evaluation_reports_penetration(bpy, bc, pen):
    """``evaluate_rig`` measures the penetration in its own pass, equal to ``measure_penetration`` on those samples."""
    from ema_rig.rigging.blender.evaluate import evaluate_rig
    from ema_rig.rigging.cli.evaluate import format_result

    rig = _pressed_rig(1.0)
    res = evaluate_rig(rig, frames=60)
    got = res["palate_penetration"]
    assert got["collision"] is False and got["tolerance_mm"] == 1e-3
    from ema_rig.rigging.blender.evaluate import sample_rig

    frames = sample_rig(rig, frames=60, penetration=False).scene_frames
    ref = pen.measure_penetration(rig, frames)
    assert got["samples_share"] == pytest.approx(ref["frames_with_penetration_share"]) and got["samples_share"] > 0.3
    assert got["max_depth_mm"] == pytest.approx(ref["max_depth_mm"], abs=1e-6) and got["max_depth_mm"] > 1.0
    assert "palate_penetration" not in evaluate_rig(rig, frames=10, penetration=False)
    assert "inside the maxilla in" in format_result(res)[-1] and "collision off" in format_result(res)[-1]
    bc.add_collision(rig)
    after = evaluate_rig(rig, frames=60)["palate_penetration"]
    assert after["collision"] is True and after["samples_share"] <= 0.01 and after["max_depth_mm"] <= 0.5


def test_blender_nearest_agrees_with_exact(bpy, bc, pen):
    """The BVH-tree search used in Blender finds what the exact numpy search finds, vertices and far points too."""
    v, f = procedural_maxilla(np.zeros(3))
    md = MeshDistance(v, f, max_distance_mm=15.0)
    rng = np.random.default_rng(11)
    pts = np.vstack([rng.uniform(v.min(axis=0) - 5, v.max(axis=0) + 5, (400, 3)),
                     v[rng.integers(0, len(v), 100)] + rng.normal(0, 2.0, (100, 3))])  # nearest often a vertex
    exact = md.signed_distance(pts)
    found = md.signed_distance(pts, pen.bvh_nearest(md))
    finite = np.isfinite(exact)
    assert finite.sum() > 300 and (exact < 0).sum() > 20
    np.testing.assert_array_equal(np.isfinite(found), finite)
    np.testing.assert_allclose(found[finite], exact[finite], atol=1e-4)
