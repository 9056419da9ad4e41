"""Gesture landmarks in the convention of MVIEW's ``lp_findgest`` / ``DelimitGest`` (Tiede, Haskins).

For a signal (a coil's position, one component, an inter-coil distance …) and a
time window, seven landmarks are found from its velocity ``v`` (tangential
velocity of a multi-component signal, absolute velocity of a 1-D one; central
differences, :func:`.kinematics.derivative`), in seconds:

``gons``   gesture onset   ``pvel``  peak velocity (closing)   ``nons``  nucleus onset
``maxc``   maximum constriction (velocity minimum)   ``noffs`` nucleus offset
``pvel2``  peak velocity (release)   ``goffs`` gesture offset

The search follows MVIEW:

1. ``fv`` = ``v`` smoothed by a 3rd-order Butterworth low-pass at ``smooth`` × Nyquist
   (0.2, zero-phase, gaps bridged by linear interpolation); its local minima are
   candidate constrictions and gesture limits.
2. MAXC is the minimum of ``fv`` nearest an anchor time (MVIEW's click; without one, the
   minimum with the highest peaks on both sides of it, i.e. the deepest valley), with a
   minimum on either side; it must lie in the window (or in ``maxc_window``).
3. The gesture's limits are the nearest minima before and after MAXC whose ``fv``
   range towards MAXC exceeds ``onset_peak`` (0.2) / ``offset_peak`` (0.15) of the
   largest ``fv`` in the window (small plateau peaks are skipped), clipped to the window.
4. On ``v``: PVEL and PVEL2 are its maxima between the limits and MAXC, then MAXC
   is the minimum of ``v`` between PVEL and PVEL2.
5. Thresholds, each a fraction of the velocity range of its side:
   GONS is the first sample after the lower limit where ``v - v[lim] > gons·(v[PVEL] - v[lim])``,
   NONS the last sample before MAXC with ``v - v[MAXC] > nons·(v[PVEL] - v[MAXC])``,
   NOFFS the first after MAXC with ``v - v[MAXC] > noffs·(v[PVEL2] - v[MAXC])``,
   GOFFS the last before the upper limit with ``v - v[lim] > goffs·(v[PVEL2] - v[lim])``.

For a one-dimensional signal a velocity minimum is a turning point either way (a
closure or an opening of the lips); ``extremum="min"`` (or ``"max"``) keeps only
candidates where the signal is lower (higher) than at both neighbouring velocity peaks.

Defaults: 20 % for gesture onset/offset and 15 % for the nucleus (``Thresholds``);
MVIEW's own configuration dialog starts all four at 20 % (``Thresholds.mview()``).
Times are sample times (a landmark sits on a sample).  Velocities are reported in
mm/s (MVIEW's export uses cm/s), positions in mm.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Iterable

import numpy as np

from .errors import SettingsError
from .kinematics import (
    Palate,
    SignalSpec,
    derivative,
    distance,
    jaw_opening,
    palate_distance,
    parse_signal,
)
from .labels import Label
from .recording import Recording

__all__ = [
    "LANDMARKS",
    "Gesture",
    "GestureFinder",
    "Thresholds",
    "TrackSignal",
    "find_gesture",
    "gestures_for_labels",
    "landmark_signal",
]

LANDMARKS = ("gons", "pvel", "nons", "maxc", "noffs", "pvel2", "goffs")


@dataclasses.dataclass(frozen=True)
class Thresholds:
    """Fractions of the velocity range: landmark thresholds and the peak validation of step 3."""

    gons: float = 0.2
    nons: float = 0.15
    noffs: float = 0.15
    goffs: float = 0.2
    onset_peak: float = 0.2
    offset_peak: float = 0.15

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and 0.0 <= float(v) < 1.0):
                raise SettingsError(f"threshold {f.name} must be a fraction in [0, 1), got {v!r}")

    @classmethod
    def mview(cls) -> Thresholds:
        """MVIEW ``lp_findgest``'s configuration defaults: 20 % for all four landmarks."""
        return cls(0.2, 0.2, 0.2, 0.2, 0.2, 0.15)


