"""Exact TRS factors of sheared bone poses, for glTF (pure numpy).

glTF nodes hold translation, rotation and scale only, but a child node inherits
its parent's non-uniform scale, so an affine pose ``A`` with shear is held
exactly by two nodes: ``A = T(t)·R(U)·S(Σ) · R(Vᵀ)`` from the SVD of its 3×3
part.  The SVD is made continuous over time (axis order, signs and, where two
singular values agree, the in-plane angle follow the previous frame), so the
keys interpolate smoothly.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from ...ema_bvh.errors import SettingsError

__all__ = ["DEGENERATE", "continuous_quaternions", "matrix_to_quaternion", "split_shear"]

#: Relative singular-value gap under which two axes count as equal (their split is then chosen freely).
DEGENERATE = 1e-9
_PERMS = list(itertools.permutations(range(3)))


def matrix_to_quaternion(r: np.ndarray) -> np.ndarray:
    """Unit quaternions (w, x, y, z) of rotation matrices ``(..., 3, 3)`` (Shepperd's method)."""
    m = np.asarray(r, dtype=np.float64)
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cand = np.stack([
        np.stack([1 + tr, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1),
        np.stack([m[..., 2, 1] - m[..., 1, 2], 1 + 2 * m[..., 0, 0] - tr, m[..., 0, 1] + m[..., 1, 0],
                  m[..., 0, 2] + m[..., 2, 0]], -1),
        np.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], 1 + 2 * m[..., 1, 1] - tr,
                  m[..., 1, 2] + m[..., 2, 1]], -1),
        np.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1],
                  1 + 2 * m[..., 2, 2] - tr], -1),
    ], -2)  # (..., 4, 4): row k is 4·q·q_k, best conditioned where q_k is largest
    best = np.argmax(np.stack([1 + tr, 1 + 2 * m[..., 0, 0] - tr, 1 + 2 * m[..., 1, 1] - tr,
                               1 + 2 * m[..., 2, 2] - tr], -1), axis=-1)  # 4w², 4x², 4y², 4z²
    q = np.take_along_axis(cand, best[..., None, None], axis=-2)[..., 0, :]
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def continuous_quaternions(q: np.ndarray) -> np.ndarray:
    """Flip signs along the first axis so consecutive quaternions have a non-negative dot product."""
    out = np.array(q, dtype=np.float64)
    for f in range(1, out.shape[0]):
        flip = np.einsum("...i,...i->...", out[f], out[f - 1]) < 0
        out[f][flip] *= -1.0
    return out


def _align(u: np.ndarray, s: np.ndarray, v: np.ndarray, prev: np.ndarray) -> tuple[np.ndarray, ...]:
    """Reorder, re-sign and (in degenerate planes) rotate one SVD so ``v`` stays close to ``prev``.

    Every step keeps ``u·diag(s)·vᵀ`` unchanged (the in-plane rotation only where
    two singular values agree to :data:`DEGENERATE`; ``v = prev`` where all three
    do), so the split stays exact.
    """
    perm = max(_PERMS, key=lambda p: sum(abs(prev[:, k] @ v[:, p[k]]) for k in range(3)))
    u, s, v = u[:, perm], s[list(perm)], v[:, perm]
    sign = np.where(np.einsum("ik,ik->k", prev, v) < 0, -1.0, 1.0)
    u, v = u * sign, v * sign
    if np.linalg.det(v) < 0:  # one flip too many: undo it on the least determined axis
        k = int(np.argmin(np.abs(np.einsum("ik,ik->k", prev, v))))
        u[:, k], v[:, k] = -u[:, k], -v[:, k]
    scale = max(float(s.max()), 1e-12)
    if float(s.max() - s.min()) <= DEGENERATE * scale:  # all three agree: every turn of v is free
        return u @ (v.T @ prev), s, prev.copy()  # (pairwise turns below would leave v off prev)
    for i, j in ((0, 1), (0, 2), (1, 2)):
        if abs(s[i] - s[j]) <= DEGENERATE * scale:
            m2 = v[:, [i, j]].T @ prev[:, [i, j]]
            theta = math.atan2(m2[0, 1] - m2[1, 0], m2[0, 0] + m2[1, 1])
            c, sn = math.cos(theta), math.sin(theta)
            rot = np.array([[c, -sn], [sn, c]])
            v[:, [i, j]] = v[:, [i, j]] @ rot
            u[:, [i, j]] = u[:, [i, j]] @ rot
    return u, s, v


def split_shear(a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Split affine matrices ``(F, B, 4, 4)`` into ``T·U·Σ`` and ``Vᵀ``, continuous along F.

    Returns ``(location (F, B, 3), parent quaternion (F, B, 4), scale (F, B, 3),
    child quaternion (F, B, 4))`` with ``a = T(loc)·R(q_parent)·S(scale)·R(q_child)``;
    U and V are proper rotations chosen to change as little as possible from
    frame to frame (frame 0 from the identity), quaternions sign-continuous.
    """
    a = np.asarray(a, dtype=np.float64)
    lin = a[..., :3, :3]
    if (np.linalg.det(lin) <= 0).any():
        raise SettingsError("a bone pose is mirrored or flat (determinant <= 0): it cannot be split into TRS")
    u_all, s_all, vt_all = np.linalg.svd(lin)
    v_all = np.swapaxes(vt_all, -1, -2)
    n_frames, n_bones = lin.shape[:2]
    prev = np.broadcast_to(np.eye(3), (n_bones, 3, 3)).copy()
    for f in range(n_frames):
        for b in range(n_bones):
            u, s, v = _align(u_all[f, b].copy(), s_all[f, b].copy(), v_all[f, b].copy(), prev[b])
            u_all[f, b], s_all[f, b], v_all[f, b] = u, s, v
            prev[b] = v
    q_parent = continuous_quaternions(matrix_to_quaternion(u_all))
    q_child = continuous_quaternions(matrix_to_quaternion(np.swapaxes(v_all, -1, -2)))
    return a[..., :3, 3].copy(), q_parent, s_all, q_child
