"""Tracking AG500 coils through time: each sample starts from its predecessor, computed in parallel.

TAPADM solves sample f from the result of sample f−1.  Done literally that is a
Python loop over frames with 12 tiny problems per step.  Here a chunk of frames
is cut into S segments of L frames (default 16) that are tracked side by side,
one vectorised LM call per step for all S × C segment-coil pairs:

1. **starts**: the first frame of every segment, by bisection over the segments
   (a global search for the very first one, then each level from the mean of
   its already solved neighbours), one LM call per level;
2. **segments**: frames 1 … L−1 of all segments at once, each from its
   predecessor, linearly extrapolated from the two previous results;
3. **seams**: the last frame of segment b is continued into the first frame of
   segment b+1; where that lands on another solution than step 1 did (another
   branch of the 5-from-6 inverse problem), segment b+1 is tracked again from
   the continuation and the version with more valid samples, then the lower
   summed cost, is kept (and the next seam is checked again).

A sample is valid when LM converged, rms ≤ ``rms_max`` and the position lies
within ``max_radius_mm`` of the origin; a failed LM is retried from a global
search before the sample is given up.  Chunks (default 20,000 frames) bound the
memory and continue from each other.  Status codes: see ``STATUS``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .ag500_lm import Fit, global_search, levenberg_marquardt

__all__ = ["STATUS", "TrackOptions", "rms_from_cost", "track"]

#: Per-sample outcome codes stored in the solver's ``status`` array.
STATUS = {0: "ok", 1: "not converged", 2: "rms above rms_max", 3: "outside max_radius_mm",
          4: "no amplitudes (non-finite, empty socket or too weak for a sensor in the volume)"}
_OK, _NOCONV, _RMS, _RADIUS, _NODATA = 0, 1, 2, 3, 4
_PENDING, _SEARCH = 5, 6  # inside the time loop only: LM still running / waiting for a global search
_SAME_MM, _SAME_DEG = 0.05, 0.05  # seam check: same solution within these


def rms_from_cost(cost: np.ndarray) -> np.ndarray:
    """TAPADM's fit rms ``sqrt(resnorm) · 2500 / √6`` from the summed squared amplitude residuals."""
    return np.sqrt(cost) * (2500.0 / np.sqrt(6.0))


@dataclasses.dataclass(frozen=True)
class TrackOptions:
    """Solver settings (mm, degrees); see :func:`~.solver.solve_amplitudes`."""

    max_iter: int = 50
    tol: float = 1e-2
    rms_max: float | None = 50.0
    max_radius_mm: float = 200.0
    n_starts: int = 8
    fast_iter: int = 4  # LM steps inside the time loop; slower samples are finished in one batch afterwards
    chunk_frames: int = 20000
    segment_frames: int = 16


@dataclasses.dataclass
class _Buffers:
    """Results of one chunk, (F, C, …); status as in STATUS."""

    p: np.ndarray
    o: np.ndarray
    cost: np.ndarray
    iters: np.ndarray
    status: np.ndarray

    @classmethod
    def empty(cls, n_frames: int, n_coils: int) -> _Buffers:
        return cls(np.full((n_frames, n_coils, 3), np.nan), np.full((n_frames, n_coils, 3), np.nan),
                   np.full((n_frames, n_coils), np.nan), np.zeros((n_frames, n_coils), dtype=np.int64),
                   np.full((n_frames, n_coils), _NODATA, dtype=np.int8))

    def copy(self) -> _Buffers:
        return _Buffers(*(x.copy() for x in (self.p, self.o, self.cost, self.iters, self.status)))


