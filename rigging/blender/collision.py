"""Keep the animated tongue out of the maxilla: Shrinkwraps after the Armature modifier, and their measurement.

:func:`add_collision` appends SHRINKWRAP modifiers (``wrap_mode='OUTSIDE'``,
target = the rig's maxilla, ``offset_mm`` clearance) to the tongue.  Only
vertices that the armature has put inside the maxilla (or closer than the
offset) move; all others keep the armature's result.  No drivers, handlers or
Python at playback: the rig stays a plain modifier stack.  Vertex groups:
``EMA collision`` (within ``reach_mm`` of the maxilla at the bind pose) and
``EMA collision facing`` (those whose normal points towards it).

Methods (``method=``), measured in ``benchmarks/bench_collision.py``:

* ``"project"`` (default): ``EMA collision project`` casts each facing vertex
  back along its normal (negative direction, front faces culled: only a
  vertex whose ray leaves the maxilla through a back face moves), so a tongue
  pressed into the palate goes back the way it came, even through a thin
  shell; then ``EMA collision`` casts the near vertices both ways along the
  normal and takes the nearer exit (vertices under the teeth, odd normals);
* ``"normal"``: the second stage alone;
* ``"target"``: TARGET_PROJECT (nearest point, judged by smooth normals): as
  exact on thick meshes but about 10x slower, and it tunnels through thin shells;
* ``"nearest"``: NEAREST_SURFACEPOINT: judges the side by the face normal at
  the nearest point, which fails at edges (residual depth, poor coil following).

:func:`measure_penetration` steps the scene through the recording's samples and
reports how deep the evaluated tongue's vertices lie inside the maxilla, by
:class:`..mesh.collision.MeshDistance` (exact nearest point by Blender's BVH tree,
side by pseudo-normals; "inside" for the open ArtiSynth maxilla is defined in
:mod:`..mesh.collision`).  The maxilla is taken to have a rigid, unscaled transform.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import bpy
import numpy as np

from ...ema_bvh.errors import SettingsError
from ..mesh.collision import MeshDistance, PenetrationTracker, penetration_summary
from .anim import goto_frame
from .parts import mesh_triangles

__all__ = ["COLLISION_GROUP", "COLLISION_MODIFIER", "COLLISION_PROJECT_GROUP", "COLLISION_PROJECT_MODIFIER",
           "METHODS", "MaxillaDepth", "add_collision", "find_collision", "measure_penetration", "remove_collision"]

COLLISION_MODIFIER = "EMA collision"
COLLISION_GROUP = "EMA collision"
COLLISION_PROJECT_MODIFIER = "EMA collision project"
COLLISION_PROJECT_GROUP = "EMA collision facing"
METHODS = ("project", "normal", "target", "nearest")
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
            ) -> tuple[np.ndarray, np.ndarray, int]:
    """Tongue vertices (near, facing) the maxilla at the bind pose (the unevaluated mesh), and how many are inside.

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
    nearest = _bvh_nearest(md, cache=True)  # each part's search serves both the facing test and the depth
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
    depth = md.depth(p, nearest)
    inside = depth > 0 if depth.max(initial=0.0) > rest_overlap_mm else np.zeros(len(p), dtype=bool)
    return np.flatnonzero(near & ~inside), np.flatnonzero(facing & ~inside), int(inside.sum())


def find_collision(rig) -> list[bpy.types.Modifier]:
    """The tongue's collision modifiers (empty without collision), in stack order."""
    if rig.tongue is None:
        return []
    return [m for m in rig.tongue.modifiers if m.name in (COLLISION_MODIFIER, COLLISION_PROJECT_MODIFIER)]


def remove_collision(rig) -> bool:
    """Remove the collision modifiers and vertex groups; True if there were any."""
    mods = find_collision(rig)
    for mod in mods:
        rig.tongue.modifiers.remove(mod)
    if rig.tongue is not None:
        for name in (COLLISION_GROUP, COLLISION_PROJECT_GROUP):
            vg = rig.tongue.vertex_groups.get(name)
            if vg is not None:
                rig.tongue.vertex_groups.remove(vg)
        rig.tongue.pop("ema_collision_method", None)
    return bool(mods)


