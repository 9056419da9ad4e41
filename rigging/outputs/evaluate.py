"""How well the animated mesh follows the coils (the source paper's section 3.4), on plain arrays.

For each coil, the mesh vertex nearest to it at the bind frame is followed
through the animation and compared with the measured coil trajectory:

* ``r``: Pearson correlation per axis (x, y, z) over the valid frames; an axis
  on which either trajectory is constant (std < 1e-6 mm, e.g. x of midsagittal
  data) has no correlation: ``None`` (JSON ``null``), left out of ``mean_r``;
* ``offset_mm``: the **mean distance** between coil and vertex, mean of
  ``|vertex - coil|`` over the valid frames;
* ``rmse_mm``: what is left once the constant part is removed,
  ``sqrt(mean |d - mean d|^2)`` with ``d = vertex - coil`` (0 for a rigid shift).

``mean_r`` is the mean of all defined per-axis r values, ``mean_offset_mm`` the
mean of the coil offsets; both over every evaluated role except ``"jaw"``
(unless the jaw is all there is), as the paper reports the tongue.  No bpy here:
the Blender side samples the trajectories and calls :func:`evaluate_tracking`.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ...ema_bvh.atomic import atomic_write
from ...ema_bvh.errors import MissingPackageError, SettingsError
from ..geometry.roles import ALL_TONGUE_ROLES

__all__ = ["STD_MIN_MM", "evaluate_leave_out", "evaluate_tracking", "leave_out_neighbours", "leave_out_predictions",
           "nearest_vertices", "pearson_axes", "plot_tracking", "prediction_metrics", "write_json"]

#: Below this standard deviation (mm) an axis is treated as constant: no correlation defined.
STD_MIN_MM = 1e-6
_PRED_COLOURS = ("tab:red", "tab:green", "tab:purple", "tab:gray")
_AXIS_NAMES = ("x: lateral (left +)", "y: front–back (back +)", "z: vertical (up +)")
_ROLE_ORDER = (*ALL_TONGUE_ROLES, "jaw", "lower_lip", "upper_lip", "upper_incisor")
_ROLE_TITLES = {"tongue_tip": "tongue tip (T1)", "tongue_blade": "tongue blade (T2)",
                "tongue_dorsum": "tongue dorsum (T3)", "tongue_4": "tongue T4", "tongue_5": "tongue T5",
                "tongue_6": "tongue T6", "jaw": "jaw (lower incisor)"}


def _traj(name: str, role: str, a: Any) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise SettingsError(f"{name}[{role!r}] must have shape (F, 3), got {arr.shape}")
    return arr


def pearson_axes(a: np.ndarray, b: np.ndarray) -> list[float | None]:
    """Per-axis Pearson r of two ``(F, 3)`` trajectories; None where either std < :data:`STD_MIN_MM` or F < 2."""
    out: list[float | None] = []
    for k in range(3):
        x, y = a[:, k], b[:, k]
        if x.shape[0] < 2:
            out.append(None)
            continue
        dx, dy = x - x.mean(), y - y.mean()
        sx, sy = math.sqrt(float(dx @ dx) / x.shape[0]), math.sqrt(float(dy @ dy) / y.shape[0])
        if sx < STD_MIN_MM or sy < STD_MIN_MM:
            out.append(None)
            continue
        out.append(float(np.clip((dx @ dy) / (x.shape[0] * sx * sy), -1.0, 1.0)))
    return out


def _coil_metrics(coil: np.ndarray, vert: np.ndarray, mask: np.ndarray) -> tuple[dict[str, Any], int]:
    used = mask & np.isfinite(coil).all(axis=1) & np.isfinite(vert).all(axis=1)
    c, v = coil[used], vert[used]
    if c.shape[0] == 0:
        return {"r": [None, None, None], "offset_mm": None, "rmse_mm": None}, 0
    d = v - c
    resid = d - d.mean(axis=0)
    return {
        "r": pearson_axes(c, v),
        "offset_mm": float(np.linalg.norm(d, axis=1).mean()),
        "rmse_mm": float(math.sqrt(float((resid * resid).sum(axis=1).mean()))),
    }, int(c.shape[0])


def evaluate_tracking(
    coil_traj: Mapping[str, Any],
    vertex_traj: Mapping[str, Any],
    vertex_index: Mapping[str, int],
    valid: Mapping[str, Any] | None = None,
    jaw: Sequence[Any] | None = None,
) -> dict[str, Any]:
    """Correlation, mean distance and residual RMSE of each coil vs its followed vertex (mm, frames).

    ``coil_traj``/``vertex_traj`` map a role to ``(F, 3)`` positions in mm on the
    same frames; ``vertex_index`` gives the followed vertex; ``valid`` optional
    ``(F,)`` masks (frames with a non-finite value are always left out).  ``jaw``
    is an optional ``(coil (F, 3), mandible vertex (F, 3), vertex index[, valid (F,)])``
    evaluated as role ``"jaw"`` (it replaces a ``"jaw"`` entry of the mappings).  Returns the JSON-ready dict
    ``{"mean_r", "mean_offset_mm", "coils": {role: {"vertex", "r", "offset_mm", "rmse_mm"}}}``
    plus ``frames`` (F), ``valid_frames`` per role and ``mean_roles``.
    """
    items: list[tuple[str, np.ndarray, np.ndarray, int, Any]] = []
    for role, c in coil_traj.items():
        if role not in vertex_traj or role not in vertex_index:
            raise SettingsError(f"role {role!r} has a coil trajectory but no vertex trajectory/index")
        items.append((role, _traj("coil_traj", role, c), _traj("vertex_traj", role, vertex_traj[role]),
                      int(vertex_index[role]), None if valid is None else valid.get(role)))
    if jaw is not None:
        if not 3 <= len(jaw) <= 4:
            raise SettingsError("jaw must be (coil (F, 3), vertex (F, 3), vertex index[, valid (F,)])")
        items = [it for it in items if it[0] != "jaw"]
        items.append(("jaw", _traj("jaw", "coil", jaw[0]), _traj("jaw", "vertex", jaw[1]), int(jaw[2]),
                      jaw[3] if len(jaw) == 4 else None))
    coils: dict[str, Any] = {}
    counts: dict[str, int] = {}
    n_frames = 0
    for role, c, v, index, m in items:
        if c.shape != v.shape:
            raise SettingsError(f"{role!r}: coil {c.shape} and vertex {v.shape} trajectories differ in shape")
        mask = np.ones(c.shape[0], dtype=bool) if m is None else np.asarray(m, dtype=bool).reshape(-1)
        if mask.shape[0] != c.shape[0]:
            raise SettingsError(f"{role!r}: valid has {mask.shape[0]} frames, trajectories {c.shape[0]}")
        metrics, counts[role] = _coil_metrics(c, v, mask)
        coils[role] = {"vertex": index, **metrics}
        n_frames = max(n_frames, c.shape[0])
    mean_roles = [r for r in coils if r != "jaw"] or list(coils)
    rs = [x for r in mean_roles for x in coils[r]["r"] if x is not None]
    offsets = [coils[r]["offset_mm"] for r in mean_roles if coils[r]["offset_mm"] is not None]
    return {
        "mean_r": float(np.mean(rs)) if rs else None,
        "mean_offset_mm": float(np.mean(offsets)) if offsets else None,
        "coils": coils,
        "frames": n_frames,
        "valid_frames": counts,
        "mean_roles": mean_roles,
    }


# ----------------------------------------------------------------------------- leave one coil out
def leave_out_neighbours(tongue_roles: Sequence[str], role: str) -> tuple[str, str]:
    """The two coils a left-out tongue coil is interpolated between (tip → back order).

    An inner coil: its front and back neighbours.  An end coil (tip or back): the
    two nearest coils, so the "interpolation" extrapolates along their line.
    """
    order = list(tongue_roles)
    if role not in order:
        raise SettingsError(f"{role!r} is not one of the tongue roles {order}")
    others = [r for r in order if r != role]
    if len(others) < 2:
        raise SettingsError(f"leaving {role} out needs two other tongue coils, got {others}")
    k = order.index(role)
    if 0 < k < len(order) - 1:
        return order[k - 1], order[k + 1]
    return (others[0], others[1]) if k == 0 else (others[-2], others[-1])


def _fraction(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Projection of ``p`` on the line a → b as a fraction of |b − a| (per row)."""
    ab = b - a
    den = np.einsum("...i,...i->...", ab, ab)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.einsum("...i,...i->...", p - a, ab) / den


