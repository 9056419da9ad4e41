"""The rig's small Blender builders: triangles, tagged objects, clean removal, vertex groups, world mm.

(``blend_file_meshes`` is tested in test_rig_blender.py.)
"""

from __future__ import annotations

import numpy as np
import pytest

from ema_rig.ema_bvh.errors import SettingsError

pytestmark = pytest.mark.blender

#: A unit square in z = 0 as two triangles (Blender units).
SQUARE_V = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
SQUARE_F = np.array([[0, 1, 2], [0, 2, 3]])


@pytest.fixture
def parts(bpy):
    from ema_rig.rigging.blender import parts

    return parts


@pytest.fixture
def coll(bpy):
    c = bpy.data.collections.new("EMA test")
    bpy.context.scene.collection.children.link(c)
    return c


def _area(v: np.ndarray, f: np.ndarray) -> float:
    t = v[f]
    return float(0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum())


def test_mesh_triangles_splits_quads_and_ngons(bpy, parts):
    # two quads side by side and a pentagon: 2 + 2 + 3 triangles
    v = [(0, 0, 0), (1, 0, 0), (2, 0, 0), (0, 1, 0), (1, 1, 0), (2, 1, 0),
         (0, 3, 0), (2, 3, 0), (2.5, 4, 0), (1, 5, 0), (-0.5, 4, 0)]
    faces = [(0, 1, 4, 3), (1, 2, 5, 4), (6, 7, 8, 9, 10)]
    mesh = bpy.data.meshes.new("quads")
    mesh.from_pydata(v, [], faces)
    ob = bpy.data.objects.new("quads", mesh)
    ob.location = (10.0, 0.0, 0.0)  # ignored: the mesh's own space
    co, tris = parts.mesh_triangles(mesh)
    assert co.dtype == np.float64 and tris.dtype == np.int64
    np.testing.assert_allclose(co, v)
    assert tris.shape == (7, 3)
    for face, n in zip(faces, (2, 2, 3), strict=True):  # each polygon becomes its own triangles
        inside = [t for t in tris if set(t) <= set(face)]
        assert len(inside) == n
        assert set(np.ravel(inside)) == set(face)
    pentagon = np.array(v, float)[list(faces[2])]
    shoelace = 0.5 * abs(np.dot(pentagon[:, 0], np.roll(pentagon[:, 1], -1))
                         - np.dot(pentagon[:, 1], np.roll(pentagon[:, 0], -1)))
    assert _area(co, tris) == pytest.approx(2.0 + shoelace)


def test_new_mesh_object_writes_tags_and_links(bpy, parts, coll):
    created: list = []
    ob = parts.new_mesh_object("plate", "maxilla", "utt1", SQUARE_V, SQUARE_F, coll, created)
    assert created == [ob.data, ob]  # data first: everything made is listed for a failed build
    assert (ob["ema_rig_part"], ob["ema_recording"]) == ("maxilla", "utt1")
    assert ob.name in coll.objects and ob.name not in bpy.context.scene.collection.objects
    co, tris = parts.mesh_triangles(ob.data)
    np.testing.assert_allclose(co, SQUARE_V)
    np.testing.assert_array_equal(tris, SQUARE_F)
    assert all(p.use_smooth for p in ob.data.polygons)
    flat = parts.new_mesh_object("flat", "maxilla", "utt1", SQUARE_V, SQUARE_F, coll, created, smooth=False)
    assert not any(p.use_smooth for p in flat.data.polygons)


def test_new_mesh_object_can_share_a_mesh(bpy, parts, coll):
    created: list = []
    first = parts.new_mesh_object("a", "tongue", "utt1", SQUARE_V, SQUARE_F, coll, created)
    second = parts.new_mesh_object("b", "tongue", "utt2", None, None, coll, created, data=first.data)
    assert second.data == first.data and created == [first.data, first, second]
    assert second["ema_recording"] == "utt2" and len(bpy.data.meshes) == 1


def test_new_empty_is_tagged_linked_and_listed(bpy, parts, coll):
    created: list = []
    ob = parts.new_empty("T1", "coil", "utt1", coll, created, display="SPHERE", size=0.5)
    assert created == [ob] and ob.type == "EMPTY" and ob.data is None
    assert (ob["ema_rig_part"], ob["ema_recording"]) == ("coil", "utt1")
    assert (ob.empty_display_type, ob.empty_display_size) == ("SPHERE", 0.5)
    assert list(coll.objects) == [ob]
    plain = parts.new_empty("T2", "coil", "utt1", coll, created)
    assert (plain.empty_display_type, plain.empty_display_size) == ("PLAIN_AXES", pytest.approx(0.002))


