"""Signal processing on a Recording: rms rejection, gap filling, low-pass, sign continuity, resampling.

Every function returns a NEW Recording (the input is never changed) and appends a
dict describing what it did to ``meta["processing"]``.  scipy is imported inside
the functions that need it (Blender ships only numpy).  Coil axes are processed
as vectors on a locally sign-continuous copy, renormalised, and given back the
sign the data had, so only :func:`orientation_continuity` changes axis signs.
:func:`process` chains the steps in the fixed order the CLI and the import operator use.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import numpy as np

from . import headcorr as _headcorr
from .errors import MissingPackageError, SettingsError
from .headcorr import align_occlusal, apply_transform, head_correct, log_step, occlusal_frame
from .recording import Recording

__all__ = [
    "align_occlusal",
    "apply_transform",
    "fill_gaps",
    "head_correct",
    "lowpass",
    "occlusal_frame",
    "orientation_continuity",
    "process",
    "reject_rms",
    "resample",
    "valid_runs",
]


def valid_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[start, stop)`` index pairs of the contiguous True runs of a 1-D boolean mask."""
    m = np.concatenate(([False], np.asarray(mask, dtype=bool), [False]))
    edges = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def _signs(axes: np.ndarray) -> np.ndarray:
    """±1 per row of ``axes`` (K, 3) such that ``signs * axes`` never turns by more than 90°."""
    if len(axes) < 2:
        return np.ones(len(axes))
    flip = np.einsum("ij,ij->i", axes[1:], axes[:-1]) < 0
    return np.concatenate(([1.0], np.cumprod(np.where(flip, -1.0, 1.0))))


def scipy_module(module: str):
    """A scipy submodule, or an ImportError that says what to do (Blender ships only numpy)."""
    import importlib

    try:
        return importlib.import_module(f"scipy.{module}")
    except ImportError as exc:
        raise MissingPackageError("this processing step needs scipy, which Blender does not ship: install it into "
                          "Blender's Python (python -m pip install scipy) or process with ema2bvh") from exc


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / n


def reject_rms(rec: Recording, rms_max: float) -> Recording:
    """Mark samples whose ``meta["extra"]["rms"]`` exceeds ``rms_max`` invalid (values kept)."""
    if "rms" not in rec.meta.get("extra", {}):
        raise SettingsError("this recording has no rms channel (meta['extra']['rms']) to reject samples by")
    if not np.isfinite(rms_max) or rms_max <= 0:
        raise SettingsError(f"rms_max must be a positive number, got {rms_max!r}")
    with np.errstate(invalid="ignore"):
        bad = rec.valid & (np.asarray(rec.extra["rms"], dtype=np.float64) > rms_max)
    meta = log_step(copy.deepcopy(rec.meta), {"step": "reject_rms", "rms_max": float(rms_max),
                                              "rejected": {c: int(n) for c, n in zip(rec.coils, bad.sum(0),
                                                                                      strict=True) if n}})
    return rec.replace(valid=rec.valid & ~bad, meta=meta)


def fill_gaps(rec: Recording, max_gap_s: float = 0.05, method: str = "pchip",
              rms_max: float | None = None) -> Recording:
    """Interpolate interior runs of invalid samples lasting at most ``max_gap_s`` seconds.

    ``method``: "pchip" (shape-preserving cubic, scipy) or "linear".  Axes are
    interpolated as vectors and renormalised.  Gaps touching either end, or longer,
    stay invalid.  Filled samples are flagged in ``meta["extra"]["interpolated"]`` (F, C).
    ``rms_max`` first applies :func:`reject_rms`.
    """
    if method not in ("pchip", "linear"):
        raise SettingsError(f"method must be 'pchip' or 'linear', got {method!r}")
    if not np.isfinite(max_gap_s) or max_gap_s < 0:
        raise SettingsError(f"max_gap_s must be a non-negative number of seconds, got {max_gap_s!r}")
    if rms_max is not None:
        rec = reject_rms(rec, rms_max)
    max_n = int(np.floor(max_gap_s * rec.sample_rate + 1e-9))
    pos = rec.positions.copy()
    ori = None if rec.orientations is None else rec.orientations.copy()
    filled = np.zeros(rec.valid.shape, dtype=bool)
    left_open = 0
    for c in range(rec.n_coils):
        ok = rec.valid[:, c]
        gaps = valid_runs(~ok)
        todo = [(a, b) for a, b in gaps if b - a <= max_n and a > 0 and b < rec.n_frames]
        left_open += len(gaps) - len(todo)
        if not todo:
            continue
        known = np.flatnonzero(ok)
        new = np.concatenate([np.arange(a, b) for a, b in todo])
        pos[new, c] = _interp(rec.times[known], rec.positions[known, c], rec.times[new], method)
        if ori is not None:
            sign = _signs(rec.orientations[known, c])
            axes = _interp(rec.times[known], sign[:, None] * rec.orientations[known, c], rec.times[new], method)
            before = np.searchsorted(known, new) - 1  # the valid sample just before each gap sample
            ori[new, c] = sign[before, None] * _unit(axes)
        filled[new, c] = True
    meta = copy.deepcopy(rec.meta)
    extra = meta.setdefault("extra", {})
    extra["interpolated"] = filled | np.asarray(extra.get("interpolated", filled), dtype=bool)
    step = {"step": "fill_gaps", "max_gap_s": float(max_gap_s), "method": method,
            "filled_samples": {c: int(n) for c, n in zip(rec.coils, filled.sum(0), strict=True) if n},
            "gaps_left": left_open}
    meta = log_step(meta, step, axes_changed=bool(ori is not None and filled.any()))
    return rec.replace(positions=pos, orientations=ori, valid=rec.valid | filled, meta=meta)


