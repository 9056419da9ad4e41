"""The ``Recording``: one in-memory EMA recording that every reader produces.

Canonical axes, whatever the source device: x = the subject's left,
y = towards the back of the head, z = up, all in millimetres.  This is
Blender's character convention (the face looks along -Y), so the rig builder
only has to scale by 0.001 to get metres.

Arrays:

* ``times``        ``(F,)`` float64, seconds
* ``positions``    ``(F, C, 3)`` float64, mm; NaN where a coil was not tracked
* ``orientations`` ``(F, C, 3)`` float64 unit coil axes, or ``None`` for
  position-only or midsagittal (2-D) data
* ``valid``        ``(F, C)`` bool; a sample with a non-finite position is never valid

``meta`` holds what the source file said (header fields, units found) and, under
``meta["extra"]``, per-coil channels such as Carstens ``rms`` as ``(F, C)`` arrays.
``meta["dimensions"]`` is 2 for midsagittal data (MOCHA-TIMIT), where x is 0.
"""

from __future__ import annotations

import copy
import dataclasses
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from .errors import NoSuchNameError, SettingsError

__all__ = ["Recording", "finite_rows"]

#: meta keys that hold lists of coil names and follow select()/rename().
_COIL_LIST_KEYS = ("inactive_channels", "empty_sensors")


def finite_rows(a: np.ndarray) -> np.ndarray:
    """``np.isfinite(a).all(axis=-1)``, one column at a time (numpy reduces a short last axis slowly)."""
    out = np.isfinite(a[..., 0])
    for k in range(1, a.shape[-1]):
        out &= np.isfinite(a[..., k])
    return out


