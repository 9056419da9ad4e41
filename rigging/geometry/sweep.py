"""Closed meshes from stacked rings: the building block of the procedural tongue, jaw and palate.

A stack of R rings of K points each, closed by a pole vertex at both ends, is a
topological sphere: every edge is shared by exactly two triangles (watertight).
Faces are oriented so that the signed volume is positive (normals point out).
"""

from __future__ import annotations

import numpy as np

from ...ema_bvh.errors import SettingsError

__all__ = [
    "rings_to_mesh",
    "signed_volume",
    "superellipse_ring",
    "tube",
    "uv_sphere",
]


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Signed volume of a closed triangle mesh (positive when the faces wind outwards)."""
    v = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    return float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0)


def rings_to_mesh(rings: np.ndarray, start_pole: np.ndarray, end_pole: np.ndarray,
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Vertices ``(R·K + 2, 3)`` and triangles ``(2·R·K, 3)`` of rings ``(R, K, 3)`` capped by two poles."""
    rings = np.asarray(rings, dtype=np.float64)
    n_rings, k = rings.shape[:2]
    if n_rings < 1 or k < 3:
        raise SettingsError(f"need at least 1 ring of 3 points, got {rings.shape}")
    verts = np.vstack([np.reshape(start_pole, (1, 3)), rings.reshape(-1, 3), np.reshape(end_pole, (1, 3))])
    j = np.arange(k)
    jn = (j + 1) % k
    first = 1 + j
    faces = [np.column_stack([np.zeros(k, int), 1 + jn, first])]
    for r in range(n_rings - 1):
        a, b = 1 + r * k + j, 1 + r * k + jn
        c, d = a + k, b + k
        faces.append(np.column_stack([a, b, d]))
        faces.append(np.column_stack([a, d, c]))
    last = 1 + (n_rings - 1) * k
    end = len(verts) - 1
    faces.append(np.column_stack([last + j, last + jn, np.full(k, end)]))
    tri = np.vstack(faces).astype(np.int64)
    if signed_volume(verts, tri) < 0:
        tri = tri[:, ::-1].copy()
    return verts, tri


def superellipse_ring(centre: np.ndarray, axis_a: np.ndarray, axis_b: np.ndarray, radius_a: np.ndarray,
                      radius_b: np.ndarray, n: int, exponent: float = 2.0) -> np.ndarray:
    """Rings ``(R, n, 3)``: ``centre + ra·f(cos θ)·a + rb·f(sin θ)·b`` with ``f(c) = sign(c)|c|^(2/e)``.

    θ = 0 lies at ``centre + ra·a``.  Arguments broadcast over R rings; exponent 2 is an ellipse,
    larger values give fuller, boxier sections.
    """
    theta = np.linspace(0.0, 2 * np.pi, int(n), endpoint=False)
    p = 2.0 / float(exponent)
    ca = np.sign(np.cos(theta)) * np.abs(np.cos(theta)) ** p
    sb = np.sign(np.sin(theta)) * np.abs(np.sin(theta)) ** p
    c = np.atleast_2d(centre)[:, None, :]
    a = np.atleast_2d(axis_a)[:, None, :]
    b = np.atleast_2d(axis_b)[:, None, :]
    ra = np.atleast_1d(radius_a)[:, None, None]
    rb = np.atleast_1d(radius_b)[:, None, None]
    return c + ra * ca[None, :, None] * a + rb * sb[None, :, None] * b


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def tube(path: np.ndarray, thin_dir: np.ndarray, radius_thin: np.ndarray, radius_wide: np.ndarray, *,
         n_around: int = 24, exponent: float = 2.0, cap_rings: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """A closed tube along ``path (M, 3)`` with rounded ends (half-ellipsoid caps).

    The section at each path point lies in the plane normal to the path; its thin
    axis is ``thin_dir`` made perpendicular to the tangent.  ``radius_*`` are ``(M,)``.
    """
    path = np.asarray(path, dtype=np.float64)
    tangent = _unit(np.gradient(path, axis=0))
    a = _unit(thin_dir - tangent * np.einsum("ij,ij->i", thin_dir, tangent)[:, None])
    b = np.cross(tangent, a)
    rt = np.broadcast_to(np.asarray(radius_thin, dtype=float), (len(path),))
    rw = np.broadcast_to(np.asarray(radius_wide, dtype=float), (len(path),))
    rings = [superellipse_ring(path, a, b, rt, rw, n_around, exponent)]
    caps = []
    for end, sign in ((0, -1.0), (-1, 1.0)):
        length = 0.8 * min(rt[end], rw[end])
        phi = np.linspace(0.0, np.pi / 2, cap_rings + 2)[1:-1]
        centre = path[end] + sign * length * np.sin(phi)[:, None] * tangent[end]
        scale = np.cos(phi)
        caps.append((superellipse_ring(centre, np.repeat(a[end][None], len(phi), 0),
                                       np.repeat(b[end][None], len(phi), 0), rt[end] * scale,
                                       rw[end] * scale, n_around, exponent),
                     path[end] + sign * length * tangent[end]))
    (start_caps, start_pole), (end_caps, end_pole) = caps
    all_rings = np.concatenate([start_caps[::-1], rings[0], end_caps], axis=0)
    return rings_to_mesh(all_rings, start_pole, end_pole)


def uv_sphere(radius: float, n: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """A watertight UV sphere centred at the origin: ``n`` segments around, ``n // 2`` bands."""
    n = max(int(n), 4)
    bands = max(n // 2, 2)
    polar = np.linspace(0.0, np.pi, bands + 1)[1:-1]
    rings = superellipse_ring(np.array([[0.0, 0.0, r] for r in radius * np.cos(polar)]),
                              np.tile([1.0, 0.0, 0.0], (len(polar), 1)),
                              np.tile([0.0, 1.0, 0.0], (len(polar), 1)),
                              radius * np.sin(polar), radius * np.sin(polar), n)
    return rings_to_mesh(rings, np.array([0.0, 0.0, radius]), np.array([0.0, 0.0, -radius]))