@dataclasses.dataclass
class TrackSignal:
    """The signal landmarks are measured on: ``values`` ``(F, k)`` mm with named ``components``."""

    name: str
    times: np.ndarray
    values: np.ndarray
    components: tuple[str, ...]
    sample_rate: float

    @property
    def speed(self) -> np.ndarray:
        """``(F,)`` mm/s: tangential velocity (k > 1) or absolute velocity (k = 1)."""
        v = derivative(self.values, self.times)
        return np.linalg.norm(v, axis=-1)


def landmark_signal(rec: Recording, spec: str | SignalSpec, *, palate: Palate | np.ndarray | None = None
                    ) -> TrackSignal:
    """The position-like signal behind a spec: ``T1.speed`` → T1's position (velocity = its speed), …

    ``T1``/``T1.pos``/``T1.speed``: all components (y, z for 2-D data); ``T1.speed2d``:
    y, z; ``T1.z``/``T1.vz``: z; ``UL-LL``/``UL-LL.v``: the distance (``.2d``/``.v2d``
    in the midsagittal plane); ``T1.palate``, ``jaw.opening``: those distances.
    Accelerations are not gestures' positions and are refused.
    """
    s = spec if isinstance(spec, SignalSpec) else parse_signal(spec, rec.coils)
    q = s.quantity

    def one(name: str, values: np.ndarray) -> TrackSignal:
        return TrackSignal(s.text, rec.times, values[:, None], (name,), rec.sample_rate)

    if s.is_distance:
        return one("dist", distance(rec, *s.coils, dims=2 if q in ("2d", "v2d") else 3))
    coil = s.coils[0]
    c = rec.index(coil)
    p = np.where(rec.valid[:, c, None], rec.positions[:, c], np.nan)
    if q in ("pos", "speed", "speed2d"):
        comps = ("y", "z") if (q == "speed2d" or rec.dimensions == 2) else ("x", "y", "z")
        cols = [{"x": 0, "y": 1, "z": 2}[k] for k in comps]
        return TrackSignal(s.text, rec.times, p[:, cols], comps, rec.sample_rate)
    if q in ("x", "y", "z", "vx", "vy", "vz"):
        axis = q[-1]
        return one(axis, p[:, {"x": 0, "y": 1, "z": 2}[axis]])
    if q == "palate":
        if palate is None:
            raise SettingsError(f"signal {s.text!r} needs a palate (a contour, a palate trace or a mesh)")
        return one("palate", palate_distance(rec, coil, palate))
    if q == "opening":
        return one("opening", jaw_opening(rec, coil))
    raise SettingsError(f"signal {s.text!r}: landmarks need a position-like signal (a coil, a component, a "
                     "distance), not an acceleration")


@dataclasses.dataclass
class Gesture:
    """One gesture: sample indices of the landmarks (None when none was found, with ``note`` saying why)."""

    signal: str
    window: tuple[float, float]
    label: str = ""
    index: dict[str, int] | None = None
    time: dict[str, float] = dataclasses.field(default_factory=dict)
    position: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    speed: dict[str, float] = dataclasses.field(default_factory=dict)
    components: tuple[str, ...] = ()
    peak_displacement: float = float("nan")
    peak_displacement2: float = float("nan")
    invalid_samples: int = 0
    note: str = ""
    label_interval: tuple[float, float] | None = None
    source: str = ""

    @property
    def found(self) -> bool:
        return self.index is not None


def _fix_nan(v: np.ndarray) -> np.ndarray:
    ok = np.isfinite(v)
    if ok.all() or not ok.any():
        return np.where(ok, v, 0.0)
    idx = np.arange(len(v))
    return np.interp(idx, idx[ok], v[ok])