def test_remove_ids_removes_exactly_what_was_made(bpy, parts, coll):
    keep = bpy.data.objects.new("keep", bpy.data.meshes.new("keep"))
    bpy.context.scene.collection.objects.link(keep)
    created: list = [coll]  # listed first, removed last
    parts.new_mesh_object("plate", "maxilla", "utt1", SQUARE_V, SQUARE_F, coll, created)
    parts.new_empty("T1", "coil", "utt1", coll, created)
    parts.new_curve("curve", "utt1", np.array([[0.0, 0, 0], [0, 1, 0], [0, 2, 0], [0, 3, 0]]), coll, created)
    parts.new_chain("chain", "utt1", np.array([[0.0, 0, 0], [0, 1, 0], [0, 2, 0]]), coll, created,
                    bpy.context.scene, bpy.context.view_layer)
    action = bpy.data.actions.new("keys")
    created.append(action)
    bpy.data.objects.remove(bpy.data.objects["T1"])  # already gone: skipped
    parts.remove_ids(created)
    assert list(bpy.data.objects) == [keep] and list(bpy.data.meshes) == [keep.data]
    assert not bpy.data.curves and not bpy.data.armatures and not bpy.data.actions
    assert not bpy.data.collections
    parts.remove_ids(created)  # a second call finds nothing left to remove


def test_write_vertex_groups_rounds_and_leaves_out_zero_weights(bpy, parts, coll):
    v = np.column_stack([np.arange(5.0), np.zeros(5), np.zeros(5)])
    f = np.array([[0, 1, 2], [2, 3, 4]])
    ob = parts.new_mesh_object("m", "tongue", "utt1", v, f, coll, [])
    weights = np.array([[1.0, 0.0],
                        [0.25, 0.75],
                        [0.12345, 0.0004],  # → 0.123 and left out
                        [0.0, 0.5],
                        [0.25, 0.75]])
    parts.write_vertex_groups(ob, ["tongue.000", "tongue.001"], weights)
    assert [g.name for g in ob.vertex_groups] == ["tongue.000", "tongue.001"]
    got = np.zeros((5, 2))
    members = [set(), set()]
    for vert in ob.data.vertices:
        for g in vert.groups:
            got[vert.index, g.group] = g.weight
            members[g.group].add(vert.index)
    np.testing.assert_allclose(got, np.round(weights, 3), atol=1e-6)
    assert members == [{0, 1, 2, 4}, {1, 3, 4}]


def test_write_vertex_groups_makes_empty_groups_too(bpy, parts, coll):
    ob = parts.new_mesh_object("m", "tongue", "utt1", SQUARE_V, SQUARE_F, coll, [])
    parts.write_vertex_groups(ob, ["a", "b"], np.column_stack([np.ones(4), np.zeros(4)]))
    assert [g.name for g in ob.vertex_groups] == ["a", "b"]
    assert all([g.group for g in vert.groups] == [0] for vert in ob.data.vertices)


def test_object_mesh_mm_is_the_evaluated_mesh_in_world_mm(bpy, parts, coll):
    ob = parts.new_mesh_object("plate", "maxilla", "utt1", SQUARE_V * 0.01, SQUARE_F, coll, [])
    ob.location = (0.1, 0.0, 0.02)
    ob.rotation_euler = (0.0, 0.0, np.pi / 2)
    ob.scale = (2.0, 2.0, 2.0)
    mod = ob.modifiers.new("lift", "DISPLACE")  # evaluated: the modifier's 5 mm lift along the normal
    mod.strength, mod.mid_level = 0.005, 0.0
    v, tris = parts.object_mesh_mm(ob)
    rotated = SQUARE_V @ np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]).T
    expected = (rotated * 0.02 + [0.0, 0.0, 0.01] + [0.1, 0.0, 0.02]) * 1000.0  # 10 mm lift after scale 2
    np.testing.assert_allclose(v, expected, atol=1e-4)
    np.testing.assert_array_equal(tris, SQUARE_F)
    v_cm, _ = parts.object_mesh_mm(ob, scale_m_per_mm=0.1)  # other units per mm
    np.testing.assert_allclose(v_cm, expected / 100.0, atol=1e-6)


def test_object_mesh_mm_refuses_what_is_not_a_mesh_with_faces(bpy, parts, coll):
    empty = parts.new_empty("T1", "coil", "utt1", coll, [])
    with pytest.raises(SettingsError, match=r"^expected a mesh object, got 'T1'$"):
        parts.object_mesh_mm(empty)
    with pytest.raises(SettingsError, match=r"^expected a mesh object, got None$"):
        parts.object_mesh_mm(None)
    mesh = bpy.data.meshes.new("points")
    mesh.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [], [])
    ob = bpy.data.objects.new("points", mesh)
    coll.objects.link(ob)
    with pytest.raises(SettingsError, match=r"^mesh object 'points' has no faces$"):
        parts.object_mesh_mm(ob)
