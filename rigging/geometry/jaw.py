"""The mandible's motion per sample: rotation about the hinge plus the translation that remains (no bpy).

A real jaw does not only turn about its condyles: the condyles glide forward
along the articular eminence as the mouth opens, and the jaw shifts a little
sideways.  :func:`jaw_motion` splits the lower-incisor (jaw) coil's path into

* ``opening_deg``: the rotation about the hinge axis (parallel to x through the
  hinge point) that turns the bind-frame direction hinge → coil into the
  current one, in the midsagittal (y, z) plane, positive = opening (incisor
  down), zero at the bind frame (:func:`.hinge.jaw_angle` with a rest position);
* ``translation_mm``: what is left once that rotation is applied, so that the
  mandible's incisor point lands exactly on the coil: in the plane it lies along
  the hinge → coil direction (the change of distance from the hinge, i.e. the
  condylar glide seen at the incisor), plus the lateral (x) shift;
* ``protrusion_mm`` = −translation y (forward positive, the face looks along −y),
  ``lateral_mm`` = translation x (to the subject's left positive).

With ``mode="hinge"`` the translation is zero: the incisor point keeps its
distance from the hinge and its x, as a pure hinge (LOCKED_TRACK) does.
Invalid samples hold the last valid value (the first valid one before it), as
the coil empties are keyed.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ...ema_bvh.errors import SettingsError
from .hinge import jaw_angle, rotate_about_hinge

__all__ = ["JawMotion", "jaw_motion"]


@dataclasses.dataclass
class JawMotion:
    """Per-sample mandible motion relative to the bind frame (see the module docstring)."""

    mode: str  # "full" or "hinge"
    hinge_mm: np.ndarray  # (3,) point on the hinge axis
    opening_deg: np.ndarray  # (F,) rotation about +x through the hinge, 0 at the bind frame
    translation_mm: np.ndarray  # (F, 3) translation applied after the rotation
    valid: np.ndarray  # (F,) samples where the jaw coil was valid (others hold)

    @property
    def protrusion_mm(self) -> np.ndarray:
        """Forward (−y) translation, mm."""
        return -self.translation_mm[:, 1]

    @property
    def lateral_mm(self) -> np.ndarray:
        """Sideways translation towards the subject's left (+x), mm."""
        return self.translation_mm[:, 0]

    def incisor_mm(self, bind_point_mm: np.ndarray) -> np.ndarray:
        """Where a point carried by the mandible (given at the bind frame) is in every sample, ``(F, 3)``."""
        return self.carry(np.asarray(bind_point_mm, dtype=float).reshape(1, 3))[:, 0]

    def carry(self, points_mm: np.ndarray) -> np.ndarray:
        """Points ``(K, 3)`` of the mandible at the bind frame, moved: ``(F, K, 3)``."""
        return rotate_about_hinge(points_mm, self.hinge_mm, self.opening_deg) + self.translation_mm[:, None]


def _hold(values: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Rows where ``ok`` is False take the last valid row (the first valid one before it)."""
    if not ok.any():
        return np.zeros_like(values)
    idx = np.where(ok, np.arange(len(ok)), -1)
    idx = np.maximum.accumulate(idx)
    idx[idx < 0] = int(np.flatnonzero(ok)[0])
    return values[idx]


def jaw_motion(positions_mm: np.ndarray, valid: np.ndarray, hinge_mm: np.ndarray, bind_mm: np.ndarray, *,
               mode: str = "full") -> JawMotion:
    """Opening angle and translation per sample of the jaw coil ``positions_mm (F, 3)`` (see the module)."""
    if mode not in ("full", "hinge"):
        raise SettingsError(f"mode must be 'full' or 'hinge', got {mode!r}")
    p = np.asarray(positions_mm, dtype=float)
    ok = np.asarray(valid, dtype=bool) & np.isfinite(p).all(axis=1)
    c = np.asarray(hinge_mm, dtype=float).reshape(3)
    b = np.asarray(bind_mm, dtype=float).reshape(3)
    held = _hold(p, ok)
    angle = jaw_angle(held, c, rest_mm=b)
    if mode == "hinge":
        trans = np.zeros_like(held)
    else:
        trans = held - rotate_about_hinge(b[None], c, angle)[:, 0]
    return JawMotion(mode, c, angle, trans, ok)
