"""Clamped NURBS as Blender evaluates them: knots, basis, sampling, interpolating control points (numpy only)."""

from __future__ import annotations

import numpy as np

from ...ema_bvh.errors import SettingsError

__all__ = ["blender_sample_count", "clamped_order", "eval_nurbs", "greville_parameters", "interpolation_matrix",
           "nurbs_basis", "nurbs_knots"]


def clamped_order(n_points: int, order: int) -> int:
    """The order Blender uses for ``n_points`` control points (at most their count); SettingsError below 2."""
    if n_points < 2:
        raise SettingsError(f"a NURBS curve needs at least 2 control points, got {n_points}")
    if order < 2:
        raise SettingsError(f"NURBS order must be >= 2, got {order}")
    return min(int(order), int(n_points))  # Blender clamps order_u to the point count


def nurbs_knots(n_points: int, order: int = 4) -> np.ndarray:
    """Uniform clamped knot vector of Blender's NURBS with ``use_endpoint_u=True``.

    ``order`` zeros, then 1 … n−order, then ``order`` copies of n−order+1 (length n+order).
    """
    k = clamped_order(n_points, order)
    spans = n_points - k + 1
    return np.concatenate([np.zeros(k), np.arange(1, spans, dtype=float), np.full(k, float(spans))])


def nurbs_basis(n_points: int, order: int, u: np.ndarray) -> np.ndarray:
    """B-spline basis ``(len(u), n_points)`` at parameters ``u`` in ``[0, n−order+1]`` (Cox–de Boor)."""
    k = clamped_order(n_points, order)
    t = nurbs_knots(n_points, k)
    u = np.clip(np.asarray(u, dtype=float), t[0], t[-1])
    # degree 0: the half-open span t_i <= u < t_{i+1}; the curve end belongs to the last real span
    span = np.clip(np.searchsorted(t, u, side="right") - 1, k - 1, n_points - 1)
    n_basis = len(t) - 1
    basis = np.zeros((len(u), n_basis))
    basis[np.arange(len(u)), span] = 1.0
    for d in range(1, k):
        nxt = np.zeros((len(u), n_basis - d))
        for i in range(n_basis - d):
            left_den, right_den = t[i + d] - t[i], t[i + d + 1] - t[i + 1]
            if left_den > 0:
                nxt[:, i] += (u - t[i]) / left_den * basis[:, i]
            if right_den > 0:
                nxt[:, i] += (t[i + d + 1] - u) / right_den * basis[:, i + 1]
        basis = nxt
    return basis


def blender_sample_count(n_points: int, order: int = 4, resolution_u: int = 12) -> int:
    """Vertices of Blender's tessellated open NURBS curve: ``resolution × (n − order + 1) + 1``."""
    k = clamped_order(n_points, order)
    return int(resolution_u) * (n_points - k + 1) + 1


def eval_nurbs(points: np.ndarray, order: int = 4, n_samples: int | None = None,
               resolution_u: int | None = None) -> np.ndarray:
    """Points ``(n_samples, 3)`` of the clamped uniform NURBS (weights 1) over ``points (N, 3)``.

    Samples are evenly spaced in the curve parameter from start to end inclusive,
    as Blender tessellates; give ``resolution_u`` to get exactly Blender's samples
    (``blender_sample_count`` of them), otherwise ``n_samples`` (default 200).
    """
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] not in (3, 4):
        raise SettingsError(f"points must have shape (N, 3), got {pts.shape}")
    pts = pts[:, :3]
    k = clamped_order(len(pts), order)
    if resolution_u is not None:
        n_samples = blender_sample_count(len(pts), k, resolution_u)
    n_samples = 200 if n_samples is None else int(n_samples)
    if n_samples < 2:
        raise SettingsError(f"n_samples must be >= 2, got {n_samples}")
    u = np.linspace(0.0, float(len(pts) - k + 1), n_samples)
    return nurbs_basis(len(pts), k, u) @ pts


def greville_parameters(n_points: int, order: int = 4) -> np.ndarray:
    """Greville abscissae (knot averages): where control point i has most influence."""
    k = clamped_order(n_points, order)
    t = nurbs_knots(n_points, k)
    return np.array([t[i + 1 : i + k].mean() for i in range(n_points)])


def interpolation_matrix(n_points: int, order: int = 4) -> np.ndarray:
    """``M (N, N)`` such that the NURBS over ``M @ Q`` passes through ``Q`` at the Greville parameters.

    Rows sum to 1 (affine), so the map commutes with translations.  The first and
    last rows are unit vectors (the clamped ends interpolate their control points).
    """
    k = clamped_order(n_points, order)
    collocation = nurbs_basis(n_points, k, greville_parameters(n_points, k))
    return np.linalg.inv(collocation)