def leave_out_predictions(coil: np.ndarray, a: np.ndarray, b: np.ndarray, mask: np.ndarray,
                          coil_bind: np.ndarray, a_bind: np.ndarray, b_bind: np.ndarray) -> dict[str, np.ndarray]:
    """The three baselines' predictions ``(F, 3)`` of a left-out coil from its neighbours ``a``, ``b`` (mm).

    * ``interpolation``: the point at the bind-frame fraction f₀ of the segment a → b,
      plus the bind-frame offset (coil − that point), so it is exact at the bind frame;
    * ``interpolation_median``: the same with f and the offset taken as medians over the
      valid frames (the best fixed fraction and offset, fitted on the whole recording);
    * ``mean_position``: the coil held at its mean over the valid frames.
    """
    f0 = float(_fraction(coil_bind, a_bind, b_bind))
    o0 = coil_bind - (a_bind + f0 * (b_bind - a_bind))
    out = {"interpolation": a + f0 * (b - a) + o0}
    f = _fraction(coil[mask], a[mask], b[mask])
    fm = float(np.nanmedian(f)) if mask.any() else f0
    om = np.nanmedian(coil[mask] - (a[mask] + fm * (b[mask] - a[mask])), axis=0) if mask.any() else o0
    out["interpolation_median"] = a + fm * (b - a) + om
    mean = coil[mask].mean(axis=0) if mask.any() else coil_bind
    out["mean_position"] = np.broadcast_to(mean, coil.shape).copy()
    return out


