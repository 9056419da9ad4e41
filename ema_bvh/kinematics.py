"""Kinematic signals of a Recording: velocity, speed, acceleration, distances, jaw opening, palate distance.

Units: positions and distances mm, velocities mm/s, accelerations mm/s².
Invalid samples stay invalid: every signal is NaN where its inputs are.

**Differentiator.** Velocities are central differences on the sample times,
``v[i] = (p[i+1] - p[i-1]) / (t[i+1] - t[i-1])`` (what MVIEW's ``lp_findgest``
uses; on uniform samples identical to ``np.gradient``), taken inside each valid
run only: at the first and last sample of a run the one-sided difference with
its one valid neighbour is used, and a sample with no valid neighbour has no
velocity (NaN).  So nothing is differentiated across a gap.  Acceleration is the
same differentiator applied to the velocity.  Differences amplify noise, so
positions are low-passed first: :func:`compute_signals` (and the ``ema-rig
kinematics`` / ``landmarks`` commands) run :func:`~.processing.lowpass` (zero-phase
5th-order Butterworth, per valid run) at ``filter_hz`` = 20 Hz unless told otherwise.

**Signal specs** (:func:`parse_signal`), coil names as in the recording:

=================  ==========================================================
``T1`` ``T1.pos``   position, all components (x, y, z; y, z for 2-D data), mm
``T1.x|y|z``        one position component, mm
``T1.vx|vy|vz``     velocity component, mm/s
``T1.speed``        tangential velocity (3-D; 2-D for midsagittal data), mm/s
``T1.speed2d``      tangential velocity in the midsagittal plane (y, z), mm/s
``T1.ax|ay|az``     acceleration component, mm/s²; ``T1.accel`` its magnitude
``T1.palate``       distance to the palate (needs ``palate=``), mm
``jaw.opening``     jaw opening: how far the coil is below its highest
                    (most closed) position along z, mm
``UL-LL``           Euclidean distance between two coils (3-D), mm (lip aperture)
``UL-LL.2d``        the same in the midsagittal plane (y, z), mm
``UL-LL.v``         rate of change of that distance, mm/s
=================  ==========================================================
"""

from __future__ import annotations

import dataclasses
import os
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .atomic import atomic_write
from .errors import SettingsError
from .recording import Recording

__all__ = [
    "Palate",
    "Signal",
    "SignalSpec",
    "acceleration",
    "compute_signal",
    "compute_signals",
    "csv_cell",
    "derivative",
    "distance",
    "jaw_opening",
    "palate_distance",
    "parse_signal",
    "smooth",
    "speed",
    "velocity",
    "write_signals_csv",
]

_AXES = {"x": 0, "y": 1, "z": 2}
_COIL_QUANTITIES = ("pos", "x", "y", "z", "vx", "vy", "vz", "speed", "speed2d", "ax", "ay", "az", "accel",
                    "palate", "opening")
_PAIR_QUANTITIES = ("dist", "2d", "v", "v2d")


