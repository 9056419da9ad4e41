"""Loading anatomical meshes (PLY/OBJ/STL/OFF/GLB) into millimetres and canonical head axes; subdividing them.

Axes presets and units are explained in :mod:`..geometry.axes`.  trimesh is
imported inside the functions, so the module imports in a Python without it.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ...ema_bvh.errors import EmaFormatError
from ..geometry.axes import axes_matrix, transform_mesh, unit_scale

__all__ = ["MESH_SUFFIXES", "load_mesh", "subdivide_to_edge"]

MESH_SUFFIXES = (".ply", ".obj", ".stl", ".off", ".glb", ".gltf")


def load_mesh(path: str | os.PathLike, units: str | float | None = None,
              axes: str | Sequence[Sequence[float]] | np.ndarray | None = None,
              ) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle mesh → ``(vertices (V, 3) float64 mm canonical, faces (T, 3) int64)``.

    Duplicate vertex positions are merged (PLY exports are often triangle soups),
    degenerate faces and unreferenced vertices dropped, polygons triangulated.
    Raises :class:`EmaFormatError` (a ValueError naming the file) when the file is
    missing, not a supported mesh, unreadable or without triangles.
    """
    p = Path(path)
    if not p.is_file():
        raise EmaFormatError(p, "no such mesh file")
    if p.suffix.lower() not in MESH_SUFFIXES:
        raise EmaFormatError(p, f"unsupported mesh type {p.suffix!r}; expected one of {', '.join(MESH_SUFFIXES)}")
    try:
        import trimesh
    except ImportError as exc:  # pragma: no cover - trimesh is a declared dependency of the rig
        raise EmaFormatError(p, "reading meshes needs the 'trimesh' package") from exc
    try:
        mesh = trimesh.load(str(p), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types on malformed input
        raise EmaFormatError(p, f"cannot read as a {p.suffix[1:].upper()} mesh: {exc}") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.vertices) == 0 or len(mesh.faces) == 0:
        raise EmaFormatError(p, "file contains no triangles")
    vertices = np.asarray(mesh.vertices, dtype=float)
    if not np.all(np.isfinite(vertices)):
        raise EmaFormatError(p, "mesh has non-finite vertex coordinates")
    try:
        clean = trimesh.Trimesh(vertices, np.asarray(mesh.faces), process=False)
        clean.merge_vertices(merge_tex=True, merge_norm=True)
        clean.update_faces(clean.nondegenerate_faces())
        clean.remove_unreferenced_vertices()
    except Exception as exc:
        raise EmaFormatError(p, f"mesh faces are inconsistent: {exc}") from None
    if len(clean.faces) == 0:
        raise EmaFormatError(p, "mesh has only degenerate triangles")
    try:
        scale = unit_scale(units, clean.vertices)
        matrix = axes_matrix(axes)
    except ValueError as exc:
        raise EmaFormatError(p, str(exc)) from None
    return transform_mesh(clean.vertices, clean.faces, scale, matrix)


def subdivide_to_edge(vertices: np.ndarray, faces: np.ndarray, max_edge_mm: float = 3.0,
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Split triangles until no edge is longer than ``max_edge_mm`` (shape unchanged, stays watertight).

    Coarse meshes (ArtiSynth's tongue has 6 mm edges) deform and evaluate better
    when denser: a coil is then within about half an edge of a vertex.
    """
    import trimesh
    import trimesh.remesh

    v, f = trimesh.remesh.subdivide_to_size(np.asarray(vertices, dtype=float), np.asarray(faces),
                                            max_edge=float(max_edge_mm), max_iter=20)
    mesh = trimesh.Trimesh(v, f, process=False)
    mesh.merge_vertices()
    return np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces, dtype=np.int64)
