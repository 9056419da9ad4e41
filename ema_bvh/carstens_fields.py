"""Carstens samples ``(F, C, 7)`` (x y z phi theta rms extra) to canonical arrays, one field at a time.

Each field is converted once into a contiguous float64 ``(F, C)`` array (from
float32 records straight out of the file, or a parsed text table); positions
and coil axes are mapped to canonical axes component by component
(:func:`.axes.to_canonical_components`), and the angles, rms and extra fields
are the Recording's ``meta["extra"]`` as they are.  The values are those of
the 3×3 products on ``(F, C, 3)`` arrays, bit for bit.
"""

from __future__ import annotations

import numpy as np

from .axes import CARSTENS_TO_CANONICAL, phi_theta_components, to_canonical_components

__all__ = ["FIELDS", "CarstensArrays", "carstens_arrays", "inactive_channels"]

FIELDS = ("x", "y", "z", "phi", "theta", "rms", "extra")
_HEAD_FRAMES = 64  # a socket in use shows a non-zero value within these frames
_CHUNK_FRAMES = 1 << 16


def inactive_channels(raw: np.ndarray) -> np.ndarray:
    """``np.all(raw == 0.0, axis=(0, 2))``: the channels exactly zero throughout (NaN is not zero).

    Channels with a non-zero value in the first frames are settled there; only
    the others are scanned further, chunk by chunk, until they show one.
    """
    n_frames, n_ch, _ = raw.shape
    if n_frames == 0:
        return np.zeros(n_ch, dtype=bool)
    left = np.flatnonzero(np.all(raw[:_HEAD_FRAMES] == 0.0, axis=(0, 2)))
    for lo in range(_HEAD_FRAMES, n_frames, _CHUNK_FRAMES):
        if not left.size:
            break
        left = left[np.all(raw[lo:lo + _CHUNK_FRAMES, left] == 0.0, axis=(0, 2))]
    out = np.zeros(n_ch, dtype=bool)
    out[left] = True
    return out


class CarstensArrays:
    """Canonical positions and axes ``(F, C, 3)``, where both are finite ``(F, C)``, and the raw angle, rms
    and extra fields ``(F, C)``, all float64 and new."""

    def __init__(self, positions: np.ndarray, axes: np.ndarray, finite: np.ndarray,
                 extra: dict[str, np.ndarray]) -> None:
        self.positions, self.axes, self.finite, self.extra = positions, axes, finite, extra


def _field(raw: np.ndarray, k: int) -> np.ndarray:
    out = np.empty(raw.shape[:2])
    np.copyto(out, raw[..., k])  # float32 -> float64 is exact
    return out


def carstens_arrays(raw: np.ndarray) -> CarstensArrays:
    """The arrays of a Recording from raw Carstens samples ``(F, C, 7)`` of any float dtype.

    ``finite`` is ``finite_rows(raw[..., :5]) & finite_rows(axes)``: x, y, z,
    phi and theta finite and the axis computed from them too.
    """
    with np.errstate(all="ignore"):  # garbage files: signalling NaNs, huge values
        xyz = tuple(_field(raw, k) for k in range(3))
        positions, finite = to_canonical_components(xyz, CARSTENS_TO_CANONICAL)
        del xyz
        extra = {name: _field(raw, k) for k, name in enumerate(FIELDS) if k >= 3}
        axes, axes_finite = to_canonical_components(phi_theta_components(extra["phi"], extra["theta"]),
                                                    CARSTENS_TO_CANONICAL)
    finite &= axes_finite
    finite &= np.isfinite(extra["phi"])
    finite &= np.isfinite(extra["theta"])
    return CarstensArrays(positions, axes, finite, extra)