class _Chunk:
    """One chunk of frames being solved: amplitudes, per-coil k, usable mask and result buffers."""

    def __init__(self, amps: np.ndarray, k: np.ndarray, usable: np.ndarray, opts: TrackOptions) -> None:
        self.amps, self.k, self.usable, self.opts = amps, k, usable, opts
        self.buf = _Buffers.empty(amps.shape[0], amps.shape[1])

    def judge(self, fit: Fit) -> np.ndarray:
        """Status of each fitted sample."""
        status = np.full(len(fit.cost), _OK, dtype=np.int8)
        opts = self.opts
        with np.errstate(invalid="ignore"):
            status[np.linalg.norm(fit.positions, axis=1) > opts.max_radius_mm] = _RADIUS
            if opts.rms_max is not None:
                status[rms_from_cost(fit.cost) > opts.rms_max] = _RMS
        status[~(fit.converged & np.isfinite(fit.cost))] = _NOCONV
        return status

    def solve(self, frames, coils, pred_p, pred_o, has_pred, buf: _Buffers, allow_global=True,
              defer: bool = False, also_global: bool = False, later_global=False):
        """Solve samples (frames[i], coils[i]) from predictions; failures retried from a global search.

        ``allow_global``: bool or per-sample mask for an immediate search.
        ``defer``: LM gets only ``fast_iter`` steps; samples still running are
        stored as pending (their last pose still seeds the next frame), and
        failures in ``later_global`` as waiting for a search;
        :meth:`finish_pending` completes both in one batch.
        ``also_global``: search for every sample and keep the better fit.
        Returns the mask of samples whose pose may seed the next frame.
        """
        opts = self.opts
        frames, coils = np.asarray(frames), np.asarray(coils)
        use = self.usable[frames, coils]
        a, kk = self.amps[frames, coils], self.k[coils]
        status = np.full(len(frames), _NODATA, dtype=np.int8)
        fit = Fit(np.full((len(frames), 3), np.nan), np.full((len(frames), 3), np.nan),
                  np.full(len(frames), np.nan), np.zeros(len(frames), dtype=np.int64),
                  np.zeros(len(frames), dtype=bool))
        first = use & has_pred
        if first.any():
            f1 = levenberg_marquardt(a[first], kk[first], pred_p[first], pred_o[first],
                                     max_iter=opts.fast_iter if defer else opts.max_iter, tol=opts.tol)
            _put(fit, first, f1)
            status[first] = self.judge(f1)
            if defer:
                slow = np.flatnonzero(first)[~f1.converged & np.isfinite(f1.positions).all(axis=1)]
                status[slow] = _PENDING
        failed = use & (status != _OK) & (status != _PENDING)
        again = use if also_global else failed & allow_global
        if again.any():
            self._global(a, kk, again, fit, status)
        if defer:
            status[failed & ~again & later_global & (status != _OK)] = _SEARCH
        status[use & (status == _NODATA)] = _NOCONV  # usable but not attempted (search backed off)
        self._store(buf, frames, coils, fit, status)
        return (status == _OK) | (status == _PENDING)

    @staticmethod
    def _store(buf: _Buffers, frames, coils, fit: Fit, status) -> None:
        buf.p[frames, coils], buf.o[frames, coils] = fit.positions, fit.axes
        buf.cost[frames, coils], buf.iters[frames, coils] = fit.cost, fit.iterations
        buf.status[frames, coils] = status

    def _global(self, a, kk, again, fit: Fit, status) -> None:
        opts = self.opts
        f2 = global_search(a[again], kk[again], n_starts=opts.n_starts, max_iter=opts.max_iter, tol=opts.tol)
        s2 = self.judge(f2)
        s1, c1 = status[again], fit.cost[again]
        # take the search where it is valid and the LM result is not (or fits worse), or no fit exists yet
        better = ((s2 == _OK) & ((s1 != _OK) | ~(c1 <= f2.cost))) | ~np.isfinite(c1)
        sel = np.flatnonzero(again)[better]
        _put(fit, sel, _take(f2, better))
        status[sel] = s2[better]

    def finish_pending(self, buf: _Buffers) -> None:
        """Continue pending samples with the full LM budget, then search globally for every failure."""
        frames, coils = np.nonzero((buf.status == _PENDING) | (buf.status == _SEARCH))
        if len(frames) == 0:
            return
        opts = self.opts
        a, kk = self.amps[frames, coils], self.k[coils]
        status = buf.status[frames, coils].copy()
        fit = Fit(buf.p[frames, coils], buf.o[frames, coils], buf.cost[frames, coils], buf.iters[frames, coils],
                  np.zeros(len(frames), dtype=bool))
        pend = status == _PENDING
        if pend.any():
            f1 = levenberg_marquardt(a[pend], kk[pend], fit.positions[pend], fit.axes[pend],
                                     max_iter=opts.max_iter, tol=opts.tol)
            f1.iterations += fit.iterations[pend]
            _put(fit, pend, f1)
            status[pend] = self.judge(f1)
        status[status == _SEARCH] = _NOCONV
        again = status != _OK
        if again.any():
            self._global(a, kk, again, fit, status)
        self._store(buf, frames, coils, fit, status)


