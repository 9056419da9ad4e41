"""Gathering a layout's columns out of float32 EST records in cache-sized blocks: positions scaled to mm, axes normalised."""

from __future__ import annotations

import numpy as np

from .axes import phi_theta_to_axis
from .recording import finite_rows

__all__ = ["BLOCK_VALUES", "Columns", "gather_blocks", "gather_columns", "unit_rows"]


#: numbers per block of :func:`gather_blocks` (a block of positions and axes stays in the CPU cache)
BLOCK_VALUES = 1 << 16


def gather_columns(values: np.ndarray, columns: np.ndarray, fill: float) -> np.ndarray:
    """``values[:, columns]`` (columns (C,) or (C, k)) as a new array, ``fill`` where a column index is -1."""
    out = values.take(np.maximum(columns, 0).ravel(), axis=1).reshape(values.shape[0], *columns.shape)
    missing = columns < 0
    if missing.any():
        out[:, missing] = fill
    return out


def _component_key(columns: np.ndarray) -> slice | np.ndarray:
    """``columns`` (C,) as a slice when they step evenly forwards (a strided view of a block), else themselves."""
    step = int(columns[1] - columns[0]) if columns.size > 1 else 1
    if columns.size and columns[0] >= 0 and step > 0 and np.array_equal(columns, columns[0] + step * np.arange(
            columns.size)):
        return slice(int(columns[0]), int(columns[-1]) + 1, step)
    return np.maximum(columns, 0)


class Columns:
    """Copies ``block[:, columns]`` into float64 ``(F, C, k)`` one component at a time.

    Each component is one long loop over the block's frames and coils (a
    strided view where its columns step evenly, e.g. ``T1_px T2_px …`` six
    apart, else a take), which numpy runs far faster than a copy whose
    innermost axis is the three components.
    """

    def __init__(self, columns: np.ndarray, fill: float) -> None:
        self.fill = fill
        self.keys = [_component_key(columns[:, k]) for k in range(columns.shape[1])]
        self.missing = [np.flatnonzero(columns[:, k] < 0) for k in range(columns.shape[1])]

    def copy_into(self, out: np.ndarray, block: np.ndarray, factor: np.ndarray | None = None) -> None:
        """``out`` = the block's columns (``fill`` where a column is -1), then × ``factor`` (one per component)."""
        for k, (key, missing) in enumerate(zip(self.keys, self.missing, strict=True)):
            src = block[:, key] if isinstance(key, slice) else block.take(key, axis=1)
            dst = out[:, :, k]
            if factor is not None and not missing.size:
                np.multiply(src, factor[k], out=dst)
                continue
            dst[...] = src
            if missing.size:
                dst[:, missing] = self.fill
            if factor is not None:
                dst *= factor[k]


def unit_rows(v: np.ndarray) -> np.ndarray:
    """``v`` (..., 3) scaled in place to unit length; zero or non-finite rows become NaN; returns those rows."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    norm = x * x
    norm += y * y
    norm += z * z
    np.sqrt(norm, out=norm)
    with np.errstate(invalid="ignore", divide="ignore"):
        for component in (x, y, z):  # one loop each: a (..., 3) broadcast runs three values per inner loop
            component /= norm
    bad = ~(norm > 0) | ~np.isfinite(norm)
    if bad.any():
        v[bad] = np.nan
    return bad


def _triples(columns: np.ndarray | None) -> tuple[int, int] | None:
    """(first column, coil step) when each coil's three components are adjacent columns ``base + step * c + k``."""
    if columns is None or columns.size == 0 or columns.shape[1] != 3 or (columns < 0).any():
        return None
    n_coils = columns.shape[0]
    step = int(columns[1, 0] - columns[0, 0]) if n_coils > 1 else 3
    if step < 3 or not np.array_equal(columns, columns[0, 0] + step * np.arange(n_coils)[:, None] + np.arange(3)):
        return None
    return int(columns[0, 0]), step