class GestureFinder:
    """Velocity, smoothed velocity and its minima computed once for a signal; :meth:`find` per window."""

    def __init__(self, signal: TrackSignal, thresholds: Thresholds | None = None, smooth: float | None = 0.2,
                 extremum: str | None = None):
        if extremum not in (None, "min", "max"):
            raise SettingsError(f"extremum must be 'min', 'max' or None, got {extremum!r}")
        if extremum is not None and signal.values.shape[1] != 1:
            raise SettingsError(f"extremum applies to one-dimensional signals; {signal.name} has "
                             f"{signal.values.shape[1]} components")
        self.extremum = extremum
        self.signal = signal
        self.thresholds = thresholds or Thresholds()
        self.times = np.asarray(signal.times, dtype=np.float64)
        self.speed = signal.speed  # mm/s, NaN where undefined
        self.valid = np.isfinite(self.speed)
        v = _fix_nan(self.speed)
        self.v = v - (v.min() if len(v) else 0.0)
        fv = self.v
        if smooth:
            if not 0.0 < smooth < 1.0:
                raise SettingsError(f"smooth must be a fraction of the Nyquist frequency in (0, 1), got {smooth!r}")
            from .processing import scipy_module

            signal_mod = scipy_module("signal")
            b, a = signal_mod.butter(3, smooth)
            if len(fv) > 3 * max(len(a), len(b)):
                fv = signal_mod.filtfilt(b, a, fv)
        self.fv = fv
        d = np.concatenate(([False], np.diff(fv) > 0))
        self.minima = np.flatnonzero(~d[:-1] & d[1:]) if len(fv) > 1 else np.zeros(0, dtype=np.intp)

    def _window(self, start: float, end: float) -> tuple[int, int]:
        h = int(np.searchsorted(self.times, start - 1e-9, side="left"))
        t = int(np.searchsorted(self.times, end + 1e-9, side="right")) - 1
        return h, t

    def find(self, window: tuple[float, float], anchor: float | None = None, *, label: str = "",
             maxc_window: tuple[float, float] | None = None) -> Gesture:
        """The gesture in ``window`` (start, end s) whose constriction is nearest ``anchor`` (s).

        Without an anchor the constriction is the velocity minimum of the window (or of
        ``maxc_window``) with the highest velocity peaks on both sides of it (the
        deepest valley), so a window that holds one gesture finds it wherever it sits.
        """
        start, end = float(window[0]), float(window[1])
        g = Gesture(self.signal.name, (start, end), label, components=self.signal.components)
        if not end > start:
            g.note = f"empty window {start:g}-{end:g} s"
            return g
        h, t = self._window(start, end)
        if t - h < 4:
            g.note = "window holds fewer than 5 samples"
            return g
        if not self.valid[h:t + 1].any():
            g.note = "no valid sample in the window"
            return g
        mh, mt = (h, t) if maxc_window is None else self._window(*maxc_window)
        mh, mt = max(mh, h), min(mt, t)
        minima, fv, v, th = self.minima, self.fv, self.v, self.thresholds
        inside = minima[(minima >= mh) & (minima <= mt)]
        inside = inside[(inside > minima[0]) & (inside < minima[-1])] if len(minima) else inside
        max_v = float(fv[h:t + 1].max())
        if self.extremum is not None:
            inside = np.asarray([m for m in inside if self._is_extremum(int(m), h, t, max_v)], dtype=np.intp)
        if not len(inside):
            g.note = "no velocity minimum (constriction) with minima on both sides in the window" + (
                f" at a {self.extremum}imum of the signal" if self.extremum else "")
            return g
        if anchor is None:  # the deepest valley: between the highest velocity peaks on either side
            seg = fv[h:t + 1]
            left = np.maximum.accumulate(seg)[inside - h]
            right = np.maximum.accumulate(seg[::-1])[::-1][inside - h]
            maxc = int(inside[int(np.argmax(np.minimum(left, right) - fv[inside]))])
        else:  # MVIEW: the minimum nearest the clicked time
            offs = int(np.clip(np.searchsorted(self.times, float(anchor)), 0, len(self.times) - 1))
            maxc = int(inside[int(np.argmin(np.abs(inside - offs)))])
        lo, hi = self._limits(maxc, h, t, max_v)
        if not lo < maxc < hi:
            g.note = "the constriction lies at the edge of the window"
            return g
        pvel = lo + int(np.argmax(v[lo:maxc + 1]))
        pvel2 = maxc + int(np.argmax(v[maxc:hi + 1]))
        maxc = pvel + int(np.argmin(v[pvel:pvel2 + 1]))
        # (landmark, search from, to, reference minimum, peak, threshold, take the last crossing)
        searches = (("gons", lo, pvel, lo, pvel, th.gons, False), ("nons", pvel, maxc, maxc, pvel, th.nons, True),
                    ("noffs", maxc, pvel2, maxc, pvel2, th.noffs, False),
                    ("goffs", pvel2, hi, hi, pvel2, th.goffs, True))
        found = {"pvel": pvel, "maxc": maxc, "pvel2": pvel2}
        for name, a, b, ref, peak, frac, last in searches:
            k = np.flatnonzero(v[a:b + 1] - v[ref] > frac * (v[peak] - v[ref]))
            if not len(k):
                g.note = f"no {name}: the velocity never crosses its {frac:.0%} threshold"
                return g
            found[name] = a + int(k[-1] if last else k[0])
        self._fill(g, {k: found[k] for k in LANDMARKS})
        return g

    def _limits(self, maxc: int, h: int, t: int, max_v: float) -> tuple[int, int]:
        """Step 3: the nearest minima before / after ``maxc`` whose velocity range exceeds the peak
        thresholds (else the window's ends), clipped to the window ``[h, t]``."""
        minima, fv, th = self.minima, self.fv, self.thresholds
        n = int(np.searchsorted(minima, maxc))
        lo, hi = h, t
        for nn in range(n - 1, -1, -1):
            seg = fv[int(minima[nn]):maxc + 1]
            if seg.max() - seg.min() > th.onset_peak * max_v:
                lo = int(minima[nn])
                break
        for nn in range(n + 1, len(minima)):
            seg = fv[maxc:int(minima[nn]) + 1]
            if seg.max() - seg.min() > th.offset_peak * max_v:
                hi = int(minima[nn])
                break
        return max(lo, h), min(hi, t)

    def _is_extremum(self, m: int, h: int, t: int, max_v: float) -> bool:
        """Whether the signal at candidate ``m`` is below (``min``) / above (``max``) its values at the two
        velocity peaks of the gesture around it: a closure of a distance, a raising of a height."""
        lo, hi = self._limits(m, h, t, max_v)
        if not lo < m < hi:
            return False
        x, v = self.signal.values[:, 0], self.v
        a, b = x[lo + int(np.argmax(v[lo:m + 1]))], x[m + int(np.argmax(v[m:hi + 1]))]
        return bool(x[m] < min(a, b)) if self.extremum == "min" else bool(x[m] > max(a, b))

    def _fill(self, g: Gesture, idx: dict[str, int]) -> None:
        vals = self.signal.values
        g.index = idx
        g.time = {k: float(self.times[i]) for k, i in idx.items()}
        g.position = {k: vals[i].copy() for k, i in idx.items()}
        g.speed = {k: float(self.speed[i]) for k, i in idx.items()}
        g.peak_displacement = float(np.linalg.norm(vals[idx["maxc"]] - vals[idx["gons"]]))
        g.peak_displacement2 = float(np.linalg.norm(vals[idx["goffs"]] - vals[idx["maxc"]]))
        g.invalid_samples = int((~self.valid[idx["gons"]:idx["goffs"] + 1]).sum())
        if g.invalid_samples:
            g.note = f"{g.invalid_samples} invalid samples inside the gesture (bridged for the search)"