def prediction_metrics(coil: np.ndarray, predicted: np.ndarray, mask: np.ndarray) -> dict[str, Any]:
    """Distance from the predicted to the measured coil (mean, median, 95th percentile, mm) and per-axis r."""
    used = mask & np.isfinite(coil).all(axis=1) & np.isfinite(predicted).all(axis=1)
    if not used.any():
        return {"mean_mm": None, "median_mm": None, "p95_mm": None, "r": [None, None, None]}
    d = np.linalg.norm(predicted[used] - coil[used], axis=1)
    return {"mean_mm": float(d.mean()), "median_mm": float(np.median(d)), "p95_mm": float(np.percentile(d, 95)),
            "r": pearson_axes(coil[used], predicted[used])}


def evaluate_leave_out(role: str, coil: np.ndarray, vertex: np.ndarray, mask: np.ndarray, coil_bind: np.ndarray,
                       vertex_bind: np.ndarray, neighbours: tuple[str, str], a: np.ndarray, b: np.ndarray,
                       a_bind: np.ndarray, b_bind: np.ndarray) -> dict[str, Any]:
    """The ``"leave_out"`` entry: the rig's prediction of a coil it was not hooked to, beside the baselines.

    The rig predicts the coil by the tongue vertex nearest to it at the bind frame
    plus their bind-frame offset (``vertex + coil_bind − vertex_bind``), the same
    way the interpolation baseline adds its bind-frame offset.  All trajectories
    are ``(F, 3)`` mm on the same samples; ``mask`` the samples where the coil and
    both neighbours are valid.
    """
    coil, vertex, a, b = (np.asarray(x, dtype=np.float64) for x in (coil, vertex, a, b))
    m = np.asarray(mask, bool) & np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1) \
        & np.isfinite(coil).all(axis=1)
    rig = vertex + (np.asarray(coil_bind, float) - np.asarray(vertex_bind, float))
    preds = leave_out_predictions(coil, a, b, m, np.asarray(coil_bind, float), np.asarray(a_bind, float),
                                  np.asarray(b_bind, float))
    out: dict[str, Any] = {"role": role, "neighbours": list(neighbours), "samples": int(m.sum()),
                           "bind_offset_mm": float(np.linalg.norm(np.asarray(coil_bind) - np.asarray(vertex_bind))),
                           "rig": prediction_metrics(coil, rig, m)}
    for name, pred in preds.items():
        out[name] = prediction_metrics(coil, pred, m)
    base = out["interpolation"]["mean_mm"]
    out["rig_vs_interpolation"] = (out["rig"]["mean_mm"] / base) if base and out["rig"]["mean_mm"] is not None \
        else None
    return out


def nearest_vertices(vertices_bind: Any, coil_positions_bind: Mapping[str, Any]) -> dict[str, int]:
    """Index of the vertex nearest to each coil at the bind frame (both in the same space and unit)."""
    verts = np.asarray(vertices_bind, dtype=np.float64)
    if verts.ndim != 2 or verts.shape[1] != 3 or verts.shape[0] == 0:
        raise SettingsError(f"vertices_bind must have shape (V, 3) with V > 0, got {verts.shape}")
    out = {}
    for role, pos in coil_positions_bind.items():
        p = np.asarray(pos, dtype=np.float64).reshape(-1)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise SettingsError(f"bind position of {role!r} must be 3 finite numbers, got {pos!r}")
        d2 = ((verts - p) ** 2).sum(axis=1)
        out[role] = int(np.argmin(np.where(np.isfinite(d2), d2, np.inf)))
    return out


