"""Small builders for the rig's Blender data: meshes, hooked NURBS curves, bone chains, vertex groups.

Everything goes through ``bpy.data`` and ``foreach_set`` (no operators except
the one edit-mode switch bones need).  Coordinates passed in are Blender units
(the caller scales from mm once).  Every created data-block is appended to a
``created`` list so a failed build can delete exactly what it made.
"""

from __future__ import annotations

from collections.abc import Sequence

import bpy
import numpy as np
from mathutils import Matrix

from ...ema_bvh.errors import SettingsError

__all__ = [
    "CURVE_RESOLUTION",
    "add_hooks",
    "blend_file_meshes",
    "mesh_triangles",
    "new_chain",
    "new_curve",
    "object_mesh_mm",
    "new_empty",
    "new_mesh_object",
    "remove_ids",
    "scale_free_parent_inverse",
    "spline_ik",
    "write_vertex_groups",
]

#: Curve tessellation: Spline IK follows the tessellated path, so it must be fine (< 0.01 mm chord error).
CURVE_RESOLUTION = 32
#: Vertex-group weights are rounded to this many decimals and written one ``vg.add`` per distinct value.
WEIGHT_DECIMALS = 3


def mesh_triangles(mesh: bpy.types.Mesh) -> tuple[np.ndarray, np.ndarray]:
    """``(vertices (V, 3) float64 in the mesh's own space, triangles (T, 3) int64)`` of a mesh data-block.

    Polygons are split as Blender splits them (``loop_triangles``); bulk reads only.
    """
    mesh.calc_loop_triangles()
    co = np.empty(3 * len(mesh.vertices), np.float32)
    mesh.vertices.foreach_get("co", co)
    tris = np.empty(3 * len(mesh.loop_triangles), np.int32)
    mesh.loop_triangles.foreach_get("vertices", tris)
    return co.reshape(-1, 3).astype(np.float64), tris.reshape(-1, 3).astype(np.int64)


def _file_world(ob: bpy.types.Object) -> np.ndarray:
    """World matrix of an object appended from a file (not evaluated: from its own and its parents' transforms)."""
    m = np.array(ob.matrix_basis, dtype=np.float64)
    if ob.parent is not None:
        m = _file_world(ob.parent) @ np.array(ob.matrix_parent_inverse, dtype=np.float64) @ m
    return m


