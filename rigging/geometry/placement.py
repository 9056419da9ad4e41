"""Placing a user's tongue mesh under the coils at the bind frame.

The mesh (already in mm and canonical axes, see :mod:`..mesh.io`) keeps its own
shape apart from one stretch along its front–back axis:

1. optionally (``scale="y"`` or ``"uniform"``; default ``"none"``) its
   front–back extent is scaled to the midline's, from ``tip_margin_mm`` in
   front of the tip coil to the rearmost (extrapolated) root point;
2. it is pitched about the lateral (x) axis and moved so that the points of
   its upper midsagittal profile at the coils' distances from the tip lie
   ``clearance_mm`` under the coils (a least-squares rigid fit, so a tilted
   recording gets a tilted tongue);
3. ``conform=True`` then bends it vertically (a shear varying smoothly along the
   front–back axis, piecewise linear between the coils) so that the profile
   passes exactly ``clearance_mm`` under every glued coil.

Coils sit on the tongue's upper surface, so the nearest vertex of the placed
mesh is within ``clearance_mm`` plus about half an edge length of each coil.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ...ema_bvh.errors import SettingsError

__all__ = ["TonguePlacement", "fit_tongue_placement", "place_tongue_mesh", "upper_profile"]


def upper_profile(vertices: np.ndarray, faces: np.ndarray | None, y: np.ndarray, x: float) -> np.ndarray:
    """Height ``(len(y),)`` of the mesh's top surface above the points (x, y_i); NaN where nothing is hit.

    With faces: exact (highest intersection of the vertical line with any triangle).
    Without: the highest vertex within a slab of ±max(2 mm, 8 % of the width) of x,
    per bin of the y samples.
    """
    v = np.asarray(vertices, dtype=float)
    y = np.asarray(y, dtype=float)
    out = np.full(len(y), np.nan)
    if faces is None:
        half = max(2.0, 0.08 * float(np.ptp(v[:, 0])))
        slab = v[np.abs(v[:, 0] - x) <= half]
        if len(y) > 1:
            edges = np.concatenate([[-np.inf], 0.5 * (y[1:] + y[:-1]), [np.inf]])
        else:
            edges = np.array([-np.inf, np.inf])
        idx = np.searchsorted(edges, slab[:, 1]) - 1
        np.fmax.at(out, np.clip(idx, 0, len(y) - 1), slab[:, 2])
        return out
    tri = v[np.asarray(faces)]  # (T, 3, 3)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    ok = np.abs(det) > 1e-12
    a, b, c, det = a[ok], b[ok], c[ok], det[ok]
    px = float(x) - a[:, 0]
    for i0 in range(0, len(y), 64):  # bounded (T, 64) temporaries
        py = y[i0 : i0 + 64, None] - a[None, :, 1]
        u = (px[None] * (c[:, 1] - a[:, 1])[None] - py * (c[:, 0] - a[:, 0])[None]) / det[None]
        w = (py * (b[:, 0] - a[:, 0])[None] - px[None] * (b[:, 1] - a[:, 1])[None]) / det[None]
        inside = (u >= -1e-9) & (w >= -1e-9) & (u + w <= 1 + 1e-9)
        z = a[None, :, 2] + u * (b[:, 2] - a[:, 2])[None] + w * (c[:, 2] - a[:, 2])[None]
        z = np.where(inside, z, -np.inf)
        top = z.max(axis=1)
        out[i0 : i0 + 64] = np.where(np.isfinite(top), top, np.nan)
    return out


def _rot_x(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


@dataclasses.dataclass
class TonguePlacement:
    """Mesh frame → canonical head frame: centre, stretch, pitch, shift, optional vertical bend (mm, rad)."""

    centre: np.ndarray  # (3,) bounding-box centre of the input mesh
    scale: np.ndarray  # (3,) per-axis stretch in the mesh frame
    pitch_rad: float  # rotation about x
    shift: np.ndarray  # (3,) translation in the pitched frame (x: to the coils' midline)
    bend_y: np.ndarray  # (K,) positions along the pitched front-back axis of the bend knots
    bend_z: np.ndarray  # (K,) vertical offsets at those knots
    residual_mm: np.ndarray  # (K,) coil heights above the profile minus clearance, before the bend

    def apply(self, vertices: np.ndarray) -> np.ndarray:
        """Placed vertices ``(V, 3)``."""
        p = (np.asarray(vertices, dtype=float) - self.centre) * self.scale + self.shift
        if len(self.bend_y):
            p[:, 2] += np.interp(p[:, 1], self.bend_y, self.bend_z)
        return p @ _rot_x(self.pitch_rad).T


def _profile_point(ys: np.ndarray, zs: np.ndarray, arc: np.ndarray) -> np.ndarray:
    """Points ``(K, 2)`` (y, z) at arc lengths ``arc`` along the profile polyline, from its front end."""
    seg = np.hypot(np.diff(ys), np.diff(zs))
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    return np.column_stack([np.interp(arc, cum, ys), np.interp(arc, cum, zs)])


def _kabsch_2d(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray]:
    """Rotation angle and translation (y, z) taking ``src (K, 2)`` onto ``dst (K, 2)`` in least squares."""
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - cs, dst - cd
    theta = float(np.arctan2(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]), np.sum(a * b)))
    c, s = np.cos(theta), np.sin(theta)
    return theta, cd - np.array([[c, -s], [s, c]]) @ cs


def fit_tongue_placement(vertices: np.ndarray, midline_points: np.ndarray, faces: np.ndarray, *,
                         glue: list[int] | None = None, tip_margin_mm: float = 4.0, clearance_mm: float = 0.5,
                         scale: str = "none", conform: bool = True) -> TonguePlacement:
    """Fit the placement described in the module docstring.

    ``midline_points (N, 3)`` run root → tip (tip coil last); ``glue`` lists the
    indices of the coils among them (default: the last three, T3 T2 T1).  The
    pitch and shift come from matching the coils to the points of the mesh's
    upper profile at the same distances from the tip (T1 ``tip_margin_mm``
    behind the front end, T2 and T3 further back by the coil spacing), then
    the optional bend makes the match exact.  ``scale``: ``"none"`` keeps the
    mesh's size (right for a mesh of the same speaker); ``"y"`` stretches its
    front–back extent to the midline's (tip margin to the rearmost root point);
    ``"uniform"`` does the same in all three axes.  ``faces (T, 3)`` give the
    exact upper profile (a vertex cloud alone cannot tell the surface).
    """
    v = np.asarray(vertices, dtype=float)
    q = np.asarray(midline_points, dtype=float)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4:
        raise SettingsError(f"vertices must have shape (V >= 4, 3), got {v.shape}")
    if q.ndim != 2 or q.shape[1] != 3 or len(q) < 2 or not np.all(np.isfinite(q)):
        raise SettingsError(f"midline_points must be finite with shape (N >= 2, 3), got {q.shape}")
    glue = list(range(max(0, len(q) - 3), len(q))) if glue is None else sorted(int(g) for g in glue)
    if scale not in ("y", "uniform", "none"):
        raise SettingsError(f"scale must be 'none', 'y' or 'uniform', got {scale!r}")
    centre = 0.5 * (v.min(axis=0) + v.max(axis=0))
    local = v - centre
    y_lo, y_hi = float(local[:, 1].min()), float(local[:, 1].max())
    ys = np.linspace(y_lo, y_hi, 241)
    prof = upper_profile(local, faces, ys, 0.0)
    good = np.isfinite(prof)
    if good.sum() < 2:
        raise SettingsError("the mesh has no upper surface over its midsagittal plane (x = centre)")
    ys, prof = ys[good], prof[good]
    # the glued coils, tip first, and their distances from the tip along the coil path
    coils = q[glue][::-1]
    arc = tip_margin_mm + np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(coils, axis=0), axis=1))])
    target = coils[:, 1:] - np.array([0.0, clearance_mm])  # (y, z): where the surface must be (approx.)

    sc = np.ones(3)
    for _ in range(3 if scale != "none" else 1):
        theta, t_yz = _kabsch_2d(_profile_point(sc[1] * ys, sc[2] * prof, arc), target)
        if scale == "none":
            break
        qr = q @ _rot_x(theta)  # midline in the pitched frame
        length = qr[:, 1].max() - (qr[-1, 1] - tip_margin_mm)
        s_y = float(length / (y_hi - y_lo))
        sc = np.array([s_y, s_y, s_y]) if scale == "uniform" else np.array([1.0, s_y, 1.0])
    theta, t_yz = _kabsch_2d(_profile_point(sc[1] * ys, sc[2] * prof, arc), target)
    r = _rot_x(theta)
    # translation in the pitched frame: rotate the (y, z) shift back
    shift_yz = np.array([[np.cos(theta), np.sin(theta)], [-np.sin(theta), np.cos(theta)]]) @ t_yz
    shift = np.array([float(np.mean(coils[:, 0])), shift_yz[0], shift_yz[1]])
    g = coils @ r  # coils in the pitched frame
    top = np.interp((g[:, 1] - shift[1]) / sc[1], ys, prof) * sc[2] + shift[2]
    resid = g[:, 2] - clearance_mm - top
    order = np.argsort(g[:, 1])
    bend_y = g[order, 1] if conform else np.zeros(0)
    bend_z = resid[order] if conform else np.zeros(0)
    return TonguePlacement(centre, sc, theta, shift, bend_y, bend_z, resid)


def place_tongue_mesh(vertices: np.ndarray, midline_points: np.ndarray, faces: np.ndarray,
                      **options) -> np.ndarray:
    """Vertices ``(V, 3)`` of a tongue mesh placed under the coils (see :func:`fit_tongue_placement`)."""
    return fit_tongue_placement(vertices, midline_points, faces, **options).apply(vertices)