def _put(fit: Fit, where, part: Fit) -> None:
    fit.positions[where], fit.axes[where], fit.cost[where] = part.positions, part.axes, part.cost
    fit.iterations[where], fit.converged[where] = part.iterations, part.converged


def _take(fit: Fit, mask) -> Fit:
    return Fit(fit.positions[mask], fit.axes[mask], fit.cost[mask], fit.iterations[mask], fit.converged[mask])


def _extrapolate(p1, o1, p0, o0, two):
    """Linear prediction from the two previous results where ``two``, else the last one."""
    with np.errstate(invalid="ignore", divide="ignore"):
        p = np.where(two[:, None], 2.0 * p1 - p0, p1)
        o = np.where(two[:, None], 2.0 * o1 - o0, o1)
        o = o / np.linalg.norm(o, axis=1, keepdims=True)
    return p, o


def _run_segments(ch: _Chunk, buf: _Buffers, starts, ends, coils) -> None:
    """Track tasks (start frame, end frame, coil) from their solved first frame up to end − 1.

    A sample is predicted from its predecessor (extrapolated from the last two),
    or from the task's last valid pose.  The first failure in a row is searched
    globally at once; once that search has failed too (garbage, a missing
    sensor) only every 8th frame is searched, in a batch after the time loop,
    together with the slow LM runs.
    """
    last_p = buf.p[starts, coils].copy()
    last_o = buf.o[starts, coils].copy()
    last_ok = _usable_pose(buf.status[starts, coils])
    start_status = buf.status[starts, coils]
    fails = ((start_status != _NODATA) & ~last_ok).astype(np.int64)  # a failed start had its search
    lengths = ends - starts
    for j in range(1, int(lengths.max(initial=0))):
        act = np.flatnonzero(j < lengths)
        f, c = starts[act] + j, coils[act]
        ok1 = _usable_pose(buf.status[f - 1, c])
        two = ok1 & (j >= 2) & _usable_pose(buf.status[np.maximum(f - 2, 0), c])
        p, o = _extrapolate(buf.p[f - 1, c], buf.o[f - 1, c], buf.p[f - 2, c], buf.o[f - 2, c], two)
        p = np.where(ok1[:, None], p, last_p[act])
        o = np.where(ok1[:, None], o, last_o[act])
        # first failure in a row: search now; after a failed search only every 8th frame, batched later
        now = fails[act] == 0
        later = (fails[act] - 1) % 8 == 0
        good = ch.solve(f, c, p, o, ok1 | last_ok[act], buf, allow_global=now, defer=True, later_global=later)
        tried = ch.usable[f, c]
        fails[act] = np.where(good, 0, fails[act] + tried)
        g = act[good]
        last_p[g], last_o[g], last_ok[g] = buf.p[f[good], c[good]], buf.o[f[good], c[good]], True
    ch.finish_pending(buf)


