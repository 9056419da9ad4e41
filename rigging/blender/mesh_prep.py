"""Mesh preparation inside Blender: the same clean → decimate → report as :mod:`..mesh.prep`, with Blender's tools.

A stock Blender has no pymeshlab (and importing pymeshlab before bpy breaks
``import bpy``), so decimation here is Blender's own Decimate modifier
(collapse, triangulated, symmetric off), run on a temporary object that is
removed again whatever happens, and the two-sided Hausdorff distance is
measured with ``mathutils.bvhtree.BVHTree`` (exact closest points on the other
surface from every vertex and every face centroid).  Cleaning is
:func:`..mesh.prep.clean_mesh` (numpy, scipy and trimesh, which the extension
bundles).
"""

from __future__ import annotations

from typing import Any

import bpy
import numpy as np

from ...ema_bvh.errors import SettingsError
from ..mesh.prep import PreparedMesh, clean_mesh, mesh_report
from .parts import mesh_triangles

__all__ = ["bvh_hausdorff", "decimate_in_blender", "prepare_mesh_in_blender", "prepare_object"]


def _evaluated_decimate(vertices: np.ndarray, faces: np.ndarray, ratio: float,
                        scene: bpy.types.Scene) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and triangles after a Decimate (collapse) with ``ratio``, via a temporary object."""
    from .parts import mesh_triangles

    me = bpy.data.meshes.new("EMA decimate (temporary)")
    ob = bpy.data.objects.new(me.name, me)
    try:
        me.from_pydata(vertices.tolist(), [], faces.tolist())
        scene.collection.objects.link(ob)
        mod = ob.modifiers.new("decimate", "DECIMATE")
        mod.decimate_type = "COLLAPSE"
        mod.ratio = float(min(max(ratio, 1e-4), 1.0))
        mod.use_collapse_triangulate = True
        depsgraph = bpy.context.evaluated_depsgraph_get()
        depsgraph.update()
        evaluated = ob.evaluated_get(depsgraph)
        out = evaluated.to_mesh()
        try:
            v, f = mesh_triangles(out)
        finally:
            evaluated.to_mesh_clear()
    finally:
        bpy.data.objects.remove(ob)
        bpy.data.meshes.remove(me)
    return v, f


def decimate_in_blender(vertices: np.ndarray, faces: np.ndarray, target_vertices: int,
                        scene: bpy.types.Scene | None = None, tolerance: float = 0.02,
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Decimate to about ``target_vertices`` (within ``tolerance``, a few passes) with Blender's Decimate modifier."""
    scene = scene or bpy.context.scene
    v, f = np.asarray(vertices, dtype=float), np.asarray(faces, dtype=np.int64)
    target = int(target_vertices)
    if len(v) <= target:
        return v, f
    ratio = target / len(v)
    best = (v, f)
    for _ in range(4):
        dv, df = _evaluated_decimate(v, f, ratio, scene)
        if abs(len(dv) - target) < abs(len(best[0]) - target):
            best = (dv, df)
        if abs(len(dv) - target) <= tolerance * target or len(dv) == 0:
            break
        ratio *= target / max(len(dv), 1)
    return best


def _one_way(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    from mathutils.bvhtree import BVHTree

    tree = BVHTree.FromPolygons(vertices.tolist(), faces.tolist(), all_triangles=True)
    find = tree.find_nearest
    return np.array([find(p)[3] for p in points.tolist()], dtype=float)


def bvh_hausdorff(v_a: np.ndarray, f_a: np.ndarray, v_b: np.ndarray, f_b: np.ndarray) -> dict[str, float]:
    """Two-sided Hausdorff distance of two triangle meshes (same units): max and mean, each way.

    The samples are each mesh's vertices and face centroids; their distance to
    the other surface is exact (BVH closest point).
    """
    def samples(v, f):
        return np.concatenate([v, v[f].mean(axis=1)])

    ab = _one_way(samples(v_a, f_a), v_b, f_b)
    ba = _one_way(samples(v_b, f_b), v_a, f_a)
    both = np.concatenate([ab, ba])
    return {"max_mm": float(both.max()), "mean_mm": float(both.mean()),
            "a_to_b_max_mm": float(ab.max()), "b_to_a_max_mm": float(ba.max())}


def prepare_mesh_in_blender(vertices: np.ndarray, faces: np.ndarray, target_vertices: int | None = None, *,
                            min_part_fraction: float = 0.01, scene: bpy.types.Scene | None = None,
                            ) -> PreparedMesh:
    """Clean and decimate a mesh (mm) with Blender's tools; the report has the keys of :func:`..mesh.prep.prepare_mesh`."""
    v0, f0 = np.asarray(vertices, dtype=float), np.asarray(faces, dtype=np.int64)
    if v0.ndim != 2 or v0.shape[1] != 3 or f0.ndim != 2 or f0.shape[1] != 3 or not len(f0):
        raise SettingsError(f"expected vertices (V, 3) and triangles (T, 3), got {v0.shape} and {f0.shape}")
    v, f, parts = clean_mesh(v0, f0, min_part_fraction)
    parts["cleaned_vertices"] = len(v)
    if target_vertices is not None and len(v) > int(target_vertices):
        v, f = decimate_in_blender(v, f, int(target_vertices), scene)
    if not len(f):
        raise SettingsError("decimation left no faces: raise the target vertex count")
    report: dict[str, Any] = mesh_report(v0, f0, v, f, parts, target_vertices, bvh_hausdorff(v0, f0, v, f))
    return PreparedMesh(v, f, report)


def prepare_object(ob: bpy.types.Object, target_vertices: int, *, scale_m_per_mm: float = 0.001,
                   scene: bpy.types.Scene | None = None) -> dict[str, Any]:
    """Clean and decimate a mesh object's own mesh (modifiers not applied) in place; returns the report.

    The mesh is prepared in world millimetres and given back in the object's space as a new mesh
    (materials kept; UVs, vertex groups and shape keys are not carried over).
    """
    co, faces = mesh_triangles(ob.data)
    if not len(faces):
        raise SettingsError(f"mesh object {ob.name!r} has no faces")
    world = np.array(ob.matrix_world, dtype=np.float64)
    if abs(np.linalg.det(world[:3, :3])) < 1e-12:
        raise SettingsError(f"mesh object {ob.name!r} has a flat (singular) transform: apply or reset its scale")
    scale = float(scale_m_per_mm)
    prepared = prepare_mesh_in_blender((co @ world[:3, :3].T + world[:3, 3]) / scale, faces, int(target_vertices),
                                       scene=scene)
    back = np.linalg.inv(world)
    verts = (prepared.vertices * scale) @ back[:3, :3].T + back[:3, 3]
    old = ob.data
    name = old.name
    new = bpy.data.meshes.new(name)
    new.from_pydata(verts.tolist(), [], prepared.faces.tolist())
    new.validate()
    for mat in old.materials:
        new.materials.append(mat)
    ob.data = new
    if old.users == 0:
        bpy.data.meshes.remove(old)
        new.name = name
    return prepared.report
