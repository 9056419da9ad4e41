"""Keep the animated tongue out of the maxilla: a Geometry Nodes stage (or Shrinkwraps) after the Armature.

:func:`add_collision` appends, after the tongue's Armature modifier, the
modifier(s) that push tongue vertices the armature has put inside the maxilla
back out, ``offset_mm`` clear of it; all others keep the armature's result.
No drivers, handlers or Python at playback: the rig stays a plain modifier
stack.  Vertex groups: ``EMA collision`` (within ``reach_mm`` of the maxilla at
the bind pose) and ``EMA collision facing`` (those whose normal points towards it).

Methods (``method=``), measured in ``benchmarks/bench_collision.py`` and
``benchmarks/bench_rig.py``:

* ``"project"`` (default): one Geometry Nodes modifier (:mod:`.collision_nodes`)
  doing the two stages of ``"shrinkwrap"`` below, but casting rays only for
  vertices outside their *safe balls* (rest pose and ``poses`` poses of the
  recording, evaluated here at build): about 1.5x cheaper to play back,
  same penetration and coil following (the Shrinkwrap modifier casts for every
  vertex of its group, every frame);
* ``"shrinkwrap"``: the two PROJECT Shrinkwraps this replaces (the reference):
  ``EMA collision project`` casts each facing vertex back along its normal
  (negative direction, front faces culled: only a vertex whose ray leaves the
  maxilla through a back face moves), so a tongue pressed into the palate goes
  back the way it came, even through a thin shell; then ``EMA collision`` casts
  the near vertices both ways along the normal and takes the nearer exit
  (vertices under the teeth, odd normals);
* ``"normal"``: the second Shrinkwrap alone;
* ``"target"``: TARGET_PROJECT (nearest point, judged by smooth normals): as
  exact on thick meshes but about 10x slower, and it tunnels through thin shells;
* ``"nearest"``: NEAREST_SURFACEPOINT: judges the side by the face normal at
  the nearest point, which fails at edges (residual depth, poor coil following).

The groups, safe balls and node tree are made from the rig's meshes when the
collision is added (the build does it); :func:`add_collision` again after
changing the tongue or maxilla mesh.  Moving the armature or editing the
animation needs nothing: the balls bound any motion.

:func:`measure_penetration` steps the scene through the recording's samples and
reports how deep the evaluated tongue's vertices lie inside the maxilla, by
:class:`..mesh.collision.MeshDistance` (exact nearest point by Blender's BVH tree,
side by pseudo-normals; "inside" for the open ArtiSynth maxilla is defined in
:mod:`..mesh.collision`).  The maxilla is taken to have a rigid, unscaled transform.
"""

from __future__ import annotations

import math

import bpy
import numpy as np

from ...ema_bvh.errors import SettingsError
from ..mesh.collision import MeshDistance
from .anim import evaluated_vertices, goto_frame
from .collision_nodes import PREFIX as ATTRIBUTE_PREFIX
from .collision_nodes import ball_attribute, collision_tree, radius_attribute
from .parts import mesh_triangles
from .penetration import bvh_nearest

__all__ = ["CLEAR_MARGIN_MM", "COLLISION_GROUP", "COLLISION_MODIFIER", "COLLISION_PROJECT_GROUP",
           "COLLISION_PROJECT_MODIFIER", "METHODS", "SAFE_POSES", "add_collision", "find_collision", "remove_collision"]

COLLISION_MODIFIER = "EMA collision"
COLLISION_GROUP = "EMA collision"
COLLISION_PROJECT_MODIFIER = "EMA collision project"
COLLISION_PROJECT_GROUP = "EMA collision facing"
METHODS = ("project", "shrinkwrap", "normal", "target", "nearest")
#: The ``"project"`` filter's margin (mm) off each vertex's rest clearance (ArtiSynth's open maxilla needs some).
CLEAR_MARGIN_MM = 1.0
#: Poses of the recording (besides the rest pose) whose safe balls the ``"project"`` filter uses.
SAFE_POSES = 2
#: A bind pose with tongue vertices deeper than this inside the maxilla (mm) means meshes that do not fit.
#: (The synthetic speaker with its maxilla 4 mm low overlaps 3.5 mm at rest: resolved; artimate's
#: Tongue.ply under the procedural maxilla overlaps 4.9 mm: left.)
REST_OVERLAP_MM = 4.0