def _jsonable(x: Any) -> Any:
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, np.ndarray)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.integer, bool, np.bool_)):
        return x.item() if hasattr(x, "item") else x
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, os.PathLike):
        return os.fspath(x)
    return x


def write_json(result: Mapping[str, Any], path: str | os.PathLike) -> None:
    """Write an evaluation result as JSON (NaN → null), atomically."""
    text = json.dumps(_jsonable(result), indent=2, allow_nan=False)
    with atomic_write(path, "w") as fh:
        fh.write(text + "\n")


def _plot_roles(roles: Sequence[str]) -> list[str]:
    known = [r for r in _ROLE_ORDER if r in roles]
    return known + [r for r in roles if r not in known]


def plot_tracking(
    times: Any,
    coil_traj: Mapping[str, Any],
    vertex_traj: Mapping[str, Any],
    path: str | os.PathLike,
    title: str | None = None,
    *,
    valid: Mapping[str, Any] | None = None,
    roles: Sequence[str] | None = None,
    predictions: Mapping[str, Mapping[str, Any]] | None = None,
) -> None:
    """The paper's Figure 4 as a PNG: rows = coils, columns = x/y/z, measured (solid) vs animated (dashed).

    Each panel's title gives r over the valid frames.  ``predictions`` ``{role:
    {name: (F, 3)}}`` adds dotted lines to a role's row (a left-out coil's
    rig prediction and baselines); the legend names them.  Rendered with the Agg
    canvas directly (no pyplot, no global backend switch), so it works headless
    and inside Blender; written atomically.
    """
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as exc:  # not a dependency of the core package (nor bundled with Blender)
        raise MissingPackageError("plot_tracking needs matplotlib (pip install matplotlib)") from exc

    t = np.asarray(times, dtype=np.float64).reshape(-1)
    rows = _plot_roles(list(roles) if roles is not None else [r for r in coil_traj if r in vertex_traj])
    if not rows:
        raise SettingsError("nothing to plot: no role has both a coil and a vertex trajectory")
    fig = Figure(figsize=(10.0, max(3.0, 1.0 + 2.0 * len(rows))), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(rows), 3, squeeze=False, sharex=True)
    for i, role in enumerate(rows):
        c, v = _traj("coil_traj", role, coil_traj[role]), _traj("vertex_traj", role, vertex_traj[role])
        if c.shape != v.shape or c.shape[0] != t.shape[0]:
            raise SettingsError(f"{role!r}: times {t.shape}, coil {c.shape} and vertex {v.shape} do not match")
        mask = np.ones(t.shape[0], bool) if valid is None or role not in valid else \
            np.asarray(valid[role], bool).reshape(-1)
        used = mask & np.isfinite(c).all(axis=1) & np.isfinite(v).all(axis=1)
        r = pearson_axes(c[used], v[used])
        c_plot, v_plot = np.where(used[:, None], c, np.nan), np.where(used[:, None], v, np.nan)
        for k in range(3):
            ax = axes[i, k]
            ax.plot(t, c_plot[:, k], "-", color="tab:blue", lw=1.4, label="measured (coil)")
            ax.plot(t, v_plot[:, k], "--", color="tab:orange", lw=1.4, label="animated (vertex)")
            for j, (label, pred) in enumerate(((predictions or {}).get(role) or {}).items()):
                p_arr = np.where(used[:, None], np.asarray(pred, dtype=np.float64), np.nan)
                ax.plot(t, p_arr[:, k], ":", color=_PRED_COLOURS[j % len(_PRED_COLOURS)], lw=1.2,
                        label=f"{label} (left-out coil)")
            r_text = "r = n/a (constant)" if r[k] is None else f"r = {r[k]:.3f}"
            ax.set_title(f"{_ROLE_TITLES.get(role, role)} · {r_text}", fontsize=9)
            ax.grid(True, alpha=0.3)
            ax.tick_params(labelsize=8)
            if i == 0:
                ax.annotate(_AXIS_NAMES[k], (0.5, 1.22), xycoords="axes fraction", ha="center",
                            fontsize=10, fontweight="bold")
            if k == 0:
                ax.set_ylabel("position (mm)", fontsize=9)
            if i == len(rows) - 1:
                ax.set_xlabel("time (s)", fontsize=9)
    handles, labels = [], []
    for ax in axes[:, 0]:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    fig.legend(handles, labels, loc="outside lower center", ncol=min(len(labels), 3), fontsize=9, frameon=False)
    if title:
        fig.suptitle(title, fontsize=12)
    with atomic_write(path, "wb") as fh:
        fig.savefig(fh, format="png", dpi=100)