def _interp(t: np.ndarray, y: np.ndarray, tq: np.ndarray, method: str) -> np.ndarray:
    """Values ``y`` (K, 3) known at ``t`` evaluated at ``tq`` (linear or PCHIP)."""
    if method == "linear" or len(t) < 3:
        return np.stack([np.interp(tq, t, y[:, k]) for k in range(y.shape[1])], axis=1)
    return scipy_module("interpolate").PchipInterpolator(t, y, axis=0, extrapolate=False)(tq)


def lowpass(rec: Recording, cutoff_hz: float = 20.0, order: int = 5) -> Recording:
    """Zero-phase Butterworth low-pass (``sosfiltfilt``) of positions and axes, per valid run.

    Each contiguous valid run is filtered on its own, so nothing leaks across gaps.
    Runs not longer than the filter's pad length (3·(2·sections+1) samples, 21 for
    order 5) are left unfiltered and counted in ``meta["processing"]``.
    """
    signal = scipy_module("signal")
    nyquist = rec.sample_rate / 2.0
    if not np.isfinite(cutoff_hz) or not 0 < cutoff_hz < nyquist:
        raise SettingsError(f"cutoff must lie between 0 and the Nyquist frequency {nyquist:g} Hz, got {cutoff_hz!r}")
    if int(order) != order or order < 1:
        raise SettingsError(f"order must be a positive integer, got {order!r}")
    sos = signal.butter(int(order), cutoff_hz, fs=rec.sample_rate, output="sos")
    padlen = 3 * (2 * len(sos) + 1 - min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum())))
    pos = rec.positions.copy()
    ori = None if rec.orientations is None else rec.orientations.copy()
    short = 0
    for c in range(rec.n_coils):
        for a, b in valid_runs(rec.valid[:, c]):
            if b - a <= padlen:
                short += 1
                continue
            pos[a:b, c] = signal.sosfiltfilt(sos, rec.positions[a:b, c], axis=0)
            if ori is not None:
                sign = _signs(rec.orientations[a:b, c])[:, None]
                ori[a:b, c] = sign * _unit(signal.sosfiltfilt(sos, sign * rec.orientations[a:b, c], axis=0))
    step = {"step": "lowpass", "cutoff_hz": float(cutoff_hz), "order": int(order), "zero_phase": True,
            "unfiltered_short_runs": short, "min_run_samples": padlen + 1}
    meta = log_step(copy.deepcopy(rec.meta), step, axes_changed=ori is not None)
    return rec.replace(positions=pos, orientations=ori, meta=meta)


def orientation_continuity(rec: Recording) -> Recording:
    """Flip coil axes so that n · n_prev ≥ 0 along each coil's valid samples (also across gaps)."""
    if rec.orientations is None:
        return rec.replace(meta=log_step(copy.deepcopy(rec.meta), {"step": "orientation_continuity",
                                                                   "flips": {}}))
    ori = rec.orientations.copy()
    flips = {}
    for c in range(rec.n_coils):
        known = np.flatnonzero(rec.valid[:, c])
        sign = _signs(rec.orientations[known, c])
        ori[known, c] *= sign[:, None]
        n = int((np.diff(sign) != 0).sum())
        if n:
            flips[rec.coils[c]] = n
    step = {"step": "orientation_continuity", "flips": flips}
    meta = log_step(copy.deepcopy(rec.meta), step, axes_changed=bool(flips))
    return rec.replace(orientations=ori, meta=meta)