def _shrinkwrap(rig, name: str, group: str, idx: np.ndarray, offset_m: float) -> bpy.types.Modifier:
    vg = rig.tongue.vertex_groups.new(name=group)
    if len(idx):
        vg.add(idx.tolist(), 1.0, "REPLACE")
    mod = rig.tongue.modifiers.new(name, "SHRINKWRAP")
    mod.target = rig.maxilla
    mod.vertex_group = vg.name
    mod.wrap_mode = "OUTSIDE"
    mod.offset = offset_m
    return mod


def add_collision(rig, *, offset_mm: float = 0.25, method: str = "project", reach_mm: float = 15.0,
                  limit_mm: float = 20.0, rest_overlap_mm: float = REST_OVERLAP_MM) -> list[bpy.types.Modifier]:
    """Append the Shrinkwrap(s) that keep the tongue ``offset_mm`` outside the maxilla, after the Armature.

    Vertex groups: ``EMA collision`` = tongue vertices within ``reach_mm`` of
    the maxilla at the bind pose, ``EMA collision facing`` = those of them that
    face it (normal within 90° of the way to it).  ``limit_mm``: the longest
    push of a projection (deeper vertices stay); ``rest_overlap_mm``: see
    :func:`_groups` (a note on ``rig.notes`` tells).  Existing collision modifiers
    are replaced.  Returns the new modifiers, in stack order.  Raises ValueError
    without a tongue or maxilla, for an unknown method or a negative offset.
    """
    if method not in METHODS:
        raise SettingsError(f"collision method must be one of {', '.join(METHODS)}, got {method!r}")
    offset, limit = float(offset_mm), float(limit_mm)
    if not math.isfinite(offset) or offset < 0 or not math.isfinite(limit) or limit <= 0:
        raise SettingsError(f"need offset_mm >= 0 and limit_mm > 0, got {offset_mm!r} and {limit_mm!r}")
    if rig.tongue is None or rig.maxilla is None:
        raise SettingsError("the rig has no tongue or no maxilla to collide")
    remove_collision(rig)
    near, facing, inside = _groups(rig, reach_mm, rest_overlap_mm=rest_overlap_mm)
    if inside:
        note = (f"{inside} tongue vertices lie inside the maxilla at the bind pose, some over {rest_overlap_mm:g} mm "
                "(the meshes do not fit): the collision leaves them")
        rig.notes.append(note)
        old = str(rig.collection.get("ema_rig_notes", ""))
        rig.collection["ema_rig_notes"] = f"{old}\n{note}" if old else note
    s = rig.scale
    mods = []
    if method == "project":
        mod = _shrinkwrap(rig, COLLISION_PROJECT_MODIFIER, COLLISION_PROJECT_GROUP, facing, offset * s)
        _project(mod, negative=True, positive=False, limit=limit * s)  # back the way the surface came
        mods.append(mod)
    mod = _shrinkwrap(rig, COLLISION_MODIFIER, COLLISION_GROUP, near, offset * s)
    if method in ("project", "normal"):
        _project(mod, negative=True, positive=True, limit=limit * s)  # the nearer exit along the normal
    else:
        mod.wrap_method = "NEAREST_SURFACEPOINT" if method == "nearest" else "TARGET_PROJECT"
    mods.append(mod)
    rig.tongue["ema_collision_method"] = method  # modifiers carry no custom properties
    return mods


def _project(mod: bpy.types.Modifier, *, negative: bool, positive: bool, limit: float) -> None:
    """PROJECT along the vertex normals; front faces culled: only a vertex whose ray leaves the maxilla moves."""
    mod.wrap_method = "PROJECT"
    mod.use_project_x = mod.use_project_y = mod.use_project_z = False  # no axis: the vertex normals
    mod.use_negative_direction, mod.use_positive_direction = negative, positive
    mod.cull_face = "FRONT"
    mod.project_limit = limit



