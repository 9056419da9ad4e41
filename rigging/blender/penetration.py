"""How deep the evaluated tongue enters the maxilla, frame by frame: the exact nearest point by Blender's BVH tree."""

from __future__ import annotations

from collections.abc import Sequence

import bpy
import numpy as np

from ...ema_bvh.errors import SettingsError
from ..mesh.collision import MeshDistance, PenetrationTracker, penetration_summary
from .anim import evaluated_vertices, goto_frame
from .parts import mesh_triangles

__all__ = ["MaxillaDepth", "bvh_nearest", "measure_penetration"]


def bvh_nearest(md: MeshDistance, cache: bool = False):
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
        xv, xf = mesh_triangles(rig.maxilla.data)
        self.mesh = MeshDistance(xv / rig.scale, xf, max_distance_mm=max_distance_mm)
        self.tracker = PenetrationTracker(self.mesh, bvh_nearest(self.mesh))
        self._buf = np.empty(3 * len(rig.tongue.data.vertices), dtype=np.float32)  # the read, reused every frame

    def __call__(self, depsgraph) -> np.ndarray:
        """Depth ``(V,)`` of every tongue vertex at the current frame (0 outside)."""
        p = evaluated_vertices(self.rig.tongue, depsgraph, relative_to=self.rig.maxilla, buf=self._buf) / self.rig.scale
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
        coll = rig.recording_collection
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
