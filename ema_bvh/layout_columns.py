"""Gathering a layout's columns out of float32 EST records in cache-sized blocks: positions scaled to mm, axes normalised."""

from __future__ import annotations

import numpy as np

from .axes import phi_theta_to_axis
from .recording import finite_rows

__all__ = ["BLOCK_VALUES", "Columns", "gather_blocks", "gather_columns", "strided_view", "unit_rows"]


#: numbers per block of :func:`gather_blocks` (a block of positions and axes stays in the CPU cache)
BLOCK_VALUES = 1 << 16


def gather_columns(values: np.ndarray, columns: np.ndarray, fill: float) -> np.ndarray:
    """``values[:, columns]`` (columns (C,) or (C, k)) as a new array, ``fill`` where a column index is -1."""
    out = values.take(np.maximum(columns, 0).ravel(), axis=1).reshape(values.shape[0], *columns.shape)
    missing = columns < 0
    if missing.any():
        out[:, missing] = fill
    return out


def strided_view(values: np.ndarray, columns: np.ndarray) -> np.ndarray | None:
    """Read-only ``values[:, columns]`` (columns (C, k)) as a view when the columns step evenly over coils and
    components (``base + i * coil_step + j * component_step``, e.g. ``T1_px T1_py T1_pz T1_ox …``), else None."""
    n_coils, k = columns.shape
    if columns.size == 0 or (columns < 0).any():
        return None
    base = int(columns[0, 0])
    coil_step = int(columns[1, 0]) - base if n_coils > 1 else 0
    comp_step = int(columns[0, 1]) - base if k > 1 else 0
    if not np.array_equal(columns, base + coil_step * np.arange(n_coils)[:, None] + comp_step * np.arange(k)):
        return None
    item = values.strides[1]
    return np.lib.stride_tricks.as_strided(values[:, base:], shape=(values.shape[0], n_coils, k),
                                           strides=(values.strides[0], coil_step * item, comp_step * item),
                                           writeable=False)


class Columns:
    """Copies ``values[lo:hi, columns]`` into float64 blocks: a strided view where the columns allow, else take."""

    def __init__(self, values: np.ndarray, columns: np.ndarray, fill: float) -> None:
        self.values, self.columns, self.fill = values, columns, fill
        self.view = strided_view(values, columns)
        self.flat = np.maximum(columns, 0).ravel()
        self.missing = columns < 0 if (columns < 0).any() else None

    def copy_into(self, out: np.ndarray, lo: int, hi: int, factor: np.ndarray | None = None) -> None:
        """``out`` = the block's columns (× ``factor``: fused into the converting copy on the strided view)."""
        if self.view is not None:
            if factor is None:
                out[...] = self.view[lo:hi]
            else:  # float32 -> float64 is exact, so this is the copy then the product, in one pass
                np.multiply(self.view[lo:hi], factor, out=out)
            return
        out[...] = self.values[lo:hi].take(self.flat, axis=1).reshape(out.shape)
        if self.missing is not None:
            out[:, self.missing] = self.fill
        if factor is not None:
            out *= factor


def unit_rows(v: np.ndarray) -> np.ndarray:
    """``v`` (..., 3) scaled in place to unit length; zero or non-finite rows become NaN; returns those rows."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    norm = x * x
    norm += y * y
    norm += z * z
    np.sqrt(norm, out=norm)
    with np.errstate(invalid="ignore", divide="ignore"):
        v /= norm[..., None]
    bad = ~(norm > 0) | ~np.isfinite(norm)
    if bad.any():
        v[bad] = np.nan
    return bad


def gather_blocks(values: np.ndarray, pos_cols: np.ndarray, factor: np.ndarray, ori_cols: np.ndarray | None,
                   angle_cols: np.ndarray, perm: np.ndarray, sign: np.ndarray, extra_cols: dict[str, np.ndarray],
                   valid: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, dict[str, np.ndarray]]:
    """Positions ``values[:, pos_cols] * factor`` (file z = 0 where a column is -1), unit axes (``ori_cols``
    times ``sign``, or from phi/theta ``angle_cols``), extras, all float64 (F, C, …) and new; ``valid`` cleared
    in place where a position or an axis is not finite.

    One pass over the frames in blocks: each block of the track (any float
    dtype, e.g. the float32 records of a binary file) is converted, scaled,
    normalised and checked while it is in the CPU cache, so ``valid`` holds what
    the Recording constructor would find again (an axis is finite after
    scaling exactly when its norm was finite and positive).
    """
    n_frames, n_coils = valid.shape
    positions = np.empty((n_frames, n_coils, 3))
    pos = Columns(values, pos_cols, 0.0)
    factor = None if np.all(factor == 1.0) else factor
    orientations = ori = None
    flip = (sign < 0).any()
    by_angles = np.flatnonzero(angle_cols[:, 0] >= 0)
    if ori_cols is not None:
        orientations = np.empty((n_frames, n_coils, 3))
        ori = Columns(values, ori_cols, np.nan)
    extras = {k: np.empty((n_frames, n_coils)) for k in extra_cols}
    extra = {k: Columns(values, cols[:, None], np.nan) for k, cols in extra_cols.items()}
    step = max(1, BLOCK_VALUES // max(1, 3 * n_coils))
    for lo in range(0, n_frames, step):
        hi = min(lo + step, n_frames)
        p = positions[lo:hi]
        pos.copy_into(p, lo, hi, factor)
        ok = finite_rows(p)
        if ori is not None:
            o = orientations[lo:hi]
            ori.copy_into(o, lo, hi, sign if flip else None)
            if by_angles.size:
                block = values[lo:hi]
                axes_ = phi_theta_to_axis(block[:, angle_cols[by_angles, 0]], block[:, angle_cols[by_angles, 1]])
                o[:, by_angles] = axes_[..., perm] * sign
            ok &= ~unit_rows(o)
        valid[lo:hi] &= ok
        for k, col in extra.items():
            col.copy_into(extras[k][lo:hi, :, None], lo, hi)
    return positions, orientations, extras
