"""Mesh preparation: clean an anatomical scan and decimate it to a vertex budget, with an error report.

Cleaning: duplicate vertices merged, degenerate and duplicate faces, unreferenced
vertices and small disconnected parts dropped (a part is kept when its surface
area is at least ``min_part_fraction`` of the largest part's: 0.01 drops specks
and floating scanner noise but keeps e.g. separate teeth; 1.0 keeps only the
largest).  Decimation: pymeshlab quadric edge collapse preserving topology,
normals and boundaries, repeated until the vertex count is within ~2 % of the
target.  The report gives counts before/after, watertightness, the two-sided
Hausdorff distance (mm) between input and output and the time taken.
trimesh/pymeshlab/scipy are imported inside the functions (the Blender
extension does not ship them).
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ...ema_bvh.atomic import atomic_write
from ...ema_bvh.errors import SettingsError
from ..geometry.axes import UNIT_SCALE_MM, axes_matrix, transform_mesh
from .collision import face_components
from .io import load_mesh

__all__ = ["PreparedMesh", "SAVE_SUFFIXES", "clean_mesh", "decimate", "hausdorff", "prepare_mesh", "save_mesh"]

SAVE_SUFFIXES = (".ply", ".obj", ".stl", ".off")
MeshInput = str | os.PathLike | tuple[np.ndarray, np.ndarray] | Any


@dataclasses.dataclass(frozen=True)
class PreparedMesh:
    """A cleaned (and decimated) mesh: vertices (V, 3) mm canonical, faces (T, 3) int64, report dict."""

    vertices: np.ndarray
    faces: np.ndarray
    report: dict[str, Any]


def _mesh_arrays(source: MeshInput, units: str | float | None,
                 axes: str | Sequence[Sequence[float]] | np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Vertices/faces in mm canonical from a path (via load_mesh), a trimesh or a (vertices, faces) pair.

    In-memory meshes are taken as millimetres unless ``units`` says otherwise.
    """
    if isinstance(source, str | os.PathLike):
        return load_mesh(source, units=units, axes=axes)
    if hasattr(source, "vertices") and hasattr(source, "faces"):
        v, f = np.asarray(source.vertices, dtype=float), np.asarray(source.faces)
    else:
        try:
            v, f = (np.asarray(a) for a in source)
        except (TypeError, ValueError):
            raise SettingsError("mesh must be a path, a trimesh.Trimesh or a (vertices, faces) pair") from None
    v = v.astype(float)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise SettingsError(f"expected vertices (V, 3) and triangles (T, 3), got {v.shape} and {f.shape}")
    if not np.all(np.isfinite(v)):
        raise SettingsError("mesh has non-finite vertex coordinates")
    if f.min() < 0 or f.max() >= len(v):
        raise SettingsError(f"face indices out of range 0..{len(v) - 1}")
    if units is None:
        scale = 1.0
    elif isinstance(units, str):
        if units.lower() not in UNIT_SCALE_MM:
            raise SettingsError(f"unknown units {units!r}; use one of {sorted(UNIT_SCALE_MM)} or mm per unit")
        scale = UNIT_SCALE_MM[units.lower()]
    else:
        scale = float(units)
    return transform_mesh(v, f, scale, axes_matrix(axes))


