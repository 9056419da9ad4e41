"""Segmented MRI volume → closed, smooth, evenly triangulated tongue mesh (mm).

A binary mask or label volume with anisotropic voxels (thick MRI slices) is
turned into a signed distance field with the TRUE voxel spacing (so the
surface lies halfway between inside and outside voxel centres, and between
thick slices it follows the nearest-voxel distances rather than stair steps);
its zero set is extracted by marching tetrahedra (numpy, vectorised, always a
closed 2-manifold), Taubin-smoothed (volume-preserving) and remeshed to evenly
sized triangles with pymeshlab's isotropic explicit remeshing.  Continuous
volumes (probability maps, intensities) are meshed directly at ``level``.

Vertices are in mm in the voxel frame: voxel ``(i, j, k)`` centre is at
``(i, j, k) * spacing_mm`` (index axes → x, y, z), unless ``affine`` is given.
scipy and pymeshlab are imported inside the functions (the Blender extension
does not ship them); nibabel is needed only for NIfTI files.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ...ema_bvh.errors import EmaFormatError, SettingsError

__all__ = ["RAS_TO_CANONICAL", "Volume", "VolumeMesh", "load_volume", "marching_tetrahedra",
           "mesh_from_volume", "triangle_quality"]

#: NIfTI world axes (RAS+: x right, y anterior, z superior) → canonical (x left, y back, z up).
RAS_TO_CANONICAL = np.diag([-1.0, -1.0, 1.0])

# Kuhn decomposition of the unit cube into 6 tetrahedra along the main diagonal (corner bit
# i = x, 2 = y, 4 = z); consistent across neighbouring cubes, so the surface is closed.
_TETS = [(0, 1 << a, (1 << a) | (1 << b), 7) for a, b in
         ((0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1))]


def _case_table() -> list[list[tuple[tuple[int, int], ...]]]:
    """Per inside-bit pattern of a tetrahedron (0..15): triangles as three (inside, outside) edges."""
    table: list[list[tuple[tuple[int, int], ...]]] = []
    for case in range(16):
        inside = [k for k in range(4) if case >> k & 1]
        outside = [k for k in range(4) if not case >> k & 1]
        if len(inside) in (0, 4):
            table.append([])
        elif len(inside) == 1:
            table.append([tuple((inside[0], o) for o in outside)])
        elif len(inside) == 3:
            table.append([tuple((i, outside[0]) for i in inside)])
        else:
            (a, b), (c, d) = inside, outside
            table.append([((a, c), (a, d), (b, d)), ((a, c), (b, d), (b, c))])
    return table


_CASES = _case_table()


@dataclasses.dataclass(frozen=True)
class Volume:
    """A volume as loaded: ``data`` (I, J, K), voxel ``spacing_mm`` (3,), ``affine`` index→world mm or None."""

    data: np.ndarray
    spacing_mm: tuple[float, float, float]
    affine: np.ndarray | None = None
    path: Path | None = None


@dataclasses.dataclass(frozen=True)
class VolumeMesh:
    """Mesh from :func:`mesh_from_volume`: vertices (V, 3) mm, faces (T, 3), and a report dict."""

    vertices: np.ndarray
    faces: np.ndarray
    report: dict[str, Any]


def load_volume(path: str | os.PathLike, spacing_mm: Sequence[float] | None = None) -> Volume:
    """Read ``.npy`` (``spacing_mm`` required) or NIfTI ``.nii``/``.nii.gz`` (spacing and affine from the header).

    The NIfTI affine is mapped to canonical axes (RAS+ → x left, y back, z up).
    Raises EmaFormatError naming the file on unreadable input or a missing spacing.
    """
    p = Path(path)
    if not p.is_file():
        raise EmaFormatError(p, "no such volume file")
    name = p.name.lower()
    if name.endswith(".npy"):
        if spacing_mm is None:
            raise EmaFormatError(p, "a .npy volume has no voxel size: give spacing_mm (e.g. --spacing 0.8,0.8,3)")
        try:
            data = np.load(p, allow_pickle=False, mmap_mode="r")
        except (ValueError, OSError, EOFError) as exc:
            raise EmaFormatError(p, f"not a readable .npy array: {exc}") from None
        if data.ndim != 3:
            raise EmaFormatError(p, f"expected a 3-D volume, got shape {data.shape}")
        return Volume(np.asarray(data), _spacing(spacing_mm, p), None, p)
    if name.endswith((".nii", ".nii.gz")):
        try:
            import nibabel
        except ImportError:
            raise EmaFormatError(p, "install nibabel to read NIfTI (or save the mask as .npy and give the "
                                    "spacing)") from None
        try:
            img = nibabel.load(str(p))
            data = np.asarray(img.dataobj)
            zooms = tuple(float(z) for z in img.header.get_zooms()[:3])
            affine = np.asarray(img.affine, dtype=float)
        except Exception as exc:  # nibabel raises many types on malformed headers
            raise EmaFormatError(p, f"cannot read NIfTI: {exc}") from None
        if data.ndim == 4 and data.shape[3] == 1:
            data = data[..., 0]
        if data.ndim != 3:
            raise EmaFormatError(p, f"expected a 3-D volume, got shape {data.shape}")
        spacing = _spacing(spacing_mm if spacing_mm is not None else zooms, p)
        canon = np.eye(4)
        canon[:3, :3] = RAS_TO_CANONICAL
        return Volume(data, spacing, canon @ affine, p)
    raise EmaFormatError(p, "unsupported volume type; expected .npy, .nii or .nii.gz")


def _spacing(spacing: Sequence[float], where: Any = "spacing_mm") -> tuple[float, float, float]:
    try:
        s = tuple(float(v) for v in spacing)
    except (TypeError, ValueError):
        s = ()
    if len(s) != 3 or not all(np.isfinite(v) and v > 0 for v in s):
        msg = f"voxel spacing must be three positive numbers in mm, got {spacing!r}"
        if isinstance(where, Path):
            raise EmaFormatError(where, msg)
        raise SettingsError(msg)
    return s  # type: ignore[return-value]


def marching_tetrahedra(field: np.ndarray, level: float = 0.0,
                        spacing_mm: Sequence[float] = (1.0, 1.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """Isosurface ``field == level`` → ``(vertices mm, faces)``, inside = ``field > level``.

    Each cube splits into 6 tetrahedra (Kuhn), a vertex per crossed grid edge,
    linearly interpolated; faces point outwards (towards ``field < level``).
    Closed when the field is below ``level`` on the array border.
    """
    f = np.asarray(field, dtype=np.float64)
    if f.ndim != 3 or min(f.shape) < 2:
        raise SettingsError(f"field must be a 3-D array of at least 2x2x2, got shape {f.shape}")
    sp = np.asarray(_spacing(spacing_mm), dtype=np.float64)
    nx, ny, nz = f.shape
    inside = f > level
    corner_off = [(c & 1, c >> 1 & 1, c >> 2 & 1) for c in range(8)]
    corners = [inside[dx:nx - 1 + dx, dy:ny - 1 + dy, dz:nz - 1 + dz] for dx, dy, dz in corner_off]
    count = np.zeros(corners[0].shape, dtype=np.uint8)
    for c in corners:
        count += c
    cell = np.flatnonzero((count > 0) & (count < 8))
    if len(cell) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    ci, cj, ck = np.unravel_index(cell, corners[0].shape)
    base = (ci * ny + cj) * nz + ck  # linear grid index of corner 0
    corner_lin = np.array([dx * ny * nz + dy * nz + dz for dx, dy, dz in corner_off])
    flat_in = inside.ravel()
    keys: list[np.ndarray] = []
    for tet in _TETS:
        g = base[:, None] + corner_lin[list(tet)][None, :]  # (M, 4) grid indices
        case = (flat_in[g] * np.array([1, 2, 4, 8])).sum(axis=1)
        for c in range(1, 15):
            rows = np.flatnonzero(case == c)
            if len(rows) == 0:
                continue
            for tri in _CASES[c]:
                keys.append(np.stack([np.stack([g[rows, a], g[rows, b]], axis=1) for a, b in tri], axis=1))
    edges = np.concatenate(keys)  # (T, 3, 2): (inside, outside) grid indices per triangle corner
    n_grid = f.size
    key = edges[..., 0] * n_grid + edges[..., 1]
    uniq, inverse = np.unique(key.ravel(), return_inverse=True)
    a, b = uniq // n_grid, uniq % n_grid
    fa, fb = f.ravel()[a], f.ravel()[b]
    t = np.clip((fa - level) / (fa - fb), 1e-6, 1 - 1e-6)[:, None]
    pa = np.column_stack(np.unravel_index(a, f.shape)).astype(np.float64)
    pb = np.column_stack(np.unravel_index(b, f.shape)).astype(np.float64)
    verts = (pa + t * (pb - pa)) * sp
    faces = inverse.reshape(-1, 3).astype(np.int64)
    # orient outwards: the normal must point along inside → outside of the first corner's edge
    tri = verts[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    out_dir = (pb - pa)[faces[:, 0]] * sp
    flip = np.einsum("ij,ij->i", normal, out_dir) < 0
    faces[flip] = faces[flip][:, ::-1]
    return verts, faces


def _signed_distance(mask: np.ndarray, spacing: Sequence[float]) -> np.ndarray:
    """Signed distance (mm, > 0 inside) from each voxel centre to the nearest voxel of the other kind."""
    from scipy import ndimage

    d_in = ndimage.distance_transform_edt(mask, sampling=spacing)
    d_out = ndimage.distance_transform_edt(~mask, sampling=spacing)
    return np.where(mask, d_in, -d_out)


def _coarsen(field: np.ndarray, spacing: Sequence[float], iso: float,
             step_mm: float | None) -> tuple[np.ndarray, tuple[float, float, float]]:
    """Resample (trilinear) axes finer than ``step_mm`` to about that step: remeshing drops finer detail anyway."""
    sp = np.asarray(spacing, dtype=float)
    if step_mm is None or np.all(sp >= 0.75 * step_mm):
        return field, tuple(sp)  # type: ignore[return-value]
    from scipy import ndimage

    extent = (np.asarray(field.shape) - 1) * sp
    new = np.where(sp < 0.75 * step_mm, extent / np.maximum(np.round(extent / step_mm), 1), sp)
    shape = np.round(extent / new).astype(int) + 1
    coords = np.meshgrid(*[np.arange(n) * (ns / s) for n, ns, s in zip(shape, new, sp, strict=True)],
                         indexing="ij", sparse=False)
    out = ndimage.map_coordinates(field, coords, order=1, mode="nearest")
    floor = min(float(field.min()), iso - 1.0)
    out[[0, -1]] = floor
    out[:, [0, -1]] = floor
    out[:, :, [0, -1]] = floor
    return out, tuple(new)  # type: ignore[return-value]


def triangle_quality(vertices: np.ndarray, faces: np.ndarray) -> dict[str, float]:
    """Minimum angle (deg; also its 1st percentile), share of angles below 30°, aspect ratio (1 = equilateral)."""
    tri = np.asarray(vertices, dtype=float)[np.asarray(faces)]
    e = np.stack([tri[:, 2] - tri[:, 1], tri[:, 0] - tri[:, 2], tri[:, 1] - tri[:, 0]], axis=1)
    lengths = np.linalg.norm(e, axis=2)
    cos = np.stack([-np.einsum("ij,ij->i", e[:, (k + 1) % 3], e[:, (k + 2) % 3])
                    / np.maximum(lengths[:, (k + 1) % 3] * lengths[:, (k + 2) % 3], 1e-300)
                    for k in range(3)], axis=1)
    angles = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    area = 0.5 * np.linalg.norm(np.cross(e[:, 0], e[:, 1]), axis=1)
    inradius = 2 * area / np.maximum(lengths.sum(axis=1), 1e-300)
    aspect = lengths.max(axis=1) / np.maximum(2 * np.sqrt(3) * inradius, 1e-300)
    return {"min_angle_deg": float(angles.min()), "min_angle_p1_deg": float(np.percentile(angles.min(axis=1), 1)),
            "angles_below_30_pct": float(100 * np.mean(angles.min(axis=1) < 30)),
            "aspect_mean": float(aspect.mean()), "aspect_max": float(aspect.max()),
            "edge_mean_mm": float(lengths.mean()), "edge_std_mm": float(lengths.std())}


def _clean_mask(mask: np.ndarray, largest_only: bool, fill_holes: bool) -> np.ndarray:
    if not (largest_only or fill_holes) or not mask.any():
        return mask
    from scipy import ndimage

    if largest_only:
        labels, n = ndimage.label(mask, structure=np.ones((3, 3, 3), dtype=bool))
        if n > 1:
            sizes = np.bincount(labels.ravel())[1:]
            mask = labels == 1 + int(np.argmax(sizes))
    if fill_holes:
        mask = ndimage.binary_fill_holes(mask)
    return mask


def _select(volume: np.ndarray, label: int | None, level: float) -> tuple[np.ndarray, bool]:
    """(array to mesh, is_mask): the label's voxels, a 0/1 mask, or a continuous volume."""
    v = np.asarray(volume)
    if v.ndim != 3:
        raise SettingsError(f"volume must be 3-D, got shape {v.shape}")
    if label is not None:
        mask = v == label
        if not mask.any():
            found = np.unique(v)[:20]
            raise SettingsError(f"label {label} does not occur in the volume (values: {found.tolist()})")
        return mask, True
    if v.dtype == bool:
        return v, True
    if np.issubdtype(v.dtype, np.integer):
        values = np.unique(v)
        if len(values) > 2 or not np.all(np.isin(values, (0, 1))):
            raise SettingsError(f"integer volume with values {values[:20].tolist()}: choose a label with label=")
        return v.astype(bool), True
    if np.all((v == 0) | (v == 1)):
        return v.astype(bool), True
    return v.astype(np.float64), False