# ----------------------------------------------------------------------------- differentiator
def derivative(values: np.ndarray, times: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """d values / dt by central differences within valid runs (see the module docstring).

    ``values`` is ``(F,)`` or ``(F, ..., k)`` with the components last; ``valid``
    has the shape without that last axis (default: where every component is finite).  Returns an array
    shaped like ``values``, NaN where a sample is invalid or has no valid neighbour.
    """
    y = np.asarray(values, dtype=np.float64)
    t = np.asarray(times, dtype=np.float64)
    n = y.shape[0]
    if t.shape != (n,):
        raise SettingsError(f"times must have shape ({n},), got {t.shape}")
    finite = np.isfinite(y) if y.ndim == 1 else np.isfinite(y).all(axis=-1)
    ok = finite if valid is None else np.asarray(valid, dtype=bool) & finite
    if ok.shape != finite.shape:
        raise SettingsError(f"valid must have shape {finite.shape}, got {ok.shape}")
    if n < 2:
        return np.full_like(y, np.nan)
    extra = (slice(None),) + (None,) * (y.ndim - 1)
    out = np.empty_like(y)
    with np.errstate(invalid="ignore"):
        np.divide(y[2:] - y[:-2], (t[2:] - t[:-2])[extra], out=out[1:-1])
        out[0] = (y[1] - y[0]) / (t[1] - t[0])
        out[-1] = (y[-1] - y[-2]) / (t[-1] - t[-2])
    if ok.all():
        return out
    # within valid runs only: one-sided at a run's ends, nothing for a lone valid sample
    prev_ok = np.zeros_like(ok)
    prev_ok[1:] = ok[:-1]
    next_ok = np.zeros_like(ok)
    next_ok[:-1] = ok[1:]
    only_next = ok & next_ok & ~prev_ok
    only_prev = ok & prev_ok & ~next_ok
    with np.errstate(invalid="ignore"):
        forward = (y[1:] - y[:-1]) / (t[1:] - t[:-1])[extra]
    out[~(ok & (prev_ok | next_ok))] = np.nan
    out[:-1][only_next[:-1]] = forward[only_next[:-1]]
    out[1:][only_prev[1:]] = forward[only_prev[1:]]
    return out


def smooth(rec: Recording, filter_hz: float | None = 20.0) -> Recording:
    """Positions low-passed at ``filter_hz`` (zero-phase Butterworth, per valid run); None or 0 = as they are."""
    if not filter_hz:
        return rec
    from .processing import lowpass

    nyquist = rec.sample_rate / 2.0
    if filter_hz >= nyquist:
        raise SettingsError(f"filter {filter_hz:g} Hz is not below the Nyquist frequency {nyquist:g} Hz of "
                         f"this {rec.sample_rate:g} Hz recording")
    return lowpass(rec.replace(orientations=None), filter_hz)


def _coil_positions(rec: Recording, coil: str | None) -> tuple[np.ndarray, np.ndarray]:
    if coil is None:
        return rec.positions, rec.valid
    c = rec.index(coil)
    return rec.positions[:, c], rec.valid[:, c]


def _masked(p: np.ndarray, ok: np.ndarray) -> np.ndarray:
    return np.where(ok[..., None], p, np.nan)


def velocity(rec: Recording, coil: str | None = None) -> np.ndarray:
    """Velocity in mm/s: ``(F, 3)`` for one coil, ``(F, C, 3)`` for all; NaN where undefined."""
    p, ok = _coil_positions(rec, coil)
    return derivative(p, rec.times, ok)


def _dims(rec: Recording, dims: int | None) -> list[int]:
    d = rec.dimensions if dims is None else int(dims)
    if d not in (2, 3):
        raise SettingsError(f"dims must be 2 (midsagittal y, z) or 3, got {dims!r}")
    return [1, 2] if d == 2 else [0, 1, 2]


def speed(rec: Recording, coil: str | None = None, dims: int | None = None) -> np.ndarray:
    """Tangential velocity (mm/s): ``|v|`` over x, y, z, or over y, z with ``dims=2`` (default: the data's)."""
    v = velocity(rec, coil)[..., _dims(rec, dims)]
    return np.sqrt(np.einsum("...i,...i->...", v, v))


def acceleration(rec: Recording, coil: str | None = None) -> np.ndarray:
    """Acceleration in mm/s² (the differentiator applied twice), shaped like :func:`velocity`."""
    return derivative(velocity(rec, coil), rec.times)


def distance(rec: Recording, a: str, b: str, dims: int = 3) -> np.ndarray:
    """Euclidean distance (mm) between coils ``a`` and ``b`` per sample (``dims=2``: in the y-z plane)."""
    pa, oka = _coil_positions(rec, a)
    pb, okb = _coil_positions(rec, b)
    d = (pa - pb)[:, _dims(rec, dims)]
    return np.where(oka & okb, np.linalg.norm(d, axis=-1), np.nan)


def jaw_opening(rec: Recording, coil: str) -> np.ndarray:
    """Jaw opening (mm) from the lower-incisor coil: its height below its highest valid position (z).

    Use head-corrected data: the value is then 0 at the most closed sample and
    grows as the mandible lowers.  (The distance to an upper-incisor coil is the
    spec ``LI-UI``.)
    """
    p, ok = _coil_positions(rec, coil)
    z = np.where(ok, p[:, 2], np.nan)
    if not ok.any():
        return z
    return np.nanmax(z) - z


# ----------------------------------------------------------------------------- palate
@dataclasses.dataclass(frozen=True)
class Palate:
    """A palate as points in mm (canonical axes).

    ``kind`` "contour": an ordered polyline, ``(N, 2)`` (y, z; midsagittal) or
    ``(N, 3)``; distances go to its segments.  ``kind`` "points": an unordered
    cloud (mesh vertices, palate-trace samples); distances go to the nearest point.
    """

    points: np.ndarray
    kind: str = "contour"

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] not in (2, 3) or len(pts) < (2 if self.kind == "contour" else 1):
            raise SettingsError(f"a palate needs (N, 2) or (N, 3) points (N >= 2 for a contour), got shape "
                             f"{pts.shape}")
        if self.kind not in ("contour", "points"):
            raise SettingsError(f"palate kind must be 'contour' or 'points', got {self.kind!r}")
        pts = pts[np.isfinite(pts).all(axis=1)]
        object.__setattr__(self, "points", pts)

    @classmethod
    def from_trace(cls, trace: Recording, coil: str) -> Palate:
        """The valid samples of a palate-trace sweep (one coil run along the palate) as a point cloud."""
        p, ok = _coil_positions(trace, coil)
        if ok.sum() < 1:
            raise SettingsError(f"palate trace coil {coil!r} has no valid sample")
        return cls(p[ok], kind="points")

    @classmethod
    def from_mesh_vertices(cls, vertices: np.ndarray) -> Palate:
        """A maxilla (or palate) mesh's vertices, mm, canonical axes."""
        return cls(np.asarray(vertices, dtype=np.float64), kind="points")