def resample(rec: Recording, hz: float) -> Recording:
    """Resample to a uniform ``hz`` by PCHIP interpolation within each valid run.

    Downsampling first low-passes at 0.4 · ``hz`` (80 % of the new Nyquist
    frequency, :func:`lowpass`).  A new sample is valid only when the source samples
    on both sides of it (or the one it coincides with) are valid.  Axes are
    renormalised.  Extras: floats linearly, booleans/integers from the nearest sample.
    """
    if not np.isfinite(hz) or hz <= 0:
        raise SettingsError(f"resample rate must be a positive number of Hz, got {hz!r}")
    if rec.n_frames == 0:
        raise SettingsError("cannot resample an empty recording")
    antialias = None
    src = rec
    if hz < rec.sample_rate:
        antialias = 0.4 * hz
        src = lowpass(rec, antialias)
        src.meta["processing"][-1]["purpose"] = "anti-alias before resampling"
    tol = 1e-6 / max(hz, rec.sample_rate)
    t0 = rec.times[0]
    tq = t0 + np.arange(int(np.floor((rec.times[-1] - t0) * hz + 1e-6)) + 1) / hz
    j = np.clip(np.searchsorted(rec.times, tq + tol, side="right") - 1, 0, rec.n_frames - 1)
    exact = np.abs(rec.times[j] - tq) <= tol
    nxt = np.minimum(j + 1, rec.n_frames - 1)
    nearest = np.where(np.abs(rec.times[nxt] - tq) < np.abs(tq - rec.times[j]), nxt, j)
    valid = src.valid[j] & (exact[:, None] | src.valid[nxt])
    pos = np.full((len(tq), rec.n_coils, 3), np.nan)
    ori = None if rec.orientations is None else np.full_like(pos, np.nan)
    for c in range(rec.n_coils):
        run_id = np.cumsum(np.concatenate(([0], np.diff(src.valid[:, c].astype(np.int8)) != 0)))
        for a, b in valid_runs(src.valid[:, c]):
            sel = np.flatnonzero(valid[:, c] & (run_id[j] == run_id[a]))
            if not len(sel):
                continue
            pos[sel, c] = _interp(src.times[a:b], src.positions[a:b, c], tq[sel], "pchip") \
                if b - a > 1 else src.positions[a, c]
            if ori is not None:
                sign = _signs(src.orientations[a:b, c])
                axes = _interp(src.times[a:b], sign[:, None] * src.orientations[a:b, c], tq[sel], "pchip") \
                    if b - a > 1 else src.orientations[a, c]
                ori[sel, c] = sign[j[sel] - a, None] * _unit(axes)
    meta = copy.deepcopy(src.meta)
    span = rec.times[nxt] - rec.times[j]
    w = np.where(exact | (span <= 0), 0.0, (tq - rec.times[j]) / np.where(span > 0, span, 1.0))[:, None]
    for key, arr in list(meta.get("extra", {}).items()):
        arr = np.asarray(arr)
        if arr.dtype.kind == "f":
            meta["extra"][key] = np.where(w == 0, arr[j], (1 - w) * arr[j] + w * arr[nxt])
        else:
            meta["extra"][key] = arr[nearest]
    step = {"step": "resample", "from_hz": rec.sample_rate, "to_hz": float(hz), "antialias_hz": antialias,
            "method": "pchip per valid run"}
    meta = log_step(meta, step, axes_changed=ori is not None)
    return Recording(coils=rec.coils, times=tq, positions=pos, orientations=ori, valid=valid & np.isfinite(
        pos).all(-1), sample_rate=hz, source=rec.source, meta=meta)


def _names(value: Sequence[str] | str) -> list[str]:
    return [s.strip() for s in value.split(",") if s.strip()] if isinstance(value, str) else list(value)


def process(rec: Recording, *, rms_max: float | None = None, head_correct: Sequence[str] | str | None = None,
            max_gap_s: float | None = None, filter_hz: float | None = None, resample_hz: float | None = None,
            occlusal: Sequence[str] | str | None = None, continuity: bool = True) -> Recording:
    """The pipeline shared by ``ema2bvh`` and the Blender import, in a fixed order.

    rms rejection → axis sign continuity (when there are axes) → head correction
    (reference coils) → occlusal alignment (front, left, right) → gap filling
    (PCHIP, ≤ ``max_gap_s``) → zero-phase low-pass → resampling.  None/empty skips a step.
    """
    out = rec
    if rms_max is not None:
        out = reject_rms(out, rms_max)
    if continuity and out.orientations is not None:
        out = orientation_continuity(out)
    if head_correct:
        out = _headcorr.head_correct(out, _names(head_correct))
    if occlusal:
        out = align_occlusal(out, _names(occlusal))
    if max_gap_s is not None:
        out = fill_gaps(out, max_gap_s)
    if filter_hz is not None:
        out = lowpass(out, filter_hz)
    if resample_hz is not None:
        out = resample(out, resample_hz)
    return out if out is not rec else rec.replace()