def _mesh_arrays(ob: bpy.types.Object) -> tuple[np.ndarray, np.ndarray]:
    """Local vertex coordinates and triangles of a mesh object's own (unevaluated) data."""
    return mesh_triangles(ob.data)


def _rest_normals(ob: bpy.types.Object) -> np.ndarray:
    me = ob.data
    n = np.empty(len(me.vertices) * 3, np.float32)
    me.vertices.foreach_get("normal", n)
    return n.reshape(-1, 3).astype(np.float64)


def _groups(rig, reach_mm: float = 30.0, min_cos: float = 0.0, rest_overlap_mm: float = REST_OVERLAP_MM,
            ) -> tuple[np.ndarray, np.ndarray, int, np.ndarray, tuple]:
    """Tongue vertices (near, facing) the maxilla at the bind pose (the unevaluated mesh), how many are inside,
    every vertex's signed distance to the maxilla then (mm, negative inside, at most ``reach_mm``), and the
    search used, ``(MeshDistance, nearest)`` (uncached), for more points.

    ``near``: the maxilla surface is within ``reach_mm``.  ``facing``: also the
    direction to the nearest maxilla point makes ``cos > min_cos`` with the
    vertex normal (the upper surface and the sides under the teeth, not the
    underside).  When some vertex lies more than ``rest_overlap_mm`` inside
    the maxilla at the bind pose (meshes of different models that do not fit),
    every vertex inside it then is left out of both: pushing them out only while
    they move would make them jump.  A shallower overlap is contact and is resolved.
    """
    s = rig.scale
    tv, _ = _mesh_arrays(rig.tongue)
    tn = _rest_normals(rig.tongue)
    to_max = np.array(rig.maxilla.matrix_world.inverted() @ rig.tongue.matrix_world)
    p = (tv @ to_max[:3, :3].T + to_max[:3, 3]) / s
    n = tn @ to_max[:3, :3].T
    xv, xf = _mesh_arrays(rig.maxilla)
    md = MeshDistance(xv / s, xf, max_distance_mm=reach_mm)
    nearest = bvh_nearest(md, cache=True)  # each part's search serves the facing test, the depth, the clearance
    near = np.zeros(len(p), dtype=bool)
    facing = np.zeros(len(p), dtype=bool)
    for i in range(len(md.parts)):
        cp, tri = nearest(i, p)
        rows = np.flatnonzero((tri >= 0) & (np.linalg.norm(cp - p, axis=1) <= reach_mm))
        d = cp[rows] - p[rows]
        cos = np.einsum("ij,ij->i", d, n[rows]) / np.maximum(np.linalg.norm(d, axis=1)
                                                             * np.linalg.norm(n[rows], axis=1), 1e-12)
        near[rows] = True
        facing[rows[cos > min_cos]] = True
    signed = md.signed_distance(p, nearest)
    depth = np.maximum(-signed, 0.0)
    inside = depth > 0 if depth.max(initial=0.0) > rest_overlap_mm else np.zeros(len(p), dtype=bool)
    return (np.flatnonzero(near & ~inside), np.flatnonzero(facing & ~inside), int(inside.sum()),
            np.minimum(signed, reach_mm), (md, bvh_nearest(md)))


def find_collision(rig) -> list[bpy.types.Modifier]:
    """The tongue's collision modifiers (empty without collision), in stack order."""
    if rig.tongue is None:
        return []
    return [m for m in rig.tongue.modifiers if m.name in (COLLISION_MODIFIER, COLLISION_PROJECT_MODIFIER)]


def remove_collision(rig) -> bool:
    """Remove the collision modifiers, their node group, vertex groups and attributes; True if there were any."""
    mods = find_collision(rig)
    for mod in mods:
        tree = mod.node_group if mod.type == "NODES" else None
        rig.tongue.modifiers.remove(mod)
        if tree is not None and tree.users == 0:
            bpy.data.node_groups.remove(tree)
    if rig.tongue is not None:
        for name in (COLLISION_GROUP, COLLISION_PROJECT_GROUP):
            vg = rig.tongue.vertex_groups.get(name)
            if vg is not None:
                rig.tongue.vertex_groups.remove(vg)
        attrs = rig.tongue.data.attributes
        for name in [a.name for a in attrs if a.name.startswith(ATTRIBUTE_PREFIX)]:
            attrs.remove(attrs[name])
        rig.tongue.pop("ema_collision_method", None)
    return bool(mods)


def _group(rig, name: str, idx: np.ndarray) -> bpy.types.VertexGroup:
    vg = rig.tongue.vertex_groups.new(name=name)
    if len(idx):
        vg.add(idx.tolist(), 1.0, "REPLACE")
    return vg