def _segment_distance(q: np.ndarray, poly: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """Distance of points ``q`` (M, d) to the polyline ``poly`` (N, d)."""
    a, b = poly[:-1], poly[1:]
    ab = b - a
    len2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    out = np.empty(len(q))
    for s in range(0, len(q), chunk):
        qq = q[s:s + chunk, None, :]
        u = np.clip(np.einsum("mij,ij->mi", qq - a[None], ab) / len2, 0.0, 1.0)
        near = a[None] + u[..., None] * ab[None]
        out[s:s + chunk] = np.sqrt(((qq - near) ** 2).sum(-1).min(axis=1))
    return out


def palate_distance(rec: Recording, coil: str, palate: Palate | np.ndarray) -> np.ndarray:
    """Distance (mm) of ``coil`` to the palate per sample (NaN where the coil is invalid).

    A 2-column contour is midsagittal (y, z): the coil's y, z are used.  Otherwise
    3-D distances; a point cloud uses a k-d tree (scipy).
    """
    pal = palate if isinstance(palate, Palate) else Palate(np.asarray(palate))
    p, ok = _coil_positions(rec, coil)
    out = np.full(rec.n_frames, np.nan)
    if not ok.any():
        return out
    q = p[ok][:, [1, 2]] if pal.points.shape[1] == 2 else p[ok]
    if pal.kind == "contour":
        out[ok] = _segment_distance(q, pal.points)
    else:
        from .processing import scipy_module

        out[ok] = scipy_module("spatial").cKDTree(pal.points).query(q)[0]
    return out


# ----------------------------------------------------------------------------- specs
@dataclasses.dataclass(frozen=True)
class SignalSpec:
    """A parsed signal spec: ``coils`` (one, or two for a distance) and the ``quantity``."""

    text: str
    coils: tuple[str, ...]
    quantity: str

    @property
    def is_distance(self) -> bool:
        return len(self.coils) == 2


def parse_signal(text: str, coils: Sequence[str]) -> SignalSpec:
    """Parse ``T1.speed``, ``T1.z``, ``UL-LL``, ``UL-LL.2d`` … against the recording's coil names."""
    spec = text.strip()
    names = list(coils)
    if not spec:
        raise SettingsError("empty signal spec")

    def split_pair(term: str) -> tuple[str, ...] | None:
        if term in names:
            return (term,)
        for m in re.finditer("-", term):
            a, b = term[:m.start()], term[m.end():]
            if a in names and b in names:
                return (a, b)
        return None

    term, quantity = spec, None
    found = split_pair(spec)
    if found is None and "." in spec:
        term, quantity = spec.rsplit(".", 1)
        found = split_pair(term)
    if found is None:
        raise SettingsError(f"signal {text!r}: no coil {term!r} (nor a pair A-B of coils); coils are {names}")
    if len(found) == 1:
        quantity = quantity or "pos"
        if quantity not in _COIL_QUANTITIES:
            raise SettingsError(f"signal {text!r}: unknown quantity {quantity!r}; expected one of "
                             f"{', '.join(_COIL_QUANTITIES)}")
    else:
        quantity = quantity or "dist"
        if quantity not in _PAIR_QUANTITIES:
            raise SettingsError(f"signal {text!r}: a coil pair takes {', '.join(_PAIR_QUANTITIES)}, got {quantity!r}")
        if found[0] == found[1]:
            raise SettingsError(f"signal {text!r}: the distance of a coil to itself is always 0")
    return SignalSpec(spec, found, quantity)


@dataclasses.dataclass
class Signal:
    """A computed signal: ``values`` ``(F,)`` or ``(F, k)`` with ``components`` naming the columns."""

    name: str
    values: np.ndarray
    unit: str
    components: tuple[str, ...] = ()

    def columns(self) -> list[tuple[str, np.ndarray]]:
        """``(header, values)`` per CSV column; the header carries the unit: ``T1.x (mm)``."""
        if self.values.ndim == 1:
            return [(f"{self.name} ({self.unit})", self.values)]
        base = self.name[:-4] if self.name.endswith(".pos") else self.name
        return [(f"{base}.{c} ({self.unit})", self.values[:, i]) for i, c in enumerate(self.components)]


def _components(rec: Recording) -> tuple[str, ...]:
    return ("y", "z") if rec.dimensions == 2 else ("x", "y", "z")


def compute_signal(rec: Recording, spec: str | SignalSpec, *, palate: Palate | np.ndarray | None = None
                   ) -> Signal:
    """One signal of ``rec`` as it is (no filtering here: see :func:`compute_signals`)."""
    s = spec if isinstance(spec, SignalSpec) else parse_signal(spec, rec.coils)
    q = s.quantity
    if s.is_distance:
        a, b = s.coils
        if q in ("dist", "2d"):
            return Signal(s.text, distance(rec, a, b, 2 if q == "2d" else 3), "mm")
        d = distance(rec, a, b, 2 if q == "v2d" else 3)
        return Signal(s.text, derivative(d, rec.times), "mm/s")
    coil = s.coils[0]
    p, ok = _coil_positions(rec, coil)
    if q == "pos":
        comps = _components(rec)
        return Signal(s.text, _masked(p, ok)[:, [_AXES[c] for c in comps]], "mm", comps)
    if q in _AXES:
        return Signal(s.text, np.where(ok, p[:, _AXES[q]], np.nan), "mm")
    if q in ("vx", "vy", "vz"):
        return Signal(s.text, velocity(rec, coil)[:, _AXES[q[1]]], "mm/s")
    if q in ("speed", "speed2d"):
        return Signal(s.text, speed(rec, coil, 2 if q == "speed2d" else None), "mm/s")
    if q in ("ax", "ay", "az"):
        return Signal(s.text, acceleration(rec, coil)[:, _AXES[q[1]]], "mm/s^2")
    if q == "accel":
        acc = acceleration(rec, coil)[:, _dims(rec, None)]
        return Signal(s.text, np.linalg.norm(acc, axis=-1), "mm/s^2")
    if q == "palate":
        if palate is None:
            raise SettingsError(f"signal {s.text!r} needs a palate (a contour, a palate trace or a mesh)")
        return Signal(s.text, palate_distance(rec, coil, palate), "mm")
    if q == "opening":
        return Signal(s.text, jaw_opening(rec, coil), "mm")
    raise AssertionError(q)  # pragma: no cover - parse_signal checked it


def compute_signals(rec: Recording, specs: Sequence[str] | str, *, filter_hz: float | None = 20.0,
                    palate: Palate | np.ndarray | None = None) -> list[Signal]:
    """Signals for a comma-separated string or list of specs, on positions low-passed at ``filter_hz``."""
    texts = [t.strip() for t in specs.split(",")] if isinstance(specs, str) else [str(t).strip() for t in specs]
    texts = [t for t in texts if t]
    if not texts:
        raise SettingsError("no signals given (e.g. T1.speed,UL-LL)")
    parsed = [parse_signal(t, rec.coils) for t in texts]  # every spec checked before any work
    src = smooth(rec, filter_hz)
    return [compute_signal(src, s, palate=palate) for s in parsed]


def csv_cell(v: object, seconds: bool = False) -> str:
    """One CSV cell: empty for None/NaN, times to the microsecond, other numbers to 6 digits, text quoted."""
    if v is None:
        return ""
    if isinstance(v, (float, np.floating)):
        return "" if not np.isfinite(v) else (f"{v:.6f}" if seconds else f"{v:.6g}")
    text = str(v)
    return '"' + text.replace('"', '""') + '"' if any(ch in text for ch in ',"\n\r') else text


def write_signals_csv(path: str | os.PathLike, rec: Recording, signals: Sequence[Signal]) -> Path:
    """One row per sample: ``time (s)`` then every signal's columns (units in the header); NaN → empty cell."""
    cols = [("time (s)", rec.times)]
    for sig in signals:
        cols.extend(sig.columns())
    data = np.column_stack([c[1] for c in cols]) if cols else np.zeros((0, 0))
    header = ",".join(csv_cell(c[0]) for c in cols)
    p = Path(path)
    with atomic_write(p, "w") as fh:
        fh.write(header + "\n")
        for row in data:
            fh.write(",".join([csv_cell(row[0], seconds=True), *(csv_cell(v) for v in row[1:])]) + "\n")
    return p