def _usable_pose(status: np.ndarray) -> np.ndarray:
    """Samples whose pose may seed the next frame: valid, or pending (LM still on its way)."""
    return (status == _OK) | (status == _PENDING)


def _same(p1, o1, p2, o2) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        dp = np.linalg.norm(p1 - p2, axis=-1)
        da = np.degrees(np.arccos(np.clip(np.sum(o1 * o2, axis=-1), -1.0, 1.0)))
    return (dp < _SAME_MM) & (da < _SAME_DEG)


def _chain(ch: _Chunk, buf: _Buffers, starts: np.ndarray, first: tuple) -> None:
    """Solve the segment starts by bisection: each from the mean of its solved neighbours (or one of them).

    The first start comes from ``first`` = (positions, axes, has) (the previous
    chunk) or a global search.  Later levels halve the spacing, so one
    vectorised LM call per level solves all starts of that level.
    """
    n_seg, n_coils = len(starts), buf.p.shape[1]
    coils = np.arange(n_coils)
    ch.solve(np.full(n_coils, starts[0]), coils, first[0], first[1], first[2], buf, also_global=first[3])
    stride = 1 << max(0, int(np.ceil(np.log2(max(n_seg, 1)))))
    while stride >= 1:
        mid = np.arange(stride, n_seg, 2 * stride)
        if len(mid):
            left = np.repeat(starts[mid - stride], n_coils)
            right_i = np.minimum(mid + stride, n_seg - 1)
            right = np.repeat(starts[np.where(mid + stride < n_seg, right_i, mid - stride)], n_coils)
            cc = np.tile(coils, len(mid))
            ok_l, ok_r = buf.status[left, cc] == _OK, buf.status[right, cc] == _OK
            with np.errstate(invalid="ignore", divide="ignore"):
                p = np.where((ok_l & ok_r)[:, None], 0.5 * (buf.p[left, cc] + buf.p[right, cc]),
                             np.where(ok_l[:, None], buf.p[left, cc], buf.p[right, cc]))
                o = np.where((ok_l & ok_r)[:, None], buf.o[left, cc] + buf.o[right, cc],
                             np.where(ok_l[:, None], buf.o[left, cc], buf.o[right, cc]))
                o /= np.linalg.norm(o, axis=1, keepdims=True)
            ch.solve(np.repeat(starts[mid], n_coils), cc, p, o, ok_l | ok_r, buf)
        stride //= 2


def _track_chunk(ch: _Chunk, carry: dict | None, seg_len: int) -> None:
    n_frames, n_coils = ch.usable.shape
    buf = ch.buf
    starts = np.arange(0, n_frames, seg_len)
    ends = np.minimum(starts + seg_len, n_frames)
    coils = np.arange(n_coils)
    # 1. segment starts
    if carry is None:
        first = (np.zeros((n_coils, 3)), np.tile([1.0, 0.0, 0.0], (n_coils, 1)), np.zeros(n_coils, bool), False)
    else:
        p0, o0 = _extrapolate(carry["p1"], carry["o1"], carry["p0"], carry["o0"], carry["two"])
        first = (np.where(carry["ok1"][:, None], p0, carry["p"]), np.where(carry["ok1"][:, None], o0, carry["o"]),
                 carry["ok"], carry.get("user", False))
    _chain(ch, buf, starts, first)
    # 2. all segments side by side
    seg = np.repeat(np.arange(len(starts)), n_coils)
    cc = np.tile(coils, len(starts))
    _run_segments(ch, buf, starts[seg], ends[seg], cc)
    # 3. seams between segments
    check = np.ones((len(starts) - 1, n_coils), dtype=bool)
    while check.any():
        b, c = np.nonzero(check)
        s = starts[b + 1]
        ok1 = buf.status[s - 1, c] == _OK
        two = ok1 & (s - 2 >= starts[b]) & (buf.status[s - 2, c] == _OK)
        p, o = _extrapolate(buf.p[s - 1, c], buf.o[s - 1, c], buf.p[s - 2, c], buf.o[s - 2, c], two)
        trial = buf.copy()
        cont = ch.solve(s, c, p, o, ok1, trial, allow_global=False)
        have = buf.status[s, c] == _OK
        conflict = cont & ~(have & _same(trial.p[s, c], trial.o[s, c], buf.p[s, c], buf.o[s, c]))
        check[:] = False
        if not conflict.any():
            break
        b, c = b[conflict], c[conflict]
        _run_segments(ch, trial, starts[b + 1], ends[b + 1], c)
        for bi, ci in zip(b, c, strict=True):
            sl = slice(starts[bi + 1], ends[bi + 1])
            new_ok, old_ok = trial.status[sl, ci] == _OK, buf.status[sl, ci] == _OK
            both = new_ok & old_ok
            if (new_ok.sum(), -trial.cost[sl, ci][both].sum()) >= (old_ok.sum(), -buf.cost[sl, ci][both].sum()):
                for name in ("p", "o", "cost", "iters", "status"):
                    getattr(buf, name)[sl, ci] = getattr(trial, name)[sl, ci]
                if bi + 1 < len(check):
                    check[bi + 1, ci] = True


