"""Batched Levenberg–Marquardt and a coarse global search for the AG500 pose (5 unknowns, 6 amplitudes).

Every function works on N independent samples at once: flat arrays ``amps``
(N, 6), scale factors ``k`` (N, 6) (see :func:`~.ag500_model.scale_factors`),
positions (N, 3) in Autokal mm and unit axes (N, 3).  The axis is updated on
the sphere, ``o ← normalise(o + a·ê_φ + b·ê_θ)`` with the unit spherical tangent
vectors of the current axis, so the step is the (φ, θ) step of TAPADM's
parametrisation (per radian, ê_φ rescaled by 1/cos θ) without its singularity at
the poles.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .ag500_model import TRANSMITTER_AXES, TRANSMITTER_POSITIONS_MM, model_terms

__all__ = ["Fit", "global_search", "levenberg_marquardt", "search_grid"]

_LAMBDA0, _LAMBDA_MAX = 1e-3, 1e10
_FTOL = 1e-9  # relative cost change below which a noisy fit counts as converged


@dataclasses.dataclass
class Fit:
    """Result of a batched fit: per-sample pose, cost (resnorm = Σ residual²), iterations, success."""

    positions: np.ndarray  # (N, 3) mm, Autokal
    axes: np.ndarray  # (N, 3) unit
    cost: np.ndarray  # (N,) sum of squared amplitude residuals
    iterations: np.ndarray  # (N,) int
    converged: np.ndarray  # (N,) bool: step below tol before max_iter, finite


def _tangents(o: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal tangent vectors ê_φ, ê_θ (3, N) of unit axes ``o`` (3, N); defined at the poles too."""
    ct = np.hypot(o[0], o[1])
    u = np.empty_like(o)
    v = np.empty_like(o)
    pole = ct < 1e-12
    if pole.any():  # exactly vertical: any φ will do
        o = o.copy()
        o[0, pole], ct[pole] = 1e-12, 1e-12
    u[0] = -o[1] / ct
    u[1] = o[0] / ct
    u[2] = 0.0
    np.multiply(u[1], -o[2], out=v[0])
    np.multiply(u[0], o[2], out=v[1])
    v[2] = ct
    return u, v


def _evaluate(a, k, p, o):
    """Residuals (6, N), cost (N,), Jacobian (5, 6, N) in (x, y, z, tangent a, tangent b), tangents (3, N)."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        model, jp, jo = model_terms(p, o, k, jacobian=True)
        u, v = _tangents(o)
        r = a - model
        cost = np.einsum("kn,kn->n", r, r)
        jac = np.empty((5, *r.shape))
        jac[:3] = jp
        np.einsum("akn,an->kn", jo, u, out=jac[3])
        np.einsum("akn,an->kn", jo, v, out=jac[4])
    cost[~np.isfinite(cost)] = np.inf
    return r, cost, jac, u, v


def _solve5(h: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Solve the stacked symmetric positive definite systems ``h`` (5, 5, N) x = ``g`` (5, N).

    Gaussian elimination written over the short axes so that each step runs over
    all N samples (np.linalg.solve on (N, 5, 5) is several times slower for
    large N, faster for a handful).  Singular systems give non-finite x.
    """
    n_sys = h.shape[-1]
    if n_sys < 64:
        return np.linalg.solve(h.transpose(2, 0, 1), g.T[..., None])[..., 0].T
    h, g = h.copy(), g.copy()
    for i in range(4):
        f = h[i + 1:, i] / h[i, i]
        h[i + 1:, i + 1:] -= f[:, None] * h[i, i + 1:][None]
        g[i + 1:] -= f * g[i]
    x = np.empty_like(g)
    x[4] = g[4] / h[4, 4]
    for i in range(3, -1, -1):
        x[i] = (g[i] - np.einsum("kn,kn->n", h[i, i + 1:], x[i + 1:])) / h[i, i]
    return x


