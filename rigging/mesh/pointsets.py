"""Point sets, polylines and surface samples for registration: parsing, densifying, rigid fits (numpy only)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ...ema_bvh.errors import SettingsError

__all__ = ["apply_matrix", "as_geometry", "densify_polyline", "rotation_matrix", "sample_surface", "umeyama"]


def apply_matrix(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``points (N, 3) → (M[:3, :3] @ p + M[:3, 3])``."""
    m = np.asarray(matrix, dtype=float)
    return np.asarray(points, dtype=float) @ m[:3, :3].T + m[:3, 3]


def as_geometry(obj: Any, what: str = "geometry") -> tuple[np.ndarray, np.ndarray | None]:
    """(points (N, 3) float, faces (T, 3) or None) from a trimesh, a (vertices, faces) pair or points."""
    if hasattr(obj, "vertices") and hasattr(obj, "faces"):
        v, f = np.asarray(obj.vertices, dtype=float), np.asarray(obj.faces, dtype=np.int64)
    elif isinstance(obj, tuple | list) and len(obj) == 2 and np.ndim(obj[1]) == 2 and np.ndim(obj[0]) == 2 \
            and np.shape(obj[1])[1] == 3 and np.issubdtype(np.asarray(obj[1]).dtype, np.integer):
        v, f = np.asarray(obj[0], dtype=float), np.asarray(obj[1], dtype=np.int64)
    else:
        try:
            v, f = np.asarray(obj, dtype=float), None
        except (TypeError, ValueError):  # ragged or not numbers: say what was expected
            raise SettingsError(f"{what} must be a mesh, a (vertices, integer faces) pair or points (N, 3)") from None
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 3:
        raise SettingsError(f"{what} must be a mesh or at least 3 points (N, 3), got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        keep = np.all(np.isfinite(v), axis=1)
        if f is not None or keep.sum() < 3:
            raise SettingsError(f"{what} has non-finite coordinates")
        v = v[keep]
    if f is not None and (f.ndim != 2 or f.shape[1] != 3 or len(f) == 0 or f.min() < 0 or f.max() >= len(v)):
        raise SettingsError(f"{what} faces must be (T, 3) indices into its {len(v)} vertices")
    return v, f


def densify_polyline(points: np.ndarray, max_step_mm: float = 0.5) -> np.ndarray:
    """Insert points along an ordered polyline so consecutive points are at most ``max_step_mm`` apart."""
    p = np.asarray(points, dtype=float)
    if len(p) < 2:
        return p.copy()
    seg = np.diff(p, axis=0)
    n = np.maximum(1, np.ceil(np.linalg.norm(seg, axis=1) / float(max_step_mm)).astype(int))
    t = np.concatenate([np.arange(k) / k for k in n])
    start = np.repeat(np.arange(len(seg)), n)
    return np.vstack([p[start] + t[:, None] * seg[start], p[-1:]])


def sample_surface(vertices: np.ndarray, faces: np.ndarray, spacing_mm: float = 0.5,
                   rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Vertices plus area-uniform random face points (about one per spacing²), with unit normals."""
    rng = np.random.default_rng(0) if rng is None else rng
    v, f = np.asarray(vertices, dtype=float), np.asarray(faces)
    tri = v[f]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(fn, axis=1)
    fn = fn / np.where(area2 > 0, area2, 1.0)[:, None]
    vn = np.zeros_like(v)
    for k in range(3):
        np.add.at(vn, f[:, k], fn * area2[:, None])
    vn /= np.maximum(np.linalg.norm(vn, axis=1), 1e-300)[:, None]
    used = np.unique(f)
    n = min(int(0.5 * area2.sum() / float(spacing_mm) ** 2), 2_000_000)
    if n > 0 and area2.sum() > 0:
        face = rng.choice(len(f), size=n, p=area2 / area2.sum())
        u, w = rng.random((2, n))
        flip = u + w > 1
        u[flip], w[flip] = 1 - u[flip], 1 - w[flip]
        pts = tri[face, 0] + u[:, None] * (tri[face, 1] - tri[face, 0]) + w[:, None] * (tri[face, 2] - tri[face, 0])
        return np.vstack([v[used], pts]), np.vstack([vn[used], fn[face]])
    return v[used], vn[used]


def rotation_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rotation vector (rad) → 3×3 matrix (Rodrigues)."""
    w = np.asarray(rotvec, dtype=float)
    angle = float(np.linalg.norm(w))
    if angle < 1e-15:
        return np.eye(3)
    k = w / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * (kx @ kx)


def umeyama(src: np.ndarray, dst: np.ndarray, scale: bool = False, weights: np.ndarray | None = None,
            ) -> tuple[np.ndarray, float, np.ndarray]:
    """Weighted least-squares (R, s, t) with ``dst ≈ s R src + t`` (proper rotation; any dimension)."""
    a, b = np.asarray(src, dtype=float), np.asarray(dst, dtype=float)
    w = np.ones(len(a)) if weights is None else np.asarray(weights, dtype=float)
    w = w / w.sum()
    ca, cb = w @ a, w @ b
    a0, b0 = a - ca, b - cb
    u, sig, vt = np.linalg.svd((b0 * w[:, None]).T @ a0)
    d = np.ones(len(sig))
    d[-1] = np.sign(np.linalg.det(u @ vt)) or 1.0
    r = u @ np.diag(d) @ vt
    var = float(w @ np.sum(a0**2, axis=1))
    s = float((sig * d).sum() / var) if scale and var > 0 else 1.0
    return r, s, cb - s * r @ ca
