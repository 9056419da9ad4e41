"""Coil axes ↔ BVH Euler channels, and the canonical ↔ BVH axis map.

A coil axis n has 2 degrees of freedom; BVH stores 3 Euler angles.  We use the
"azimuth/elevation" closed form generalised to any of the
three BVH axes as the *pole* p.  With the right-handed cyclic triple
(a, q, p) = (rest axis, third axis, pole):

    channels  <p>rotation <q>rotation <a>rotation  with values (φ, −θ, 0)
    R = R_p(φ) · R_q(−θ)   and   R · a = cos θ (cos φ a + sin φ q) + sin θ p = n

where φ = atan2(n·q, n·a) and θ = atan2(n·p, |n × p|).  The map is exact for
every n; its only ill-conditioned directions are n ≈ ±p (φ undefined, the
gimbal lock of this order), so :func:`choose_pole` picks per coil the BVH axis
the coil direction stays farthest from.  The twist is fixed: R · q stays
perpendicular to p (the "roll" of the bone is zero about the pole).
"""

from __future__ import annotations

import numpy as np

from .errors import SettingsError

__all__ = [
    "BVH_TO_CANONICAL",
    "CANONICAL_TO_BVH",
    "apply_euler",
    "axis_to_euler",
    "choose_pole",
    "euler_matrices",
    "pole_channels",
    "sign_continuous",
]

#: BVH (Y-up) = M @ canonical: (x, y, z) → (x, z, −y).  Blender's default BVH
#: import (forward −Z, up Y) maps BVH (X, Y, Z) → (X, −Z, Y), i.e. back to canonical.
CANONICAL_TO_BVH = np.array(
    [[1.0, 0.0, 0.0],
     [0.0, 0.0, 1.0],
     [0.0, -1.0, 0.0]]
)
#: Inverse (= transpose) of :data:`CANONICAL_TO_BVH`.
BVH_TO_CANONICAL = CANONICAL_TO_BVH.T.copy()

_AXES = "XYZ"


def pole_channels(pole: int) -> tuple[str, int]:
    """Rotation channel letters (e.g. ``"ZYX"``) and rest-axis index for a pole axis 0/1/2."""
    a, q = (pole + 1) % 3, (pole + 2) % 3
    return _AXES[pole] + _AXES[q] + _AXES[a], a


def _order_indices(order: str) -> list[int]:
    idx = [_AXES.index(ch) for ch in order.upper()]
    if len(idx) != 3 or len(set(idx)) != 3:
        raise SettingsError(f"Euler order must be a permutation of XYZ, got {order!r}")
    return idx


def apply_euler(order: str, angles_deg: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R · v with R = R_A · R_B · R_C for channel order ``order`` = "ABC" (angles in degrees, (..., 3)).

    Each elementary rotation about BVH axis a (right-handed) turns the other two
    components; they are kept as separate contiguous arrays until the end,
    which is several times faster than working on (..., 3) views.
    """
    ang = np.radians(np.asarray(angles_deg, dtype=np.float64))
    v = np.asarray(v, dtype=np.float64)
    shape = np.broadcast_shapes(v.shape[:-1], ang.shape[:-1])
    comps = [np.broadcast_to(v[..., a], shape) for a in range(3)]
    for k, axis in reversed(list(enumerate(_order_indices(order)))):
        angle = ang[..., k]
        c, s = np.cos(angle), np.sin(angle)
        i, j = (axis + 1) % 3, (axis + 2) % 3
        comps[i], comps[j] = c * comps[i] - s * comps[j], s * comps[i] + c * comps[j]
    return np.stack(np.broadcast_arrays(*comps), axis=-1)


def euler_matrices(order: str, angles_deg: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) for Euler channels in ``order`` (R = R_A · R_B · R_C), degrees."""
    ang = np.asarray(angles_deg, dtype=np.float64)
    eye = np.broadcast_to(np.eye(3), (*ang.shape[:-1], 3, 3))
    # Columns of R are R · e_k; rotate the three basis vectors at once.
    cols = apply_euler(order, ang[..., None, :], np.swapaxes(eye, -1, -2))
    return np.swapaxes(cols, -1, -2)


def sign_continuous(axes: np.ndarray) -> tuple[np.ndarray, int]:
    """Flip axes (F, 3) so that consecutive ones never point apart (n · n_prev ≥ 0).

    The measured coil axis is a line; devices may report either sign between
    samples (docs/formats.md, *Coil axes and head correction*).  Returns the flipped copy and the number of flips.
    """
    n = np.asarray(axes, dtype=np.float64)
    if n.shape[0] < 2:
        return n.copy(), 0
    dots = np.einsum("ij,ij->i", n[1:], n[:-1])
    flip = dots < 0
    sign = np.concatenate(([1.0], np.cumprod(np.where(flip, -1.0, 1.0))))
    return n * sign[:, None], int(flip.sum())


def choose_pole(axes: np.ndarray) -> int:
    """BVH axis (0/1/2) that the directions ``axes`` (F, 3) stay farthest from (minimax |n·p|).

    Ties (and empty input) prefer Z, then X, then Y, so that a coil without
    data gets the closed form above (rest axis +X, channels Z Y X).
    """
    n = np.asarray(axes, dtype=np.float64).reshape(-1, 3)
    if n.shape[0] == 0:
        return 2
    worst = np.abs(n).max(axis=0)
    best = 2
    for p in (0, 1):
        if worst[p] < worst[best] - 1e-12:
            best = p
    return best


def axis_to_euler(axes: np.ndarray, pole: int) -> np.ndarray:
    """Euler angles (F, 3) in degrees, channel order :func:`pole_channels`, with R · a = n.

    φ is unwrapped across frames so that consecutive values differ by less
    than 180°; θ lies in [−90°, 90°] and the third (twist) channel is 0.
    """
    n = np.asarray(axes, dtype=np.float64)
    a, q = (pole + 1) % 3, (pole + 2) % 3
    phi = np.degrees(np.arctan2(n[:, q], n[:, a]))
    theta = np.degrees(np.arctan2(n[:, pole], np.hypot(n[:, a], n[:, q])))
    if phi.size > 1:
        phi = np.unwrap(phi, period=360.0)
    out = np.zeros((n.shape[0], 3))
    out[:, 0] = phi
    out[:, 1] = -theta
    return out