@dataclasses.dataclass(eq=False)
class Recording:
    """EMA coil trajectories in canonical head axes (mm, seconds)."""

    coils: tuple[str, ...]
    times: np.ndarray
    positions: np.ndarray
    orientations: np.ndarray | None
    valid: np.ndarray
    sample_rate: float
    source: str = "unknown"
    meta: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        self._check(finite=True)

    @classmethod
    def from_checked_arrays(cls, **fields: Any) -> Recording:
        """The Recording the constructor builds, for a reader whose ``valid`` already excludes every sample
        with a non-finite position or axis (float64 arrays of the right shapes): the other checks run, the two
        passes over the arrays that would find the same samples again do not.
        """
        rec = cls.__new__(cls)
        for f in dataclasses.fields(cls):
            if f.name in fields:
                setattr(rec, f.name, fields.pop(f.name))
            elif f.default is not dataclasses.MISSING:
                setattr(rec, f.name, f.default)
            elif f.default_factory is not dataclasses.MISSING:
                setattr(rec, f.name, f.default_factory())
            else:
                raise TypeError(f"Recording field {f.name!r} is required")
        if fields:
            raise TypeError(f"unknown Recording fields {sorted(fields)}")
        rec._check(finite=False)
        return rec

    def _check(self, finite: bool) -> None:
        self.coils = tuple(str(c) for c in self.coils)
        if len(set(self.coils)) != len(self.coils):
            dupes = sorted(c for c, k in Counter(self.coils).items() if k > 1)
            raise SettingsError(f"coil names must be unique, repeated: {dupes}")
        n_coils = len(self.coils)

        times = np.asarray(self.times, dtype=np.float64)
        if times.ndim != 1:
            raise SettingsError(f"times must be 1-D (F,), got shape {times.shape}")
        n_frames = times.shape[0]

        positions = np.asarray(self.positions, dtype=np.float64)
        if positions.shape != (n_frames, n_coils, 3):
            raise SettingsError(
                f"positions must have shape (F, C, 3) = ({n_frames}, {n_coils}, 3), "
                f"got {positions.shape}"
            )
        if self.orientations is not None:
            orientations = np.asarray(self.orientations, dtype=np.float64)
            if orientations.shape != (n_frames, n_coils, 3):
                raise SettingsError(
                    f"orientations must have shape (F, C, 3) = ({n_frames}, {n_coils}, 3) "
                    f"or be None, got {orientations.shape}"
                )
        else:
            orientations = None

        valid = np.asarray(self.valid)
        if valid.shape != (n_frames, n_coils):
            raise SettingsError(f"valid must have shape (F, C) = ({n_frames}, {n_coils}), got {valid.shape}")
        if valid.dtype != np.bool_:
            raise SettingsError(f"valid must be a boolean array, got dtype {valid.dtype}")
        if finite:
            valid = valid & finite_rows(positions)
            if orientations is not None:
                valid &= finite_rows(orientations)

        rate = float(self.sample_rate)
        if not np.isfinite(rate) or rate <= 0:
            raise SettingsError(f"sample_rate must be a positive number of Hz, got {self.sample_rate!r}")
        if n_frames > 1 and not np.all(np.diff(times) > 0):
            raise SettingsError("times must be strictly increasing")

        self.times = times
        self.positions = positions
        self.orientations = orientations
        self.valid = valid
        self.sample_rate = rate
        self.source = str(self.source)
        self.meta = dict(self.meta)

    # ------------------------------------------------------------------ sizes
    @property
    def n_frames(self) -> int:
        return int(self.times.shape[0])

    @property
    def n_coils(self) -> int:
        return len(self.coils)

    @property
    def duration_s(self) -> float:
        """Time from the first to the last sample plus one sample period."""
        if self.n_frames == 0:
            return 0.0
        return float(self.times[-1] - self.times[0]) + 1.0 / self.sample_rate

    @property
    def has_orientation(self) -> bool:
        return self.orientations is not None

    @property
    def dimensions(self) -> int:
        """3 for full 3-D data, 2 for midsagittal data (x is then always 0)."""
        return int(self.meta.get("dimensions", 3))

    @property
    def extra(self) -> dict[str, np.ndarray]:
        """Per-coil extra channels, e.g. ``extra["rms"]`` of shape (F, C)."""
        return self.meta.setdefault("extra", {})

    def invalid_fraction(self) -> dict[str, float]:
        """Share of samples per coil that are not valid (0 … 1)."""
        if self.n_frames == 0:
            return {c: 0.0 for c in self.coils}
        frac = 1.0 - self.valid.mean(axis=0)
        return {c: float(f) for c, f in zip(self.coils, frac, strict=True)}

    def summary(self) -> dict[str, Any]:
        """Plain-data description (JSON-ready): format, rate, frames, coils, units, gaps."""
        return {
            "format": self.source,
            "sample_rate_hz": self.sample_rate,
            "frames": self.n_frames,
            "duration_s": round(self.duration_s, 6),
            "coils": list(self.coils),
            "units": "mm",
            "source_units": self.meta.get("units", "mm"),
            "dimensions": self.dimensions,
            "has_orientation": self.has_orientation,
            "invalid_fraction": {c: round(f, 6) for c, f in self.invalid_fraction().items()},
        }

    # ----------------------------------------------------------------- access
    def index(self, coil: str) -> int:
        """Column of ``coil``; KeyError listing the available coils otherwise."""
        try:
            return self.coils.index(coil)
        except ValueError:
            raise NoSuchNameError(f"no coil {coil!r}; coils are {list(self.coils)}") from None

    def position(self, coil: str) -> np.ndarray:
        """``(F, 3)`` trajectory of one coil in mm."""
        return self.positions[:, self.index(coil)]

    def orientation(self, coil: str) -> np.ndarray | None:
        if self.orientations is None:
            return None
        return self.orientations[:, self.index(coil)]

    # ---------------------------------------------------------------- helpers
    def replace(self, **changes: Any) -> Recording:
        """A new Recording with some fields replaced (validated again)."""
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        fields["meta"] = copy.deepcopy(self.meta) if "meta" not in changes else changes.pop("meta")
        fields.update(changes)
        return Recording(**fields)

    def select(self, coils: Iterable[str]) -> Recording:
        """Only the named coils, in the given order."""
        names = list(coils)
        idx = [self.index(c) for c in names]
        meta = copy.deepcopy(self.meta)
        if "extra" in meta:
            meta["extra"] = {k: np.asarray(v)[:, idx] for k, v in meta["extra"].items()}
        for key in _COIL_LIST_KEYS:
            if key in meta:
                meta[key] = [c for c in meta[key] if c in names]
        return self.replace(
            coils=tuple(names),
            positions=self.positions[:, idx],
            orientations=None if self.orientations is None else self.orientations[:, idx],
            valid=self.valid[:, idx],
            meta=meta,
        )

    def frames(self, frame_slice: slice | Sequence[int] | np.ndarray) -> Recording:
        """The frames picked by a slice, an index array or a boolean mask."""
        sel = frame_slice
        meta = copy.deepcopy(self.meta)
        if "extra" in meta:
            meta["extra"] = {k: np.asarray(v)[sel] for k, v in meta["extra"].items()}
        return self.replace(
            times=self.times[sel],
            positions=self.positions[sel],
            orientations=None if self.orientations is None else self.orientations[sel],
            valid=self.valid[sel],
            meta=meta,
        )

    def time_slice(self, start_s: float | None = None, end_s: float | None = None) -> Recording:
        """Frames with ``start_s <= t < end_s`` (either bound may be None)."""
        mask = np.ones(self.n_frames, dtype=bool)
        if start_s is not None:
            mask &= self.times >= start_s
        if end_s is not None:
            mask &= self.times < end_s
        return self.frames(mask)

    def rename(self, mapping: Mapping[str, str]) -> Recording:
        """Rename coils; names not in ``mapping`` are kept."""
        unknown = [k for k in mapping if k not in self.coils]
        if unknown:
            raise NoSuchNameError(f"cannot rename unknown coils {unknown}; coils are {list(self.coils)}")
        meta = copy.deepcopy(self.meta)
        for key in _COIL_LIST_KEYS:
            if key in meta:
                meta[key] = [mapping.get(c, c) for c in meta[key]]
        return self.replace(coils=tuple(mapping.get(c, c) for c in self.coils), meta=meta)

    def __repr__(self) -> str:
        return (
            f"Recording(source={self.source!r}, coils={list(self.coils)}, frames={self.n_frames}, "
            f"sample_rate={self.sample_rate:g} Hz, duration={self.duration_s:.3f} s, "
            f"orientation={'yes' if self.has_orientation else 'no'})"
        )