def _carry(buf: _Buffers, prev: dict | None) -> dict:
    """State handed to the next chunk: the last two frames and each coil's last valid pose."""
    ok = buf.status == _OK
    n_frames = ok.shape[0]
    out = {"p1": buf.p[-1], "o1": buf.o[-1], "ok1": ok[-1],
           "p0": buf.p[-2] if n_frames > 1 else buf.p[-1], "o0": buf.o[-2] if n_frames > 1 else buf.o[-1]}
    out["two"] = ok[-1] & (ok[-2] if n_frames > 1 else np.zeros_like(ok[-1]))
    any_ok = ok.any(axis=0)
    last = n_frames - 1 - np.argmax(ok[::-1], axis=0)
    cols = np.arange(ok.shape[1])
    lp, lo = buf.p[last, cols], buf.o[last, cols]
    if prev is not None:
        lp = np.where(any_ok[:, None], lp, prev["p"])
        lo = np.where(any_ok[:, None], lo, prev["o"])
        any_ok = any_ok | prev["ok"]
    out.update(p=np.where(any_ok[:, None], lp, 0.0), o=np.where(any_ok[:, None], lo, 1.0), ok=any_ok)
    return out


def track(amps: np.ndarray, k: np.ndarray, usable: np.ndarray, opts: TrackOptions,
          start: tuple[np.ndarray, np.ndarray] | None = None) -> _Buffers:
    """Solve all samples of ``amps`` (F, C, 6) (k: (C, 6); usable: (F, C)) in time order per coil.

    ``start``: optional start poses (positions (C, 3), axes (C, 3)) for the first
    frame (TAPADM's ``-s``); the global search runs as well and the better fit
    of the two is kept, so a poor start cannot trap the first sample.
    """
    n_frames, n_coils = usable.shape
    out = _Buffers.empty(n_frames, n_coils)
    carry = None
    if start is not None:
        sp, so = start
        carry = {"p": sp, "o": so, "ok": np.ones(n_coils, bool), "p1": sp, "o1": so, "p0": sp, "o0": so,
                 "ok1": np.ones(n_coils, bool), "two": np.zeros(n_coils, bool), "user": True}
    for lo in range(0, n_frames, max(1, opts.chunk_frames)):
        hi = min(n_frames, lo + opts.chunk_frames)
        ch = _Chunk(amps[lo:hi], k, usable[lo:hi], opts)
        _track_chunk(ch, carry, opts.segment_frames)
        for name in ("p", "o", "cost", "iters", "status"):
            getattr(out, name)[lo:hi] = getattr(ch.buf, name)
        carry = _carry(ch.buf, carry)
    return out