class TripleBlocks:
    """The blocks of :func:`gather_blocks` for a layout whose coils are runs ``x y z`` (``T1_px T1_py T1_pz
    T1_ox …``): each block of the track is converted once into a float64 scratch (scaled there by the
    position factor and the axis signs), the positions copied out three values at a time (24-byte items), and
    each axis component divided by the norms straight from the scratch into the output, one long strided loop
    per component.

    Every value goes through the same float64 operations as in :class:`Columns` and :func:`unit_rows`
    (× factor or sign, then ÷ the norm ``sqrt((x*x + y*y) + z*z)``), so the results are bit for bit the same;
    the columns that are neither are scaled by 1, which changes no value.
    """

    def __init__(self, n_columns: int, step: int, pos: tuple[int, int], factor: np.ndarray | None,
                 ori: tuple[int, int] | None, sign: np.ndarray | None, n_coils: int) -> None:
        self.pos, self.ori, self.n_coils = pos, ori, n_coils
        self.scratch = np.empty((step, n_columns))
        self.scale = None
        if factor is not None or sign is not None:  # the other columns are scaled by 1, which changes no value
            self.scale = np.ones(n_columns)
            for run, f in ((pos, factor), (ori, sign)):
                if run is None or f is None:  # no axis channels (then no signs to apply), or nothing to scale
                    continue
                base, stride = run
                for k in range(3):
                    self.scale[base + k: base + k + stride * n_coils: stride] = f[k]
        self.norm, self.square = np.empty((step, n_coils)), np.empty((step, n_coils))

    def block(self, values: np.ndarray, lo: int, hi: int) -> np.ndarray:
        """The frames ``lo:hi`` as float64 (positions scaled): the scratch, valid until the next call."""
        block = self.scratch[:hi - lo]
        if self.scale is None:
            block[...] = values[lo:hi]  # float32 -> float64 is exact
        else:
            np.multiply(values[lo:hi], self.scale, out=block)
        return block

    def copy_into(self, positions: np.ndarray, orientations: np.ndarray | None, block: np.ndarray) -> np.ndarray:
        """Positions and unit axes of ``block`` into the output rows; True where a position or axis is not finite."""
        n = block.shape[0]
        base, stride = self.pos
        view = np.ndarray(shape=(n, self.n_coils), dtype="V24", buffer=block, offset=8 * base,
                          strides=(block.strides[0], 8 * stride))  # each item one coil's x y z
        np.copyto(positions.reshape(n, -1).view("V24"), view)
        bad = None if orientations is None else self._axes_into(orientations, block)
        with np.errstate(over="ignore", invalid="ignore"):  # a check: huge or infinite values end it
            total = np.add.reduce(positions, axis=None)
        if np.isfinite(total):  # a finite sum: every position is finite
            return bad
        unfinished = ~finite_rows(positions)
        return unfinished if bad is None else unfinished | bad

    def _axes_into(self, orientations: np.ndarray, block: np.ndarray) -> np.ndarray | None:
        """Unit axes of ``block`` into ``orientations``; the coils whose norm is 0 or not finite (None: none)."""
        n = block.shape[0]
        base, stride = self.ori
        end = base + stride * self.n_coils
        x, y, z = (block[:, base + k:end:stride] for k in range(3))
        norm, square = self.norm[:n], self.square[:n]
        np.multiply(x, x, out=norm)
        norm += np.multiply(y, y, out=square)
        norm += np.multiply(z, z, out=square)
        np.sqrt(norm, out=norm)
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):  # no quotient overflows: |x| <= norm
            for k, component in enumerate((x, y, z)):
                np.divide(component, norm, out=orientations[:, :, k])
            if norm.min() > 0 and np.isfinite(np.add.reduce(norm, axis=None)):
                return None
        bad = ~(norm > 0) | ~np.isfinite(norm)
        orientations[bad] = np.nan
        return bad