def _bvh_nearest(md: MeshDistance, cache: bool = False):
    """``nearest(part, points)`` by mathutils' BVH tree (exact), for points within reach of the part.

    ``cache``: a repeated call with the same part and the same points array
    returns the previous answer.
    """
    from mathutils.bvhtree import BVHTree

    trees = [BVHTree.FromPolygons(p.vertices.tolist(), p.faces.tolist(), all_triangles=True) for p in md.parts]
    reach = md.max_distance  # as the exact search: farther points have no nearest point
    memo: dict[int, tuple[tuple, np.ndarray, np.ndarray]] = {}

    def nearest(i: int, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key = (p.__array_interface__["data"][0], p.shape, p.strides)  # a view of the same points counts as same
        if cache and i in memo and memo[i][0] == key:
            return memo[i][1], memo[i][2]
        find = trees[i].find_nearest
        flat: list[float] = []
        index: list[int] = []
        for q in p.tolist():  # one C call per point: the loop body is kept minimal
            loc, _, k, _ = find(q, reach)
            if loc is None:
                flat += (0.0, 0.0, 0.0)
                index.append(-1)
            else:
                flat.extend(loc)
                index.append(k)
        cp = np.array(flat, dtype=np.float64).reshape(-1, 3)
        tri = np.array(index, dtype=np.int64)
        if cache:
            memo[i] = (key, cp, tri)
        return cp, tri

    return nearest


class MaxillaDepth:
    """Penetration depth (mm) of the rig's evaluated tongue vertices into its maxilla, one frame after another.

    Call it once per frame, in frame order (it tracks how far each vertex has
    moved to skip vertices that cannot have reached the maxilla,
    :class:`..mesh.collision.PenetrationTracker`).  The maxilla is taken to have a
    rigid, unscaled transform.
    """

    def __init__(self, rig, *, max_distance_mm: float = 25.0) -> None:
        self.rig = rig
        xv, xf = _mesh_arrays(rig.maxilla)
        self.mesh = MeshDistance(xv / rig.scale, xf, max_distance_mm=max_distance_mm)
        self.tracker = PenetrationTracker(self.mesh, _bvh_nearest(self.mesh))
        self._buf: np.ndarray | None = None

    def __call__(self, depsgraph) -> np.ndarray:
        """Depth ``(V,)`` of every tongue vertex at the current frame (0 outside)."""
        ev = self.rig.tongue.evaluated_get(depsgraph)
        pos = ev.data.attributes["position"].data
        if self._buf is None or len(self._buf) != 3 * len(pos):
            self._buf = np.empty(3 * len(pos), np.float32)
        pos.foreach_get("vector", self._buf)
        m = np.array(self.rig.maxilla.matrix_world.inverted() @ ev.matrix_world)
        p = (self._buf.reshape(-1, 3).astype(np.float64) @ m[:3, :3].T + m[:3, 3]) / self.rig.scale
        return self.tracker.depth(p)


def measure_penetration(rig, frames: Sequence[float] | np.ndarray | None = None, *,
                        tolerance_mm: float = 1e-3, max_distance_mm: float = 25.0) -> dict:
    """How deep the evaluated tongue enters the maxilla at each frame (scene frames with subframes, mm).

    ``frames`` None: every sample of the rig's recording.  Returns
    ``frames_with_penetration_share`` (deepest vertex > ``tolerance_mm``),
    ``max_depth_mm``, ``per_frame_max (F,)``, ``per_frame_count (F,)`` (vertices
    inside) and ``frames``.  The scene frame is restored.
    """
    from .rig_read import sample_frames

    scene = bpy.context.scene
    if frames is None:
        coll = getattr(rig, "recording_collection", None)
        if coll is None:
            raise SettingsError("the rig is not inside a recording collection; pass frames")
        frames = sample_frames(coll)
    frames = np.asarray(frames, dtype=np.float64).ravel()
    measure = MaxillaDepth(rig, max_distance_mm=max_distance_mm)
    old = scene.frame_current + scene.frame_subframe
    worst = np.zeros(len(frames))
    count = np.zeros(len(frames), dtype=np.int64)
    try:
        for k, f in enumerate(frames):
            goto_frame(scene, float(f))
            depth = measure(bpy.context.evaluated_depsgraph_get())
            worst[k] = depth.max() if len(depth) else 0.0
            count[k] = int(np.count_nonzero(depth > tolerance_mm))
    finally:
        goto_frame(scene, old)
    out = penetration_summary(worst, tolerance_mm)
    out.update(per_frame_max=worst, per_frame_count=count, frames=frames)
    return out