def _shrinkwrap(rig, name: str, group: str, idx: np.ndarray, offset_m: float) -> bpy.types.Modifier:
    vg = _group(rig, group, idx)
    mod = rig.tongue.modifiers.new(name, "SHRINKWRAP")
    mod.target = rig.maxilla
    mod.vertex_group = vg.name
    mod.wrap_mode = "OUTSIDE"
    mod.offset = offset_m
    return mod


def _pose_positions(rig, n_poses: int) -> list[np.ndarray]:
    """Tongue vertex positions (its own space) the armature gives at ``n_poses`` samples spread over the recording.

    Evaluated before the collision modifier exists; none without a recording collection.  The samples' frames
    are the rig's own (``rig.frames``, set by the build) or else read from the coils' keys.  The scene frame is
    restored.
    """
    from .rig_read import sample_frames

    coll = rig.recording_collection
    if coll is None or n_poses < 1:
        return []
    frames = np.asarray(sample_frames(coll) if rig.frames is None else rig.frames, dtype=np.float64)
    if not len(frames):
        return []
    picks = frames[np.unique(np.linspace(0, len(frames) - 1, n_poses + 2)[1:-1].round().astype(int))]
    scene = bpy.context.scene
    old = scene.frame_current + scene.frame_subframe
    out = []
    try:
        for f in picks:
            goto_frame(scene, float(f))
            out.append(evaluated_vertices(rig.tongue, bpy.context.evaluated_depsgraph_get(), local=True))
    finally:
        goto_frame(scene, old)
    return out


FAR = 1e30  # a safe ball radius no vertex leaves (float32)


def _safe_balls(rig, near: np.ndarray, signed_mm: np.ndarray, n_poses: int, reach_mm: float,
                margin_mm: float, search: tuple) -> list[tuple[np.ndarray, np.ndarray]]:
    """(centres (V, 3) float32, radii (V,) float32) in the tongue's space: the rest pose, then ``n_poses`` poses.

    A radius is the centre's distance to the maxilla surface (0 inside, ``reach_mm`` at most) less ``margin_mm``:
    the vertex cannot be inside the maxilla while within it of the centre.  Vertices outside ``near`` get 0, but
    ``FAR`` in the rest pose's ball (one ball test then also tells the near group).
    """
    s = rig.scale
    me = rig.tongue.data
    rest = np.empty(3 * len(me.vertices), np.float32)
    me.vertices.foreach_get("co", rest)

    def radii(signed: np.ndarray, outside: float = 0.0) -> np.ndarray:
        r = np.full(len(me.vertices), outside, np.float32)
        r[near] = np.maximum(np.minimum(signed, reach_mm) - margin_mm, 0.0) * s
        return r

    balls = [(rest.reshape(-1, 3), radii(signed_mm[near], FAR))]
    poses = _pose_positions(rig, n_poses)
    if poses:
        to_max = np.array(rig.maxilla.matrix_world.inverted() @ rig.tongue.matrix_world)
        md, nearest = search
        for pos in poses:
            p = (pos[near].astype(np.float64) @ to_max[:3, :3].T + to_max[:3, 3]) / s
            balls.append((pos, radii(md.signed_distance(p, nearest))))
    return balls


def _same_space(a: bpy.types.Object, b: bpy.types.Object) -> bool:
    return all(math.isclose(x, y, abs_tol=1e-9) for ra, rb in zip(a.matrix_world, b.matrix_world, strict=True)
               for x, y in zip(ra, rb, strict=True))


def _nodes(rig, near: np.ndarray, facing: np.ndarray, signed_mm: np.ndarray, offset: float, limit: float,
           margin_mm: float, n_poses: int, reach_mm: float, search: tuple) -> bpy.types.Modifier:
    """The Geometry Nodes collision (:mod:`.collision_nodes`): groups, safe balls, the modifier."""
    s = rig.scale
    _group(rig, COLLISION_PROJECT_GROUP, facing)
    _group(rig, COLLISION_GROUP, near)
    me = rig.tongue.data
    balls = _safe_balls(rig, near, signed_mm, n_poses, reach_mm, margin_mm, search)
    for k, (centre, radius) in enumerate(balls):
        me.attributes.new(ball_attribute(k), "FLOAT_VECTOR", "POINT").data.foreach_set("vector", centre.ravel())
        me.attributes.new(radius_attribute(k), "FLOAT", "POINT").data.foreach_set("value", radius)
    tree = collision_tree(f"{COLLISION_MODIFIER} {rig.tongue.name}", rig.maxilla, facing_group=COLLISION_PROJECT_GROUP,
                          offset=offset * s, limit=limit * s, balls=len(balls),
                          same_space=_same_space(rig.tongue, rig.maxilla))
    try:
        mod = rig.tongue.modifiers.new(COLLISION_MODIFIER, "NODES")
        mod.node_group = tree
    except BaseException:
        bpy.data.node_groups.remove(tree)
        raise
    return mod


