"""The jaw hinge: a circle fitted to the lower-incisor (jaw) coil in the midsagittal plane.

The mandible is modelled as rotating about an axis parallel to canonical x
(the line through both condyles).  Angles are rotations about +x in degrees,
``atan2(dz, dy)`` of the hinge→coil vector in the y–z plane, which is what a
LOCKED_TRACK constraint (``track_axis='TRACK_Y'``, ``lock_axis='LOCK_X'``) gives
an object at the hinge whose rest orientation is the identity.  With the face
looking along −y and the incisor in front of the hinge, *opening the jaw is a
positive rotation* (the incisor moves down).

When the recorded jaw motion cannot support a fit (too few samples, an arc
under ``min_arc_deg``, a radius outside ``radius_range_mm`` or a centre that is
not behind the incisor), the hinge falls back to an anatomical default:
:data:`DEFAULT_HINGE_OFFSET_MM` from the upper incisor (or, lacking that coil,
from the jaw coil in its most closed frame).  The offset follows Bonwill's
triangle (about 100 mm from the incisal point to each condyle, 100 mm between
the condyles, hence about 87 mm in the midsagittal projection) tilted up by a
Balkwill angle of about 17°: 85 mm back, 25 mm up, assuming the canonical y
axis runs roughly along the occlusal plane.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ...ema_bvh.errors import SettingsError

__all__ = ["DEFAULT_HINGE_OFFSET_MM", "HingeFit", "default_hinge", "fit_circle_yz", "fit_hinge", "jaw_angle",
           "rotate_about_hinge"]

#: Hinge position relative to the upper incisor (mm, canonical axes) when no fit is possible.
DEFAULT_HINGE_OFFSET_MM = np.array([0.0, 85.0, 25.0])


@dataclasses.dataclass(frozen=True)
class HingeFit:
    """A fitted (or default) jaw hinge: axis parallel to x through ``center_mm``."""

    center_mm: np.ndarray  # (3,) point on the hinge axis; x = mean x of the jaw coil
    radius_mm: float  # distance from the axis to the coil's circle
    rms_mm: float  # RMS distance of the valid samples from that circle
    angle_deg: np.ndarray  # (F,) LOCKED_TRACK angle of each frame (continuous, NaN where invalid)
    arc_deg: float  # angular range covered (1st–99th percentile)
    n_samples: int  # valid samples used
    fallback: bool = False  # True: anatomical default, not a fit
    reason: str = ""  # why the fit was rejected (empty when it was used)


def default_hinge(reference_mm: np.ndarray) -> np.ndarray:
    """The anatomical default hinge point ``reference + DEFAULT_HINGE_OFFSET_MM`` (mm)."""
    return np.asarray(reference_mm, dtype=float).reshape(3) + DEFAULT_HINGE_OFFSET_MM


def jaw_angle(jaw_positions: np.ndarray, center_mm: np.ndarray, rest_mm: np.ndarray | None = None) -> np.ndarray:
    """Jaw rotation about the hinge (x axis through ``center_mm``) in degrees, per frame.

    Without ``rest_mm``: the absolute LOCKED_TRACK angle ``atan2(dz, dy)`` in
    (−180, 180].  With ``rest_mm`` (the coil at the bind frame): the signed
    rotation from the rest direction to each frame's direction, free of the
    ±180° wrap (positive = opening for an incisor in front of the hinge).
    The x components are ignored, as a hinge ignores sideways motion.
    """
    p = np.asarray(jaw_positions, dtype=float)
    c = np.asarray(center_mm, dtype=float).reshape(3)
    d = p[..., 1:] - c[1:]
    if rest_mm is None:
        return np.degrees(np.arctan2(d[..., 1], d[..., 0]))
    r = np.asarray(rest_mm, dtype=float).reshape(3)[1:] - c[1:]
    cross = r[0] * d[..., 1] - r[1] * d[..., 0]
    dot = r[0] * d[..., 0] + r[1] * d[..., 1]
    return np.degrees(np.arctan2(cross, dot))


def rotate_about_hinge(points: np.ndarray, center_mm: np.ndarray, angle_deg: np.ndarray) -> np.ndarray:
    """Points ``(K, 3)`` carried by the mandible: ``(F, K, 3)`` after rotating by ``angle_deg (F,)`` about the hinge.

    The rotation is about +x through ``center_mm`` (positive = opening), as the
    mandible object rotates under the LOCKED_TRACK constraint.
    """
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    c = np.asarray(center_mm, dtype=float).reshape(3)
    a = np.radians(np.asarray(angle_deg, dtype=float)).reshape(-1, 1)
    y, z = p[:, 1] - c[1], p[:, 2] - c[2]
    out = np.repeat(p[None], len(a), axis=0)
    out[..., 1] = c[1] + np.cos(a) * y - np.sin(a) * z
    out[..., 2] = c[2] + np.sin(a) * y + np.cos(a) * z
    return out


def fit_circle_yz(points_yz: np.ndarray, iterations: int = 50) -> tuple[np.ndarray, float, float]:
    """Least-squares circle ``(centre (2,), radius, rms)`` through 2-D points (Kasa fit, then Gauss–Newton).

    Raises ValueError when the points are (nearly) collinear or coincident.
    """
    p = np.asarray(points_yz, dtype=float)
    if len(p) < 3:
        raise SettingsError("a circle fit needs at least 3 points")
    origin = p.mean(axis=0)
    q = p - origin
    scale = float(np.sqrt((q * q).sum(axis=1).mean()))
    if scale < 1e-9:
        raise SettingsError("all points coincide")
    q = q / scale
    a = np.column_stack([q, np.ones(len(q))])
    b = (q * q).sum(axis=1)
    sol, _, rank, sv = np.linalg.lstsq(a, b, rcond=None)
    if rank < 3 or sv[-1] < 1e-9 * sv[0]:
        raise SettingsError("points are collinear: no circle")
    centre = sol[:2] / 2.0
    r2 = sol[2] + centre @ centre
    if not np.isfinite(r2) or r2 <= 0:
        raise SettingsError("algebraic circle fit failed")
    radius = float(np.sqrt(r2))
    for _ in range(int(iterations)):
        diff = q - centre
        dist = np.linalg.norm(diff, axis=1)
        if np.any(dist < 1e-12):
            break
        res = dist - radius
        jac = np.column_stack([-diff / dist[:, None], -np.ones(len(q))])
        step, *_ = np.linalg.lstsq(jac, -res, rcond=None)
        centre = centre + step[:2]
        radius = radius + step[2]
        if np.linalg.norm(step) < 1e-13:
            break
    dist = np.linalg.norm(q - centre, axis=1)
    rms = float(np.sqrt(np.mean((dist - radius) ** 2)))
    return centre * scale + origin, float(abs(radius) * scale), rms * scale


def _continuous(angle_deg: np.ndarray) -> np.ndarray:
    """Angles shifted by multiples of 360° to lie within ±180° of their circular mean (NaN kept)."""
    ok = np.isfinite(angle_deg)
    if not ok.any():
        return angle_deg
    rad = np.radians(angle_deg[ok])
    mean = np.arctan2(np.sin(rad).mean(), np.cos(rad).mean())
    out = angle_deg.copy()
    out[ok] = np.degrees(mean + np.angle(np.exp(1j * (rad - mean))))
    return out


def fit_hinge(jaw_positions: np.ndarray, valid: np.ndarray | None = None, *,
              reference_mm: np.ndarray | None = None, min_arc_deg: float = 3.0,
              radius_range_mm: tuple[float, float] = (40.0, 150.0), min_behind_mm: float = 20.0) -> HingeFit:
    """Fit the hinge to the jaw coil's trajectory ``(F, 3)`` mm (see the module docstring).

    ``valid (F,)`` masks samples (non-finite ones are always dropped);
    ``reference_mm`` is the upper incisor for the fallback (else the jaw coil's
    most closed sample).  The fit is rejected, and the default used with
    ``fallback=True``, when the motion is degenerate.
    """
    p = np.asarray(jaw_positions, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise SettingsError(f"jaw_positions must have shape (F, 3), got {p.shape}")
    ok = np.isfinite(p).all(axis=1)
    if valid is not None:
        ok &= np.asarray(valid, dtype=bool)
    pts = p[ok]
    reason = ""
    centre_yz = None
    radius = rms = arc = np.nan
    if len(pts) < 10:
        reason = f"only {len(pts)} valid jaw samples"
    else:
        try:
            centre_yz, radius, rms = fit_circle_yz(pts[:, 1:])
        except ValueError as exc:
            reason = f"jaw path is degenerate ({exc})"
    if centre_yz is not None:
        ang = np.degrees(np.arctan2(pts[:, 2] - centre_yz[1], pts[:, 1] - centre_yz[0]))
        ang = _continuous(ang)
        arc = float(np.percentile(ang, 99) - np.percentile(ang, 1))
        lo, hi = radius_range_mm
        if arc < min_arc_deg:
            reason = f"jaw moved through only {arc:.1f} deg (< {min_arc_deg:g})"
        elif not lo <= radius <= hi:
            reason = f"fitted radius {radius:.1f} mm outside {lo:g}-{hi:g} mm"
        elif centre_yz[0] - pts[:, 1].mean() < min_behind_mm:
            reason = "fitted centre is not behind the incisor"
    x_mean = float(pts[:, 0].mean()) if len(pts) else 0.0
    if reason:
        if reference_mm is not None and np.all(np.isfinite(reference_mm)):
            ref = np.asarray(reference_mm, dtype=float).reshape(3)
        elif len(pts):
            ref = pts[int(np.argmax(pts[:, 2]))]
        else:
            raise SettingsError("no valid jaw samples and no reference position: cannot place a hinge")
        centre = default_hinge(ref)
        centre[0] = x_mean if len(pts) else centre[0]
        dist = np.linalg.norm(pts[:, 1:] - centre[1:], axis=1) if len(pts) else np.zeros(1)
        radius = float(np.mean(dist))
        rms = float(np.sqrt(np.mean((dist - radius) ** 2)))
        ang = _continuous(np.degrees(np.arctan2(pts[:, 2] - centre[2], pts[:, 1] - centre[1]))) if len(pts) \
            else np.zeros(0)
        arc = float(np.ptp(ang)) if len(ang) else 0.0
    else:
        centre = np.array([x_mean, centre_yz[0], centre_yz[1]])
    full = np.full(len(p), np.nan)
    full[ok] = jaw_angle(p[ok], centre)
    return HingeFit(centre, float(radius), float(rms), _continuous(full), float(arc), len(pts),
                    bool(reason), reason)
