"""Midsagittal palate contour from EMA: the upper hull of the tongue coils, or a palate trace sweep.

Without a palate trace, the tongue coils' positions over a whole recording
bound the palate from below: the upper convex hull of all valid tongue
samples, projected onto the midsagittal plane (y, z; x = the tongue coils'
median x), is the substitute contour (it touches the palate where the tongue
did and lies below it elsewhere).  A palate trace (one coil swept along the
palate) is used directly: the upper envelope of its trajectory (per ``bin_mm``
of y the median of the samples near the top, lightly smoothed).  Positions should be head-corrected
(canonical head frame, mm); contours run front → back (increasing y).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ...ema_bvh.atomic import atomic_write
from ...ema_bvh.errors import EmaFormatError, SettingsError
from ...ema_bvh.recording import Recording
from ..geometry.roles import ALL_TONGUE_ROLES, coil_medians, default_roles

__all__ = ["load_contour", "palate_contour", "resample_polyline", "save_contour", "upper_envelope", "upper_hull"]


def upper_hull(yz: np.ndarray) -> np.ndarray:
    """Vertices of the upper convex hull of 2-D points ``(N, 2)`` (y, z), ordered by increasing y."""
    p = np.unique(np.asarray(yz, dtype=float), axis=0)  # sorted by y, then z
    if len(p) <= 2:
        return p
    hull: list[np.ndarray] = []
    for q in p[::-1]:  # right to left, popping non-left turns: the upper chain
        while len(hull) >= 2:
            a, b = hull[-2], hull[-1]
            if (b[0] - a[0]) * (q[1] - a[1]) - (b[1] - a[1]) * (q[0] - a[0]) <= 0:
                hull.pop()
            else:
                break
        hull.append(q)
    out = np.array(hull[::-1])
    # equal y at the ends: keep only the highest point of that column
    if len(out) >= 2 and out[0, 0] == out[1, 0]:
        out = out[1:] if out[1, 1] >= out[0, 1] else np.delete(out, 1, axis=0)
    if len(out) >= 2 and out[-1, 0] == out[-2, 0]:
        out = out[:-1] if out[-2, 1] >= out[-1, 1] else np.delete(out, -2, axis=0)
    return out


def upper_envelope(yz: np.ndarray, bin_mm: float = 1.0, band_mm: float = 1.0, smooth_bins: int = 3) -> np.ndarray:
    """Upper envelope of a trace: per ``bin_mm`` bin of y, the median of the points within ``band_mm`` of the top.

    The band keeps the contact samples (sensor noise) and drops the probe lifting
    off; a moving median over ``smooth_bins`` bins then smooths z.  (y, z) by y.
    """
    p = np.asarray(yz, dtype=float)
    if len(p) == 0:
        return p.reshape(0, 2)
    b = np.floor((p[:, 0] - p[:, 0].min()) / float(bin_mm)).astype(np.int64)
    order = np.argsort(b, kind="stable")
    groups = np.split(order, np.flatnonzero(np.diff(b[order])) + 1)
    out = np.empty((len(groups), 2))
    for i, g in enumerate(groups):
        top = g[p[g, 1] >= p[g, 1].max() - float(band_mm)]
        out[i] = np.median(p[top], axis=0)
    k = int(smooth_bins)
    if k > 1 and len(out) > k:
        pad = np.pad(out[:, 1], k // 2, mode="edge")
        out[:, 1] = np.median(np.lib.stride_tricks.sliding_window_view(pad, k), axis=1)[: len(out)]
    return out[np.argsort(out[:, 0])]


def resample_polyline(points: np.ndarray, n_points: int) -> np.ndarray:
    """``n_points`` evenly spaced by arc length along an ordered polyline (ends kept)."""
    p = np.asarray(points, dtype=float)
    if len(p) < 2 or n_points < 2:
        return p.copy()
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))]
    t = np.linspace(0.0, s[-1], int(n_points))
    return np.column_stack([np.interp(t, s, p[:, k]) for k in range(p.shape[1])])


def _tongue_coils(rec: Recording, coils: Sequence[str] | Mapping[str, str] | None) -> list[str]:
    if coils is None:
        roles = default_roles(rec.coils, coil_medians(rec))
        return [roles[r] for r in ALL_TONGUE_ROLES if r in roles]
    names = [coils[r] for r in ALL_TONGUE_ROLES if r in coils] if isinstance(coils, Mapping) else list(coils)
    if not names:
        raise SettingsError("no tongue coils given")
    for c in names:
        if c not in rec.coils:
            raise SettingsError(f"coil {c!r} is not in the recording; coils are {', '.join(rec.coils)}")
    return names


def _samples(rec: Recording, names: Sequence[str]) -> np.ndarray:
    idx = [rec.index(c) for c in names]
    pos = rec.positions[:, idx]
    ok = rec.valid[:, idx] & np.all(np.isfinite(pos), axis=-1)
    return pos[ok]


def palate_contour(rec: Recording, coils: Sequence[str] | Mapping[str, str] | None = None, *,
                   plane: str = "midsagittal", n_points: int | None = None,
                   trace: Recording | str | None = None, x_mm: float | None = None,
                   bin_mm: float = 1.0) -> np.ndarray:
    """Ordered midsagittal palate contour ``(N, 3)`` mm, front → back (increasing y).

    ``coils``: the tongue coils (names, or a role map; default the tongue roles
    found by :func:`default_roles`).  ``trace``: a palate-trace Recording (all
    its coils) or the name of a trace coil in ``rec``: its upper envelope is
    used instead of the tongue hull.  ``x_mm``: lateral position of the
    contour plane (default the median x of the samples; 2-D data gives 0).
    ``n_points``: resample evenly by arc length (default: the hull vertices, or
    one point per ``bin_mm`` for a trace).  Raises ValueError with too few samples.
    """
    if plane != "midsagittal":
        raise SettingsError(f"plane must be 'midsagittal', got {plane!r}")
    if trace is None:
        pts = _samples(rec, _tongue_coils(rec, coils))
    elif isinstance(trace, Recording):
        pts = _samples(trace, trace.coils)
    else:
        if trace not in rec.coils:
            raise SettingsError(f"trace coil {trace!r} is not in the recording; coils are {', '.join(rec.coils)}")
        pts = _samples(rec, [trace])
    if len(pts) < 3:
        raise SettingsError(f"need at least 3 valid samples for a palate contour, got {len(pts)}")
    x = float(np.median(pts[:, 0])) if x_mm is None else float(x_mm)
    yz = upper_hull(pts[:, 1:]) if trace is None else upper_envelope(pts[:, 1:], bin_mm)
    if len(yz) < 2:
        raise SettingsError("the samples span no distance along y; cannot form a contour")
    if n_points is not None:
        yz = resample_polyline(yz, int(n_points))
    return np.column_stack([np.full(len(yz), x), yz])


def save_contour(path: str | os.PathLike, points: np.ndarray) -> Path:
    """Write a contour (N, 3) mm as PLY (vertices + consecutive edges, ASCII) or CSV (``x_mm,y_mm,z_mm``)."""
    p = Path(path)
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
        raise SettingsError(f"contour must be finite (N, 3) points, got shape {pts.shape}")
    suffix = p.suffix.lower()
    if suffix == ".csv":
        lines = ["x_mm,y_mm,z_mm", *(f"{a:.6f},{b:.6f},{c:.6f}" for a, b, c in pts)]
    elif suffix == ".ply":
        n_edges = max(len(pts) - 1, 0)
        lines = ["ply", "format ascii 1.0", "comment ema-rig palate contour, mm, front to back",
                 f"element vertex {len(pts)}", "property double x", "property double y", "property double z",
                 f"element edge {n_edges}", "property int vertex1", "property int vertex2", "end_header",
                 *(f"{a:.6f} {b:.6f} {c:.6f}" for a, b, c in pts), *(f"{i} {i + 1}" for i in range(n_edges))]
    else:
        raise SettingsError(f"cannot write {p.name}: use .ply or .csv")
    with atomic_write(p, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    return p


def load_contour(path: str | os.PathLike) -> np.ndarray:
    """Read a contour written by :func:`save_contour` (CSV with a header, or PLY vertices) → (N, 3) mm.

    CSV: three numeric columns after an optional header line.  PLY: any mesh or
    point file trimesh reads; its vertices in file order.  Raises EmaFormatError.
    """
    p = Path(path)
    if not p.is_file():
        raise EmaFormatError(p, "no such contour file")
    if p.suffix.lower() == ".csv":
        try:
            lines = p.read_text(encoding="utf-8").splitlines()
        except (OSError, UnicodeDecodeError) as exc:
            raise EmaFormatError(p, f"cannot read as UTF-8 text: {exc}") from None
        rows = []
        for i, line in enumerate(lines, 1):
            if not line.strip() or (i == 1 and any(ch.isalpha() for ch in line)):
                continue
            try:
                vals = [float(v) for v in line.replace(";", ",").split(",")]
            except ValueError:
                raise EmaFormatError(p, "expected three numbers x,y,z (mm)", line=i) from None
            if len(vals) != 3 or not np.all(np.isfinite(vals)):
                raise EmaFormatError(p, f"expected three finite numbers x,y,z, got {len(vals)} values", line=i)
            rows.append(vals)
        pts = np.array(rows, dtype=float).reshape(-1, 3)
    elif p.suffix.lower() == ".ply":
        try:
            import trimesh

            obj = trimesh.load(str(p), process=False)
            pts = np.asarray(obj.vertices, dtype=float)
        except Exception as exc:  # trimesh raises many types on malformed input
            raise EmaFormatError(p, f"cannot read PLY vertices: {exc}") from None
    else:
        raise EmaFormatError(p, "unsupported contour type; expected .csv or .ply")
    if len(pts) < 2:
        raise EmaFormatError(p, f"a contour needs at least 2 points, found {len(pts)}")
    return pts
