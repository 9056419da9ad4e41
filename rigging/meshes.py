"""Loading anatomical meshes (PLY/OBJ/STL/OFF/GLB) into millimetres and canonical head axes.

Canonical axes: x = subject's left, y = towards the back of the head, z = up.
Axis presets (rows map file axes onto canonical ones, ``canonical = M @ file``):

* ``"canonical"`` / ``"blender"``: already canonical (Blender's character convention).
* ``"artisynth"``: ArtiSynth's face/jaw models: file x = back, y = lateral, z = up.
  A right-handed file frame makes +y the subject's *right*, so canonical x = −y.
  (The badin meshes are mirror-symmetric about y = 0, so this sign is invisible;
  det = +1 keeps normals outward.)
* ``"artimate"``: artimate's model.blend and Tongue.ply: +x front, +y left, z up.

Units: ``"m"``, ``"cm"``, ``"mm"`` or a number (mm per file unit).  ``None``
detects them from the largest bounding-box extent (a vocal-tract part is
30–120 mm): below 0.5 → metres, below 20 → centimetres, else millimetres; so a
whole head (> 20 cm) stored in centimetres would be misread and needs
explicit units.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..ema_bvh.errors import EmaFormatError

__all__ = [
    "AXES_PRESETS",
    "MESH_SUFFIXES",
    "UNIT_SCALE_MM",
    "axes_matrix",
    "detect_units",
    "load_mesh",
    "subdivide_to_edge",
    "transform_mesh",
]

AXES_PRESETS: dict[str, np.ndarray] = {
    "canonical": np.eye(3),
    "blender": np.eye(3),
    "artisynth": np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
    "artimate": np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
}
UNIT_SCALE_MM: dict[str, float] = {"m": 1000.0, "cm": 10.0, "mm": 1.0}
MESH_SUFFIXES = (".ply", ".obj", ".stl", ".off", ".glb", ".gltf")


def axes_matrix(axes: str | Sequence[Sequence[float]] | np.ndarray | None) -> np.ndarray:
    """The 3×3 file→canonical matrix of a preset name or an explicit matrix (None = canonical)."""
    if axes is None:
        return np.eye(3)
    if isinstance(axes, str):
        try:
            return AXES_PRESETS[axes.strip().lower()].copy()
        except KeyError:
            raise ValueError(f"unknown axes preset {axes!r}; known: {sorted(AXES_PRESETS)}") from None
    m = np.asarray(axes, dtype=float)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise ValueError(f"axes must be a preset name or a 3x3 matrix, got shape {m.shape}")
    if abs(np.linalg.det(m)) < 1e-9:
        raise ValueError("axes matrix is singular")
    return m


def detect_units(vertices: np.ndarray) -> tuple[str, float]:
    """(unit name, mm per unit) guessed from the largest bounding-box extent (see module docstring)."""
    v = np.asarray(vertices, dtype=float)
    extent = float(np.ptp(v, axis=0).max()) if len(v) else 0.0
    if extent < 0.5:
        return "m", 1000.0
    if extent < 20.0:
        return "cm", 10.0
    return "mm", 1.0


def _unit_scale(units: str | float | None, vertices: np.ndarray) -> float:
    if units is None:
        return detect_units(vertices)[1]
    if isinstance(units, str):
        try:
            return UNIT_SCALE_MM[units.strip().lower()]
        except KeyError:
            raise ValueError(f"unknown units {units!r}; use one of {sorted(UNIT_SCALE_MM)} or mm per unit") from None
    scale = float(units)
    if not np.isfinite(scale) or scale <= 0:
        raise ValueError(f"units must be positive (mm per file unit), got {units!r}")
    return scale


def transform_mesh(vertices: np.ndarray, faces: np.ndarray, scale: float = 1.0,
                   matrix: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Scale and map vertices ``canonical = scale · M @ v``; faces are flipped if det(M) < 0."""
    m = np.eye(3) if matrix is None else np.asarray(matrix, dtype=float)
    v = (np.asarray(vertices, dtype=float) @ m.T) * float(scale)
    f = np.asarray(faces, dtype=np.int64)
    if np.linalg.det(m) < 0:
        f = f[:, ::-1].copy()
    return v, f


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
        scale = _unit_scale(units, clean.vertices)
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
