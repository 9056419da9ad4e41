"""Coordinate conventions: device axes → canonical head axes, and coil-axis encodings.

Canonical axes (see :mod:`ema_rig.ema_bvh.recording`): x = subject's left,
y = towards the back of the head, z = up, millimetres.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "CARSTENS_TO_CANONICAL",
    "MOCHA_TO_CANONICAL",
    "to_canonical",
    "phi_theta_to_axis",
    "axis_to_phi_theta",
    "quaternion_to_matrix",
    "normalize",
]

#: Carstens AG500/AG501 (normpos/Autokal as stored): x to the front, y to the
#: subject's left, z up.  canonical = M @ carstens.  det(M) = +1.
CARSTENS_TO_CANONICAL = np.array(
    [[0.0, 1.0, 0.0],
     [-1.0, 0.0, 0.0],
     [0.0, 0.0, 1.0]]
)

#: MOCHA-TIMIT midsagittal (x towards the back, y up) embedded as (x, y, 0):
#: canonical y = mocha x, canonical z = mocha y, lateral x = 0.
MOCHA_TO_CANONICAL = np.array(
    [[0.0, 0.0, 1.0],
     [1.0, 0.0, 0.0],
     [0.0, 1.0, 0.0]]
)


def to_canonical(vectors: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """Apply a 3×3 axis map to an array of vectors ``(..., 3)``."""
    return np.einsum("ij,...j->...i", matrix, vectors)


def normalize(vectors: np.ndarray) -> np.ndarray:
    """Unit vectors along ``vectors`` (..., 3); zero or non-finite rows become NaN."""
    v = np.asarray(vectors, dtype=np.float64)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = v / n
    bad = ~np.isfinite(n[..., 0]) | (n[..., 0] == 0)
    out[bad] = np.nan
    return out


def phi_theta_to_axis(phi_deg: np.ndarray, theta_deg: np.ndarray) -> np.ndarray:
    """Carstens spherical angles (azimuth phi, elevation theta, degrees) → unit axis.

    ``(cos θ cos φ, cos θ sin φ, sin θ)`` in the device's own axes (TAPADM
    ``calcamps.m``, MATLAB ``sph2cart``).
    """
    phi = np.radians(np.asarray(phi_deg, dtype=np.float64))
    theta = np.radians(np.asarray(theta_deg, dtype=np.float64))
    ct = np.cos(theta)
    return np.stack([ct * np.cos(phi), ct * np.sin(phi), np.sin(theta)], axis=-1)


def axis_to_phi_theta(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`phi_theta_to_axis`: phi in (-180, 180], theta in [-90, 90], degrees."""
    a = normalize(axis)
    phi = np.degrees(np.arctan2(a[..., 1], a[..., 0]))
    theta = np.degrees(np.arcsin(np.clip(a[..., 2], -1.0, 1.0)))
    return phi, theta


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` as (w, x, y, z) → rotation matrices ``(..., 3, 3)``."""
    q = np.asarray(q, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    m = np.empty((*q.shape[:-1], 3, 3))
    m[..., 0, 0] = 1 - 2 * (y * y + z * z)
    m[..., 0, 1] = 2 * (x * y - w * z)
    m[..., 0, 2] = 2 * (x * z + w * y)
    m[..., 1, 0] = 2 * (x * y + w * z)
    m[..., 1, 1] = 1 - 2 * (x * x + z * z)
    m[..., 1, 2] = 2 * (y * z - w * x)
    m[..., 2, 0] = 2 * (x * z - w * y)
    m[..., 2, 1] = 2 * (y * z + w * x)
    m[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return m