def gather_blocks(values: np.ndarray, pos_cols: np.ndarray, factor: np.ndarray, ori_cols: np.ndarray | None,
                   angle_cols: np.ndarray, perm: np.ndarray, sign: np.ndarray, extra_cols: dict[str, np.ndarray],
                   valid: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, dict[str, np.ndarray]]:
    """Positions ``values[:, pos_cols] * factor`` (file z = 0 where a column is -1), unit axes (``ori_cols``
    times ``sign``, or from phi/theta ``angle_cols``), extras, all float64 (F, C, …) and new; ``valid`` cleared
    in place where a position or an axis is not finite.

    One pass over the frames in blocks: each block of the track (any float
    dtype, e.g. the float32 records of a binary file) is converted to float64
    once, then scaled, normalised and checked while it is in the CPU cache, so
    ``valid`` holds what the Recording constructor would find again (an axis
    is finite after scaling exactly when its norm was finite and positive).
    Layouts whose coils are ``x y z`` runs take :class:`TripleBlocks`, others
    :class:`Columns`; both give the same values.
    """
    n_frames, n_coils = valid.shape
    positions = np.empty((n_frames, n_coils, 3))
    orientations = None if ori_cols is None else np.empty((n_frames, n_coils, 3))
    factor = None if np.all(factor == 1.0) else factor
    flip = (sign < 0).any()
    by_angles = np.flatnonzero(angle_cols[:, 0] >= 0)
    extras = {k: np.empty((n_frames, n_coils)) for k in extra_cols}
    extra = {k: Columns(cols[:, None], np.nan) for k, cols in extra_cols.items()}
    step = max(1, min(n_frames, BLOCK_VALUES // max(1, 3 * n_coils)))
    triples = _triple_blocks(values.shape[1], step, pos_cols, factor, ori_cols, sign if flip else None,
                             extra_cols) if not by_angles.size else None
    if triples is None:
        pos, ori = Columns(pos_cols, 0.0), None if ori_cols is None else Columns(ori_cols, np.nan)
        scratch = np.empty((step, values.shape[1]))
    for lo in range(0, n_frames, step):
        hi = min(lo + step, n_frames)
        o = None if orientations is None else orientations[lo:hi]
        if triples is not None:
            block = triples.block(values, lo, hi)
            bad = triples.copy_into(positions[lo:hi], o, block)
        else:
            block = scratch[:hi - lo]
            block[...] = values[lo:hi]  # float32 -> float64 is exact: the values every step below sees
            pos.copy_into(positions[lo:hi], block, factor)
            bad = ~finite_rows(positions[lo:hi])
            if ori is not None:
                ori.copy_into(o, block, sign if flip else None)
                if by_angles.size:
                    axes_ = phi_theta_to_axis(block[:, angle_cols[by_angles, 0]], block[:, angle_cols[by_angles, 1]])
                    o[:, by_angles] = axes_[..., perm] * sign
                bad |= unit_rows(o)
        if bad is not None:
            valid[lo:hi] &= ~bad
        for k, col in extra.items():
            col.copy_into(extras[k][lo:hi, :, None], block)
    return positions, orientations, extras


def _triple_blocks(n_columns: int, step: int, pos_cols: np.ndarray, factor: np.ndarray | None,
                   ori_cols: np.ndarray | None, sign: np.ndarray | None,
                   extra_cols: dict[str, np.ndarray]) -> TripleBlocks | None:
    """:class:`TripleBlocks` when positions and axes are ``x y z`` runs in columns no other role reads, else None."""
    pos, ori = _triples(pos_cols), _triples(ori_cols)
    if pos is None or (ori_cols is not None and ori is None):
        return None
    used = [pos_cols.ravel()] + ([] if ori_cols is None else [ori_cols.ravel()])
    used += [c[c >= 0] for c in extra_cols.values()]
    everything = np.concatenate(used)
    if np.unique(everything).size != everything.size:
        return None
    return TripleBlocks(n_columns, step, pos, factor, ori, sign, pos_cols.shape[0])