def find_gesture(signal: TrackSignal, window: tuple[float, float], anchor: float | None = None, *,
                 thresholds: Thresholds | None = None, smooth: float | None = 0.2) -> Gesture:
    """One gesture in ``window`` (see :class:`GestureFinder`; build one finder for many windows)."""
    return GestureFinder(signal, thresholds, smooth).find(window, anchor)


def gestures_for_labels(finder: GestureFinder, labels: Iterable[Label], *, match: str | None = None,
                        pad_s: float = 0.1, offset_s: float = 0.0) -> list[Gesture]:
    """One gesture per label interval whose text matches ``match`` (a regex, ``re.search``; None = all).

    Each interval (on the audio clock: EMA time = label time − ``offset_s``) is
    searched padded by ``pad_s`` on both sides, since gestures start before their
    acoustic segment; the maximum constriction must lie inside the interval itself.
    """
    if pad_s < 0 or not np.isfinite(pad_s):
        raise SettingsError(f"pad must be a non-negative number of seconds, got {pad_s!r}")
    try:
        pattern = None if match is None else re.compile(match)
    except re.error as exc:
        raise SettingsError(f"--label-match {match!r} is not a regular expression: {exc}") from None
    out = []
    for lab in labels:
        if pattern is not None and not pattern.search(lab.text):
            continue
        a, b = lab.start_s - offset_s, lab.end_s - offset_s
        if not b > a:
            continue  # point labels mark no interval
        g = finder.find((a - pad_s, b + pad_s), label=lab.text, maxc_window=(a, b))
        g.label_interval = (a, b)
        out.append(g)
    return out


# ----------------------------------------------------------------------------- tables


# ----------------------------------------------------------------------------- plot
