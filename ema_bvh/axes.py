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
    "phi_theta_components",
    "signed_permutation",
    "to_canonical_components",
    "axis_to_phi_theta",
    "quaternion_to_matrix",
    "quaternion_axis",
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
    return np.stack(phi_theta_components(phi_deg, theta_deg), axis=-1)


def phi_theta_components(phi_deg: np.ndarray, theta_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The x, y, z components of :func:`phi_theta_to_axis` as three arrays of the angles' shape."""
    phi = np.radians(np.asarray(phi_deg, dtype=np.float64))
    theta = np.radians(np.asarray(theta_deg, dtype=np.float64))
    ct = np.cos(theta)
    return ct * np.cos(phi), ct * np.sin(phi), np.sin(theta)


def signed_permutation(matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(source axis, sign) per output axis when ``matrix`` has one ±1 in each row and column, else None."""
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (3, 3) or not np.isin(m, (-1.0, 0.0, 1.0)).all():
        return None
    perm = np.abs(m).argmax(axis=1)
    if sorted(perm.tolist()) != [0, 1, 2] or np.count_nonzero(m) != 3:
        return None
    return perm, m[np.arange(3), perm]


def to_canonical_components(components: tuple[np.ndarray, np.ndarray, np.ndarray],
                            matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`to_canonical` of the vectors whose x, y, z are ``components`` (float64, one shape), bit for bit,
    and where all three components are finite.

    For a signed permutation (the device axis maps) each output component is
    one input component, ``v + 0.0`` or ``0.0 - v``: what the sum of products
    ``0*a + 1*v + 0*b`` gives for finite values (a zero comes out +0), in one
    pass each instead of a 3×3 product per vector.  Vectors with a component
    that is not finite (whose NaN the products choose) go through
    :func:`to_canonical` itself.
    """
    x, y, z = components
    finite = np.isfinite(x) & np.isfinite(y) & np.isfinite(z)
    found = signed_permutation(matrix)
    if found is None:
        return to_canonical(np.stack(components, axis=-1), matrix), finite
    out = np.empty((*x.shape, 3))
    for i, (source, sign) in enumerate(zip(*found, strict=True)):
        if sign > 0:
            np.add(components[source], 0.0, out=out[..., i])
        else:
            np.subtract(0.0, components[source], out=out[..., i])
    if not finite.all():
        rows = np.flatnonzero(~finite)
        stacked = np.stack([c.reshape(-1)[rows] for c in components], axis=-1)
        out.reshape(-1, 3)[rows] = to_canonical(stacked, matrix)
    return out, finite


def axis_to_phi_theta(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`phi_theta_to_axis`: phi in (-180, 180], theta in [-90, 90], degrees."""
    a = normalize(axis)
    phi = np.degrees(np.arctan2(a[..., 1], a[..., 0]))
    theta = np.degrees(np.arcsin(np.clip(a[..., 2], -1.0, 1.0)))
    return phi, theta


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` as (w, x, y, z) → rotation matrices ``(..., 3, 3)``."""
    unit = _unit_quaternions(q)
    m = np.empty((*unit[0].shape, 3, 3))
    for k in range(3):
        for i, entry in enumerate(_matrix_column(*unit, k)):
            m[..., i, k] = entry
    return m


def quaternion_axis(q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Column ``k`` of :func:`quaternion_to_matrix` (the local axis ``k`` rotated) as three component arrays."""
    return _matrix_column(*_unit_quaternions(q), k)


def _unit_quaternions(q: np.ndarray) -> tuple[np.ndarray, ...]:
    q = np.asarray(q, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return q[..., 0], q[..., 1], q[..., 2], q[..., 3]


def _matrix_column(w: np.ndarray, x: np.ndarray, y: np.ndarray, z: np.ndarray,
                   k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if k == 0:
        return 1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)
    if k == 1:
        return 2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)
    return 2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)