def add_collision(rig, *, offset_mm: float = 0.25, method: str = "project", reach_mm: float = 15.0,
                  limit_mm: float = 20.0, rest_overlap_mm: float = REST_OVERLAP_MM,
                  margin_mm: float = CLEAR_MARGIN_MM, poses: int = SAFE_POSES) -> list[bpy.types.Modifier]:
    """Append the modifier(s) that keep the tongue ``offset_mm`` outside the maxilla, after the Armature.

    Vertex groups: ``EMA collision`` = tongue vertices within ``reach_mm`` of
    the maxilla at the bind pose, ``EMA collision facing`` = those of them that
    face it (normal within 90° of the way to it).  ``limit_mm``: the longest
    push of a projection (deeper vertices stay); ``rest_overlap_mm``: see
    :func:`_groups` (a note on ``rig.notes`` tells); ``margin_mm``: how much
    the ``"project"`` filter takes off each vertex's rest clearance.  Existing
    collision modifiers are replaced.  Returns the new modifiers, in stack
    order.  Raises SettingsError without a tongue or maxilla, for an unknown
    method or a negative offset or margin.
    """
    if method not in METHODS:
        raise SettingsError(f"collision method must be one of {', '.join(METHODS)}, got {method!r}")
    offset, limit, margin = float(offset_mm), float(limit_mm), float(margin_mm)
    if (not math.isfinite(offset) or offset < 0 or not math.isfinite(limit) or limit <= 0
            or not math.isfinite(margin) or margin < 0):
        raise SettingsError(f"need offset_mm >= 0, limit_mm > 0 and margin_mm >= 0, got {offset_mm!r}, {limit_mm!r}"
                         f" and {margin_mm!r}")
    if rig.tongue is None or rig.maxilla is None:
        raise SettingsError("the rig has no tongue or no maxilla to collide")
    remove_collision(rig)
    near, facing, inside, signed, search = _groups(rig, reach_mm, rest_overlap_mm=rest_overlap_mm)
    if inside:
        note = (f"{inside} tongue vertices lie inside the maxilla at the bind pose, some over {rest_overlap_mm:g} mm "
                "(the meshes do not fit): the collision leaves them")
        rig.notes.append(note)
        old = str(rig.collection.get("ema_rig_notes", ""))
        rig.collection["ema_rig_notes"] = f"{old}\n{note}" if old else note
    s = rig.scale
    rig.tongue["ema_collision_method"] = method  # modifiers carry no custom properties
    if method == "project":
        return [_nodes(rig, near, facing, signed, offset, limit, margin, int(poses), reach_mm, search)]
    mods = []
    if method == "shrinkwrap":
        mod = _shrinkwrap(rig, COLLISION_PROJECT_MODIFIER, COLLISION_PROJECT_GROUP, facing, offset * s)
        _project(mod, negative=True, positive=False, limit=limit * s)  # back the way the surface came
        mods.append(mod)
    mod = _shrinkwrap(rig, COLLISION_MODIFIER, COLLISION_GROUP, near, offset * s)
    if method in ("shrinkwrap", "normal"):
        _project(mod, negative=True, positive=True, limit=limit * s)  # the nearer exit along the normal
    else:
        mod.wrap_method = "NEAREST_SURFACEPOINT" if method == "nearest" else "TARGET_PROJECT"
    mods.append(mod)
    return mods


def _project(mod: bpy.types.Modifier, *, negative: bool, positive: bool, limit: float) -> None:
    """PROJECT along the vertex normals; front faces culled: only a vertex whose ray leaves the maxilla moves."""
    mod.wrap_method = "PROJECT"
    mod.use_project_x = mod.use_project_y = mod.use_project_z = False  # no axis: the vertex normals
    mod.use_negative_direction, mod.use_positive_direction = negative, positive
    mod.cull_face = "FRONT"
    mod.project_limit = limit


