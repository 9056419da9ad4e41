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

__all__ = ["FIELDS", "CarstensArrays", "carstens_arrays", "inactive_channels", "runs"]

FIELDS = ("x", "y", "z", "phi", "theta", "rms", "extra")
_HEAD_FRAMES = 64  # a socket in use shows a non-zero value within these frames
_BLOCK_VALUES = 1 << 16  # numbers per block of the field conversion (a block stays in the CPU cache)


def inactive_channels(raw: np.ndarray) -> np.ndarray:
    """``np.all(raw == 0.0, axis=(0, 2))``: the channels exactly zero throughout (NaN is not zero).

    Channels with a non-zero value in the first frames are settled there.  The
    others are scanned as the bits of their floats: the OR over all frames of a
    run of adjacent channels, one pass, is zero but for the sign bit exactly
    when every value is +0.0 or -0.0.
    """
    n_frames, n_ch, _ = raw.shape
    out = np.zeros(n_ch, dtype=bool)
    if n_frames == 0:
        return out
    left = np.flatnonzero(np.all(raw[:_HEAD_FRAMES] == 0.0, axis=(0, 2)))
    if not left.size:
        return out
    if raw.dtype not in (np.float32, np.float64):
        out[left] = np.all(raw[:, left] == 0.0, axis=(0, 2))
        return out
    bits = raw.view(np.uint32 if raw.dtype == np.float32 else np.uint64)
    magnitude = bits.dtype.type(np.iinfo(bits.dtype).max >> 1)  # every bit but the sign
    for run in runs(left):
        found = np.bitwise_or.reduce(bits[:, run], axis=0) & magnitude  # (channels, fields)
        out[run] = ~found.any(axis=1)
    return out


def runs(indices: np.ndarray) -> list[slice]:
    """Increasing ``indices`` as slices of consecutive ones (``[1, 2, 3, 7]`` → ``1:4``, ``7:8``)."""
    if not indices.size:
        return []
    return [slice(int(run[0]), int(run[-1]) + 1) for run in np.split(indices, np.flatnonzero(np.diff(indices) != 1) + 1)]


class CarstensArrays:
    """Canonical positions and axes ``(F, C, 3)``, where both are finite ``(F, C)``, and the raw angle, rms
    and extra fields ``(F, C)``, all float64 and new."""

    def __init__(self, positions: np.ndarray, axes: np.ndarray, finite: np.ndarray,
                 extra: dict[str, np.ndarray]) -> None:
        self.positions, self.axes, self.finite, self.extra = positions, axes, finite, extra


def _fields(raw: np.ndarray) -> list[np.ndarray]:
    """The seven fields as contiguous float64 ``(F, C)`` arrays, converted a block of frames at a time so that
    each block of the samples is read from memory once for all seven (float32 -> float64 is exact)."""
    n_frames, n_ch, n_fields = raw.shape
    out = [np.empty((n_frames, n_ch)) for _ in range(n_fields)]
    step = max(1, _BLOCK_VALUES // max(1, n_ch * n_fields))
    for lo in range(0, n_frames, step):
        block = raw[lo:lo + step]
        for k, field in enumerate(out):
            np.copyto(field[lo:lo + step], block[..., k])
    return out


def carstens_arrays(raw: np.ndarray, unused: np.ndarray | None = None) -> CarstensArrays:
    """The arrays of a Recording from raw Carstens samples ``(F, C, 7)`` of any float dtype.

    ``finite`` is ``finite_rows(raw[..., :5]) & finite_rows(axes)``: x, y, z,
    phi and theta finite and the axis computed from them too.  The axes of the
    ``unused`` channels (C,) are not computed (the trigonometry is most of the
    work): they come out as (0, 0, 0), finite, for the caller to replace.
    """
    with np.errstate(all="ignore"):  # garbage files: signalling NaNs, huge values
        fields = _fields(raw)
        positions, finite = to_canonical_components(tuple(fields[:3]), CARSTENS_TO_CANONICAL)
        extra = dict(zip(FIELDS[3:], fields[3:], strict=True))
        del fields
        axes, axes_finite = to_canonical_components(_axis_components(extra["phi"], extra["theta"], unused),
                                                    CARSTENS_TO_CANONICAL)
    finite &= axes_finite  # also phi and theta: cos and sin of a non-finite angle are NaN (unused: all zero)
    return CarstensArrays(positions, axes, finite, extra)


def _axis_components(phi: np.ndarray, theta: np.ndarray, unused: np.ndarray | None) -> tuple[np.ndarray, ...]:
    """:func:`.axes.phi_theta_components` of the used channels, zeros for the ``unused`` ones."""
    if unused is None or not unused.any():
        return phi_theta_components(phi, theta)
    used = np.flatnonzero(~unused)
    if used.size and used[-1] - used[0] + 1 == used.size:
        used = slice(int(used[0]), int(used[-1]) + 1)  # one run of sockets (the usual case): views, not copies
    out = tuple(np.zeros(phi.shape) for _ in range(3))
    for full, part in zip(out, phi_theta_components(phi[:, used], theta[:, used]), strict=True):
        full[:, used] = part
    return out