def mesh_from_volume(volume: np.ndarray, spacing_mm: Sequence[float], level: float = 0.5, *,
                     target_edge_mm: float | None = 2.0, smooth_iterations: int = 10,
                     label: int | None = None, remesh_iterations: int = 8,
                     largest_only: bool = True, fill_holes: bool = True,
                     affine: np.ndarray | None = None) -> VolumeMesh:
    """Segmented volume → closed, watertight, smooth mesh with evenly sized triangles (vertices mm).

    ``label`` picks one label of a label volume; a boolean/0-1 volume is a mask;
    both become a signed distance meshed at 0 (``level`` then unused).  Other
    volumes are meshed at ``level``.  ``smooth_iterations`` Taubin steps (0 =
    none), then isotropic remeshing to ``target_edge_mm`` (None = skip).
    Masks keep only their largest 26-connected part (``largest_only``) with
    inner cavities filled (``fill_holes``): one closed shell, no islands.
    ``affine`` (4, 4) maps voxel indices to output mm instead of ``spacing_mm``.
    The report gives counts, watertightness, volume, triangle quality and times.
    """
    import trimesh

    t0 = time.perf_counter()
    spacing = _spacing(spacing_mm)
    arr, is_mask = _select(volume, label, level)
    if is_mask:
        arr = _clean_mask(arr, largest_only, fill_holes)
    else:
        arr = np.where(np.isfinite(arr), arr, -np.inf)
    occupied = arr if is_mask else arr > level
    if not occupied.any():
        raise SettingsError("the volume has no voxel inside the surface (empty mask or level above every value)")
    # crop to the object (+ 2 voxels) and pad with outside, so the surface is closed and the EDT small
    idx = np.argwhere(occupied)
    lo = np.maximum(idx.min(axis=0) - 2, 0)
    hi = np.minimum(idx.max(axis=0) + 3, arr.shape)
    crop = arr[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
    if is_mask:
        crop = np.pad(crop, 1, constant_values=False)
        field, iso = _signed_distance(crop, spacing), 0.0
    else:
        finite = crop[np.isfinite(crop)]
        floor = min(float(finite.min()), level) - 1.0
        field, iso = np.pad(np.maximum(crop, floor), 1, constant_values=floor), float(level)
    origin = (lo - 1) * np.asarray(spacing)
    field, grid_mm = _coarsen(field, spacing, iso, None if target_edge_mm is None else float(target_edge_mm) / 2)
    verts, faces = marching_tetrahedra(field, iso, grid_mm)
    verts = verts + origin
    t_extract = time.perf_counter() - t0
    n_extracted = len(verts)
    verts, faces = _smooth_and_remesh(verts, faces, smooth_iterations, target_edge_mm, remesh_iterations)
    if affine is not None:
        a = np.asarray(affine, dtype=float)
        if a.shape != (4, 4):
            raise SettingsError(f"affine must be 4x4, got {a.shape}")
        index = verts / np.asarray(spacing)
        verts = index @ a[:3, :3].T + a[:3, 3]
        if np.linalg.det(a[:3, :3]) < 0:
            faces = faces[:, ::-1].copy()
    mesh = trimesh.Trimesh(verts, faces, process=False)
    report: dict[str, Any] = {
        "spacing_mm": spacing, "voxels_inside": int(occupied.sum()), "mode": "mask" if is_mask else "level",
        "extracted_vertices": n_extracted, "vertices": len(verts), "faces": len(faces),
        "watertight": bool(mesh.is_watertight), "winding_consistent": bool(mesh.is_winding_consistent),
        "volume_mm3": float(mesh.volume), "mask_volume_mm3": float(occupied.sum() * np.prod(spacing)),
        **triangle_quality(verts, faces),
        "time_extract_s": t_extract, "time_total_s": time.perf_counter() - t0}
    return VolumeMesh(verts, faces, report)


def _smooth_and_remesh(verts: np.ndarray, faces: np.ndarray, smooth_iterations: int,
                       target_edge_mm: float | None, remesh_iterations: int) -> tuple[np.ndarray, np.ndarray]:
    """Taubin smoothing (λ 0.5, μ −0.53) then isotropic explicit remeshing, via pymeshlab."""
    if smooth_iterations <= 0 and target_edge_mm is None:
        return verts, faces
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=verts, face_matrix=faces.astype(np.int32)))
    if smooth_iterations > 0:
        ms.apply_coord_taubin_smoothing(lambda_=0.5, mu=-0.53, stepsmoothnum=int(smooth_iterations))
    if target_edge_mm is not None:
        edge = float(target_edge_mm)
        if not np.isfinite(edge) or edge <= 0:
            raise SettingsError(f"target_edge_mm must be positive, got {target_edge_mm!r}")
        # checksurfdist=False: ~5x faster; reprojection onto the smoothed input keeps the shape
        ms.meshing_isotropic_explicit_remeshing(iterations=int(remesh_iterations),
                                                targetlen=pymeshlab.PureValue(edge), featuredeg=180.0,
                                                checksurfdist=False, reprojectflag=True)
    m = ms.current_mesh()
    return np.asarray(m.vertex_matrix(), dtype=np.float64), np.asarray(m.face_matrix(), dtype=np.int64)