def _damped_step(jac: np.ndarray, r: np.ndarray, lam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Levenberg–Marquardt step of every sample (5, N) with damping λ · diag(JᵀJ), whether it is finite
    (a non-finite one is zeroed), and the cost drop the linear model predicts for it."""
    h = np.einsum("akn,bkn->abn", jac, jac)
    g = np.einsum("akn,kn->an", jac, r)
    with np.errstate(all="ignore"):
        damp = lam * np.maximum(h.reshape(25, -1)[::6], 1e-30)  # λ · diag(JᵀJ)
        h.reshape(25, -1)[::6] += damp
        step = _solve5(h, g)
        ok = np.isfinite(step).all(axis=0)
        if not ok.all():
            step[:, ~ok] = 0.0
        predicted = np.einsum("an,an->n", step, g + damp * step)  # cost drop of the linear model
    return step, ok, predicted


def levenberg_marquardt(
    amps: np.ndarray,
    k: np.ndarray,
    p0: np.ndarray,
    o0: np.ndarray,
    *,
    max_iter: int = 100,
    tol: float = 1e-3,
) -> Fit:
    """Minimise Σ (amps − model)² for every sample (N, 6) from its start pose; λ adapted per sample.

    Converged: an undamped (Gauss-Newton) step moved the position by less than
    ``tol`` mm and the axis by less than ``tol`` degrees; with Gauss-Newton's
    quadratic convergence the pose is then far closer than ``tol`` to the
    minimum.  λ (relative to diag JᵀJ) drops to 0 while the linear model
    predicts the cost reduction well (gain ratio > 0.75) and grows ×10 when it
    predicts badly (< 0.25) or the step is rejected.  Samples leave the working
    set as they finish.
    """
    n = len(amps)
    out = Fit(np.array(p0, dtype=np.float64, copy=True).reshape(n, 3),
              np.array(o0, dtype=np.float64, copy=True).reshape(n, 3),
              np.full(n, np.inf), np.zeros(n, dtype=np.int64), np.zeros(n, dtype=bool))
    if n == 0:
        return out
    idx = np.arange(n)
    a = np.ascontiguousarray(np.asarray(amps, dtype=np.float64).T)
    kk = np.ascontiguousarray(np.broadcast_to(k, (n, 6)).T)
    p, o = np.ascontiguousarray(out.positions.T), np.ascontiguousarray(out.axes.T)
    o = o / np.linalg.norm(o, axis=0)
    r, cost, jac, u, v = _evaluate(a, kk, p, o)
    lam = np.full(n, _LAMBDA0)
    tol_rad = np.radians(tol)
    for it in range(1, max_iter + 1):
        step, ok, predicted = _damped_step(jac, r, lam)
        with np.errstate(all="ignore"):
            p_new = p + step[:3]
            o_new = o + step[3] * u + step[4] * v
            o_new /= np.sqrt(np.einsum("an,an->n", o_new, o_new))
        r_new, cost_new, jac_new, u_new, v_new = _evaluate(a, kk, p_new, o_new)
        better = (cost_new < cost) & ok
        with np.errstate(all="ignore"):
            gain = (cost - cost_new) / predicted
        small = (np.abs(step[:3]).max(axis=0) < tol) & (np.abs(step[3:]).max(axis=0) < tol_rad) & ok
        # a small step means convergence only when it was the undamped Gauss-Newton step; in a flat
        # valley of a non-zero residual (noise) stop when neither the model nor the data promise a gain
        flat = ok & (predicted <= _FTOL * cost) & (np.abs(cost - cost_new) <= _FTOL * cost)
        done = (small & (lam == 0.0)) | (better & (cost_new == 0.0)) | flat
        if better.all():
            p, o, r, cost, jac, u, v = p_new, o_new, r_new, cost_new, jac_new, u_new, v_new
        elif better.any():
            for old, new in ((p, p_new), (o, o_new), (r, r_new), (u, u_new), (v, v_new)):
                old[:, better] = new[:, better]
            cost[better] = cost_new[better]
            jac[..., better] = jac_new[..., better]
        # gain ratio rule: a good linear model (> 0.75) → Gauss-Newton; a poor one (< 0.25, also for an
        # accepted step: oscillation in a curved valley) → damp ten times more
        lam = np.where(better & (gain > 0.75), 0.0,
                       np.where(better & (gain >= 0.25), lam, np.maximum(lam * 10.0, _LAMBDA0)))
        finished = done | (lam > _LAMBDA_MAX) | ~np.isfinite(cost)
        if it == max_iter:
            finished[:] = True
        if finished.any():
            sel = idx[finished]
            out.positions[sel], out.axes[sel], out.cost[sel] = p[:, finished].T, o[:, finished].T, cost[finished]
            out.iterations[sel] = it
            out.converged[sel] = done[finished] & np.isfinite(cost[finished])
            keep = ~finished
            if not keep.any():
                break
            idx, cost, lam = idx[keep], cost[keep], lam[keep]
            a, kk, p, o, r, u, v = (x[:, keep] for x in (a, kk, p, o, r, u, v))
            jac = jac[..., keep]
    return out


def search_grid(radius_mm: float = 180.0, step_mm: float = 30.0) -> np.ndarray:
    """Candidate positions (G, 3) mm: a cubic grid of spacing ``step_mm`` inside a ball around the origin."""
    ticks = np.arange(-radius_mm, radius_mm + 1e-9, step_mm)
    ticks -= ticks.mean()
    g = np.stack(np.meshgrid(ticks, ticks, ticks, indexing="ij"), axis=-1).reshape(-1, 3)
    return g[np.linalg.norm(g, axis=1) <= radius_mm]


_GRID_CACHE: dict[tuple[float, float], tuple] = {}


def _grid_tables(radius_mm: float, step_mm: float):
    """Grid (G, 3) with the per-candidate matrices of the linear axis fit, flattened for BLAS.

    For a fixed position the amplitudes divided by k are ``F o`` with the
    unscaled dipole fields ``F`` (6, 3); ``pinv`` (6, 3G) gives the least-squares
    axis and ``ftf`` (6 unique entries of FᵀF, each (G,)) the model norm.
    """
    key = (float(radius_mm), float(step_mm))
    if key not in _GRID_CACHE:
        grid = search_grid(radius_mm, step_mm)
        d = grid[:, None, :] - TRANSMITTER_POSITIONS_MM[None]
        r2 = np.sum(d * d, axis=-1, keepdims=True)
        md = np.sum(d * TRANSMITTER_AXES[None], axis=-1, keepdims=True)
        fields = (3.0 * md * d / r2 - TRANSMITTER_AXES[None]) / (r2 * np.sqrt(r2))  # (G, 6, 3)
        pinv = np.linalg.pinv(fields)  # (G, 3, 6)
        ftf = np.einsum("gij,gik->gjk", fields, fields)
        _GRID_CACHE[key] = (
            grid,
            np.ascontiguousarray(pinv.transpose(2, 0, 1).reshape(6, -1)),
            np.ascontiguousarray(fields.transpose(1, 0, 2).reshape(6, -1)),
            [ftf[:, j, l] for j, l in ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))],
        )
    return _GRID_CACHE[key]


def global_search(
    amps: np.ndarray,
    k: np.ndarray,
    *,
    n_starts: int = 8,
    radius_mm: float = 180.0,
    step_mm: float = 30.0,
    max_iter: int = 100,
    tol: float = 1e-3,
    block: int = 512,
) -> Fit:
    """Cold start: score every grid position with its best axis, then LM from the ``n_starts`` best.

    The model is linear in the axis, so for a candidate position the axis is the
    least-squares solution ``F⁺ (amps / k)`` scaled to unit length, and the
    candidates are ranked by the residual of that pose (in units of amps / k).
    The lowest-cost converged LM result wins.
    """
    n = len(amps)
    k = np.broadcast_to(k, (n, 6))
    grid, pinv, fields, (f00, f11, f22, f01, f02, f12) = _grid_tables(radius_mm, step_mm)
    n_grid = len(grid)
    n_starts = max(1, min(n_starts, n_grid))
    starts_p = np.empty((n, n_starts, 3))
    starts_o = np.empty((n, n_starts, 3))
    with np.errstate(all="ignore"):
        b_all = amps / k
        for lo in range(0, n, block):
            b = b_all[lo:lo + block]
            o = (b @ pinv).reshape(len(b), n_grid, 3)
            o /= np.linalg.norm(o, axis=-1, keepdims=True)
            q = (b @ fields).reshape(len(b), n_grid, 3)  # Fᵀ b
            x, y, z = o[..., 0], o[..., 1], o[..., 2]
            quad = f00 * x * x + f11 * y * y + f22 * z * z + 2.0 * (f01 * x * y + f02 * x * z + f12 * y * z)
            cost = quad - 2.0 * (q[..., 0] * x + q[..., 1] * y + q[..., 2] * z)  # ‖b − F o‖² − ‖b‖²
            cost[~np.isfinite(cost)] = np.inf
            best = np.argpartition(cost, n_starts - 1, axis=1)[:, :n_starts]
            starts_p[lo:lo + block] = grid[best]
            starts_o[lo:lo + block] = np.take_along_axis(o, best[..., None], axis=1)
    starts_o[~np.isfinite(starts_o).all(axis=-1)] = (1.0, 0.0, 0.0)
    fit = levenberg_marquardt(np.repeat(amps, n_starts, axis=0), np.repeat(k, n_starts, axis=0),
                              starts_p.reshape(-1, 3), starts_o.reshape(-1, 3), max_iter=max_iter, tol=tol)
    score = (fit.cost + np.where(fit.converged, 0.0, 1e6)).reshape(n, n_starts)  # converged first
    pick = np.arange(n) * n_starts + np.argmin(score, axis=1)
    return Fit(fit.positions[pick], fit.axes[pick], fit.cost[pick], fit.iterations[pick], fit.converged[pick])