def blend_file_meshes(path: str, names: Sequence[str], *, scale_mm: float = 1.0,
                      axes: str | Sequence[Sequence[float]] | None = None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Mesh objects of a .blend file as ``{name: (vertices mm, triangles)}`` in canonical axes.

    Vertices are in the file's world space (each object's transform and its
    parents' applied; parent bones and constraints are not), times
    ``scale_mm`` (mm per Blender unit of that file, e.g. 10 for artimate's cm)
    and mapped by ``axes`` (a preset of :func:`..mesh.io.axes_matrix`).  Nothing
    loaded stays in ``bpy.data``.  ValueError names a missing object.
    """
    from ..geometry.axes import axes_matrix, transform_mesh

    with bpy.data.libraries.load(str(path)) as (src, dst):
        missing = [n for n in names if n not in src.objects]
        if missing:
            raise SettingsError(f"{path}: no object(s) {missing}; it has {sorted(src.objects)}")
        dst.objects = list(names)
    out = {}
    try:
        for name, ob in zip(names, dst.objects, strict=True):
            if ob.type != "MESH":
                raise SettingsError(f"{path}: object {name!r} is a {ob.type}, not a mesh")
            v, f = mesh_triangles(ob.data)
            m = _file_world(ob)
            out[name] = transform_mesh(v @ m[:3, :3].T + m[:3, 3], f, scale_mm, axes_matrix(axes))
    finally:
        for ob in dst.objects:
            data = ob.data
            bpy.data.objects.remove(ob)
            if data is not None and data.users == 0 and isinstance(data, bpy.types.Mesh):
                bpy.data.meshes.remove(data)
    return out


def remove_ids(created: Sequence[bpy.types.ID]) -> None:
    """Delete data-blocks made by a failed build (objects first, then their data, then collections)."""
    order = {"Object": 0, "Mesh": 1, "Curve": 1, "Armature": 1, "Action": 1, "Collection": 2}
    pools = {"Object": "objects", "Mesh": "meshes", "Curve": "curves", "Armature": "armatures",
             "Action": "actions", "Collection": "collections"}
    alive = []
    for block in created:
        try:
            kind = type(block).__name__
            block.name  # noqa: B018 - raises ReferenceError once the block is gone
        except ReferenceError:
            continue
        alive.append((order.get(kind, 1), kind, block))
    for _, kind, block in sorted(alive, key=lambda x: x[0]):
        pool = getattr(bpy.data, pools.get(kind, ""), None)
        if pool is None:
            continue
        try:
            if kind == "Object":
                pool.remove(block, do_unlink=True)
            else:
                pool.remove(block)
        except ReferenceError:
            pass


def _tag(block: bpy.types.ID, part: str, recording: str) -> None:
    block["ema_rig_part"] = part
    block["ema_recording"] = recording


def new_empty(name: str, part: str, recording: str, collection: bpy.types.Collection,
              created: list, *, display: str = "PLAIN_AXES", size: float = 0.002) -> bpy.types.Object:
    """An Empty linked to ``collection`` and tagged with ``ema_rig_part``/``ema_recording``."""
    ob = bpy.data.objects.new(name, None)
    created.append(ob)
    ob.empty_display_type = display
    ob.empty_display_size = size
    _tag(ob, part, recording)
    collection.objects.link(ob)
    return ob


def new_mesh_object(name: str, part: str, recording: str, vertices: np.ndarray, faces: np.ndarray,
                    collection: bpy.types.Collection, created: list, *, smooth: bool = True,
                    data: bpy.types.Mesh | None = None) -> bpy.types.Object:
    """A mesh object from triangle arrays (bulk ``foreach_set``), or sharing an existing mesh ``data``.

    ``smooth`` shades the new mesh smooth, else flat.
    """
    if data is None:
        v = np.ascontiguousarray(vertices, dtype=np.float32).reshape(-1, 3)
        f = np.ascontiguousarray(faces, dtype=np.int32).reshape(-1, 3)
        data = bpy.data.meshes.new(name)
        created.append(data)
        data.vertices.add(len(v))
        data.vertices.foreach_set("co", v.ravel())
        data.loops.add(f.size)
        data.loops.foreach_set("vertex_index", f.ravel())
        data.polygons.add(len(f))
        data.polygons.foreach_set("loop_start", np.arange(0, f.size, 3, dtype=np.int32))
        data.update()
        if smooth:
            data.shade_smooth()
        else:  # new polygons have no sharp_face attribute, which Blender reads as smooth
            data.shade_flat()
    ob = bpy.data.objects.new(name, data)
    created.append(ob)
    _tag(ob, part, recording)
    collection.objects.link(ob)
    return ob


def new_curve(name: str, recording: str, points: np.ndarray, collection: bpy.types.Collection,
              created: list) -> bpy.types.Object:
    """A 3-D NURBS curve object: order 4 (or the point count), endpoints on, weights 1."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    crv = bpy.data.curves.new(name, type="CURVE")
    created.append(crv)
    crv.dimensions = "3D"
    crv.resolution_u = CURVE_RESOLUTION
    spl = crv.splines.new("NURBS")
    spl.points.add(len(p) - 1)
    spl.points.foreach_set("co", np.column_stack([p, np.ones(len(p))]).astype(np.float32).ravel())
    spl.order_u = min(4, len(p))
    spl.use_endpoint_u = True
    spl.resolution_u = CURVE_RESOLUTION
    ob = bpy.data.objects.new(name, crv)
    created.append(ob)
    _tag(ob, "tongue_curve", recording)
    collection.objects.link(ob)
    return ob


def add_hooks(curve_ob: bpy.types.Object, hooks: Sequence[dict[str, float]],
              targets: dict[str, bpy.types.Object], order: Sequence[str]) -> list[bpy.types.Modifier]:
    """One HOOK modifier per (target, strength), in ``order`` of targets, inverse taken now.

    The scene must be at the bind frame with an up-to-date view layer: the
    inverse ``target⁻¹ · curve`` makes a point move by the target's motion since
    now, not by its whole transform (blender-notes §1).  Strengths compose as
    Blender's lerps: a jaw hook first, then a translation-only coil hook, adds
    both shares of the displacements.
    """
    co = np.empty(len(hooks) * 4, dtype=np.float32)
    curve_ob.data.splines[0].points.foreach_get("co", co)
    co = co.reshape(-1, 4)[:, :3]
    mods = []
    for role in order:
        groups: dict[float, list[int]] = {}
        for i, h in enumerate(hooks):
            if h.get(role, 0.0) > 0:
                groups.setdefault(round(float(h[role]), 6), []).append(i)
        for strength, idx in sorted(groups.items(), reverse=True):
            target = targets[role]
            mod = curve_ob.modifiers.new(f"hook {role} {strength:g}", "HOOK")
            mod.object = target
            mod.falloff_type = "NONE"
            mod.strength = strength
            mod.vertex_indices_set(idx)
            mod.center = co[idx].mean(axis=0)
            mod.matrix_inverse = target.matrix_world.inverted() @ curve_ob.matrix_world
            mods.append(mod)
    return mods


def new_chain(name: str, recording: str, joints: np.ndarray, collection: bpy.types.Collection,
              created: list, scene: bpy.types.Scene, view_layer: bpy.types.ViewLayer, *,
              envelope: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> bpy.types.Object:
    """An armature with one connected bone chain through ``joints (B + 1, 3)``, root to tip.

    Bones are named ``tongue.000`` … and built in a single edit-mode pass (the
    armature is made active and selected, then the previous active object and
    selection are restored).  ``envelope`` sets head/tail radii and envelope
    distances (same units as ``joints``).
    """
    j = np.asarray(joints, dtype=np.float64)
    arm = bpy.data.armatures.new(name)
    created.append(arm)
    arm.display_type = "OCTAHEDRAL"
    ob = bpy.data.objects.new(name, arm)
    created.append(ob)
    _tag(ob, "armature", recording)
    ob.show_in_front = True
    collection.objects.link(ob)
    scene_coll = None
    if ob.name not in view_layer.objects:  # e.g. the recording's collection is excluded
        scene_coll = scene.collection
        scene_coll.objects.link(ob)
    prev_active = view_layer.objects.active
    prev_selected = [o for o in view_layer.objects if o.select_get(view_layer=view_layer)]
    try:
        for o in prev_selected:
            o.select_set(False, view_layer=view_layer)
        view_layer.objects.active = ob
        ob.select_set(True, view_layer=view_layer)
        with bpy.context.temp_override(scene=scene, view_layer=view_layer, active_object=ob, object=ob):
            bpy.ops.object.mode_set(mode="EDIT")
            try:
                parent = None
                for b in range(len(j) - 1):
                    eb = arm.edit_bones.new(f"tongue.{b:03d}")
                    eb.head, eb.tail = j[b], j[b + 1]
                    if envelope is not None:
                        eb.head_radius = float(envelope[0][b])
                        eb.tail_radius = float(envelope[1][b])
                        eb.envelope_distance = float(envelope[2][b])
                    if parent is not None:
                        eb.parent, eb.use_connect = parent, True
                    parent = eb
            finally:
                bpy.ops.object.mode_set(mode="OBJECT")
    finally:
        ob.select_set(False, view_layer=view_layer)
        for o in prev_selected:
            o.select_set(True, view_layer=view_layer)
        view_layer.objects.active = prev_active
        if scene_coll is not None:
            scene_coll.objects.unlink(ob)
    return ob


def spline_ik(arm_ob: bpy.types.Object, bone: str, curve_ob: bpy.types.Object, chain_count: int,
              volume_preserve: bool = False) -> bpy.types.Constraint:
    """SPLINE_IK on ``bone``: the last ``chain_count`` bones fit the whole curve (FIT_CURVE)."""
    con = arm_ob.pose.bones[bone].constraints.new("SPLINE_IK")
    con.target = curve_ob
    con.chain_count = int(chain_count)
    con.y_scale_mode = "FIT_CURVE"
    con.xz_scale_mode = "VOLUME_PRESERVE" if volume_preserve else "NONE"
    con.use_curve_radius = False
    return con


def write_vertex_groups(ob: bpy.types.Object, names: Sequence[str], weights: np.ndarray) -> None:
    """Weights ``(V, B)`` as one vertex group per name, one ``vg.add`` per distinct rounded value.

    Rounded to :data:`WEIGHT_DECIMALS`; weights that round to 0 are left out
    (the armature modifier normalises by the vertex's total weight).
    """
    w = np.asarray(weights, dtype=np.float64)
    scale = 10 ** WEIGHT_DECIMALS
    q = np.rint(w * scale).astype(np.int64)
    for b, name in enumerate(names):
        vg = ob.vertex_groups.new(name=name)
        idx = np.flatnonzero(q[:, b] > 0)
        if not len(idx):
            continue
        idx = idx[np.argsort(q[idx, b], kind="stable")]
        values, starts = np.unique(q[idx, b], return_index=True)
        for value, members in zip(values, np.split(idx, starts[1:]), strict=True):
            vg.add(members.tolist(), float(value) / scale, "REPLACE")


def scale_free_parent_inverse(parent: bpy.types.Object) -> Matrix:
    """``matrix_parent_inverse`` that cancels the parent's world scale (keeps its location and rotation)."""
    s = parent.matrix_world.to_scale()
    return Matrix.Diagonal((1.0 / s[0] if s[0] else 1.0, 1.0 / s[1] if s[1] else 1.0,
                            1.0 / s[2] if s[2] else 1.0, 1.0))

def object_mesh_mm(ob: bpy.types.Object, *, scale_m_per_mm: float = 0.001,
                   depsgraph: bpy.types.Depsgraph | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(vertices (V, 3) mm, triangles (T, 3))`` of ``ob``'s evaluated mesh in world space."""
    if ob is None or ob.type != "MESH":
        raise SettingsError(f"expected a mesh object, got {getattr(ob, 'name', ob)!r}")
    depsgraph = depsgraph or bpy.context.evaluated_depsgraph_get()
    evaluated = ob.evaluated_get(depsgraph)
    try:
        co, tris = mesh_triangles(evaluated.to_mesh())
        matrix = np.array(evaluated.matrix_world, dtype=np.float64)
    finally:
        evaluated.to_mesh_clear()
    if not len(tris):
        raise SettingsError(f"mesh object {ob.name!r} has no faces")
    return (co @ matrix[:3, :3].T + matrix[:3, 3]) / float(scale_m_per_mm), tris