def clean_mesh(vertices: np.ndarray, faces: np.ndarray, min_part_fraction: float = 0.01,
               ) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Merge duplicate vertices, drop degenerate/duplicate faces, small parts and unreferenced vertices."""
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, dtype=float), np.asarray(faces, dtype=np.int64), process=False)
    mesh.merge_vertices()
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.update_faces(mesh.unique_faces())
    mesh.remove_unreferenced_vertices()
    if len(mesh.faces) == 0:
        raise SettingsError("mesh has only degenerate triangles")
    f = np.asarray(mesh.faces, dtype=np.int64)
    labels = face_components(len(mesh.vertices), f)
    area = np.bincount(labels, weights=mesh.area_faces)
    keep_parts = area >= float(min_part_fraction) * area.max()
    present = np.unique(labels)
    info = {"parts": len(present), "parts_removed": int(np.sum(~keep_parts[present])),
            "faces_removed_with_parts": int(np.sum(~keep_parts[labels]))}
    if not keep_parts[labels].all():
        mesh.update_faces(keep_parts[labels])
        mesh.remove_unreferenced_vertices()
    return np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces, dtype=np.int64), info


def _meshset(vertices: np.ndarray, faces: np.ndarray):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(vertices, dtype=np.float64),
                               face_matrix=np.asarray(faces, dtype=np.int32)))
    return ms


def decimate(vertices: np.ndarray, faces: np.ndarray, target_vertices: int, tolerance: float = 0.02,
             ) -> tuple[np.ndarray, np.ndarray]:
    """Quadric edge-collapse decimation to about ``target_vertices`` (within ``tolerance``, usually < 1 %).

    Topology, face orientation (no flips) and open boundaries are preserved, so a
    watertight input stays watertight.  The face target is the vertex target
    times the current faces-per-vertex ratio, repeated (at most 4 passes).
    """
    target = int(target_vertices)
    if target < 4:
        raise SettingsError(f"target_vertices must be at least 4, got {target_vertices!r}")
    ms = _meshset(vertices, faces)
    for _ in range(4):
        m = ms.current_mesh()
        nv, nf = m.vertex_number(), m.face_number()
        if nv <= target * (1 + tolerance):
            break
        ms.meshing_decimation_quadric_edge_collapse(
            targetfacenum=max(4, round(target * nf / nv)), qualitythr=0.3, preserveboundary=True,
            boundaryweight=1.0, preservenormal=True, preservetopology=True, optimalplacement=True,
            planarquadric=True, autoclean=True)
    ms.meshing_remove_unreferenced_vertices()
    m = ms.current_mesh()
    return np.asarray(m.vertex_matrix(), dtype=np.float64), np.asarray(m.face_matrix(), dtype=np.int64)


def hausdorff(vertices_a: np.ndarray, faces_a: np.ndarray, vertices_b: np.ndarray, faces_b: np.ndarray,
              samples: int = 200_000) -> dict[str, float]:
    """Two-sided surface distance (mm) between meshes A and B: max, mean, and each direction's max/mean.

    pymeshlab samples the vertices, edges and faces of one mesh and measures the
    closest-point distance to the other surface, both ways.
    """
    import pymeshlab

    ms = _meshset(vertices_a, faces_a)
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(vertices_b, dtype=np.float64),
                               face_matrix=np.asarray(faces_b, dtype=np.int32)))
    diag = float(np.linalg.norm(np.ptp(np.vstack([vertices_a, vertices_b]), axis=0)))
    out: dict[str, float] = {}
    for name, (s, t) in {"a_to_b": (0, 1), "b_to_a": (1, 0)}.items():
        n = max(int(samples), ms.mesh(s).vertex_number())
        r = ms.get_hausdorff_distance(sampledmesh=s, targetmesh=t, samplevert=True, sampleedge=True,
                                      sampleface=True, samplenum=n, maxdist=pymeshlab.PureValue(2 * diag))
        out[f"{name}_max_mm"], out[f"{name}_mean_mm"] = float(r["max"]), float(r["mean"])
    out["max_mm"] = max(out["a_to_b_max_mm"], out["b_to_a_max_mm"])
    out["mean_mm"] = 0.5 * (out["a_to_b_mean_mm"] + out["b_to_a_mean_mm"])
    return out


def _watertight(vertices: np.ndarray, faces: np.ndarray) -> bool:
    import trimesh

    return bool(trimesh.Trimesh(vertices, faces, process=False).is_watertight)


def prepare_mesh(path_or_mesh: MeshInput, target_vertices: int | None = None,
                 units: str | float | None = None,
                 axes: str | Sequence[Sequence[float]] | np.ndarray | None = None, *,
                 min_part_fraction: float = 0.01, hausdorff_samples: int = 200_000) -> PreparedMesh:
    """Load (PLY/OBJ/STL/OFF/GLB path, trimesh or (vertices, faces)), clean, decimate; report the error.

    ``units``/``axes`` as in :func:`load_mesh` (in-memory meshes default to mm).
    ``target_vertices=None`` only cleans.  Report keys: ``input_vertices``,
    ``input_faces``, ``vertices``, ``faces``, ``watertight_input``, ``watertight``,
    ``parts``/``parts_removed``, ``hausdorff_max_mm``/``hausdorff_mean_mm``
    (two-sided, input vs output), ``time_s``.
    """
    t0 = time.perf_counter()
    v0, f0 = _mesh_arrays(path_or_mesh, units, axes)
    t1 = time.perf_counter()
    v, f, parts = clean_mesh(v0, f0, min_part_fraction)
    parts["cleaned_vertices"] = len(v)
    t2 = time.perf_counter()
    if target_vertices is not None and len(v) > int(target_vertices):
        v, f = decimate(v, f, int(target_vertices))
    times = {"time_load_s": t1 - t0, "time_clean_s": t2 - t1, "time_decimate_s": time.perf_counter() - t2,
             "time_prepare_s": time.perf_counter() - t0}
    report = mesh_report(v0, f0, v, f, parts, target_vertices, hausdorff(v0, f0, v, f, hausdorff_samples))
    report.update(times, time_s=time.perf_counter() - t0)
    return PreparedMesh(v, f, report)


def mesh_report(v0: np.ndarray, f0: np.ndarray, v: np.ndarray, f: np.ndarray, parts: dict[str, Any],
                target_vertices: int | None, h: dict[str, float]) -> dict[str, Any]:
    """The preparation report (counts, watertightness, parts, Hausdorff) shared by every decimation backend."""
    report: dict[str, Any] = {"input_vertices": len(v0), "input_faces": len(f0),
                              "watertight_input": _watertight(v0, f0), **parts,
                              "target_vertices": target_vertices, "vertices": len(v), "faces": len(f),
                              "watertight": _watertight(v, f)}
    report.update({"hausdorff_max_mm": h["max_mm"], "hausdorff_mean_mm": h["mean_mm"],
                   "hausdorff_input_to_output_max_mm": h["a_to_b_max_mm"],
                   "hausdorff_output_to_input_max_mm": h["b_to_a_max_mm"]})
    return report


def save_mesh(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray, units: str | float = "mm",
              axes: str | Sequence[Sequence[float]] | np.ndarray | None = None) -> Path:
    """Write canonical-mm vertices as PLY (binary), OBJ, STL or OFF by extension, in ``units``/``axes``.

    ``axes`` is the file frame (the inverse of the loading preset), so
    ``load_mesh(save_mesh(p, v, f, units, axes), units, axes)`` round-trips.
    Written atomically (temporary file + rename).
    """
    import trimesh

    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in SAVE_SUFFIXES:
        raise SettingsError(f"cannot write {p.name}: use one of {', '.join(SAVE_SUFFIXES)}")
    if isinstance(units, str):
        if units.lower() not in UNIT_SCALE_MM:
            raise SettingsError(f"unknown units {units!r}; use one of {sorted(UNIT_SCALE_MM)} or mm per unit")
        scale = UNIT_SCALE_MM[units.lower()]
    else:
        scale = float(units)
        if not np.isfinite(scale) or scale <= 0:
            raise SettingsError(f"units must be positive (mm per file unit), got {units!r}")
    v, f = transform_mesh(vertices, faces, 1.0 / scale, np.linalg.inv(axes_matrix(axes)))
    data = trimesh.Trimesh(v, f, process=False).export(file_type=suffix[1:])
    with atomic_write(p, "wb") as fh:
        fh.write(data.encode("utf-8") if isinstance(data, str) else data)
    return p
