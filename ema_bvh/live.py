"""Live EMA over Lab Streaming Layer (LSL): the stream layout and sample blocks both sides share.

The receiving side (inlet, live head correction, recorder) is :mod:`.live_inlet`, the replay of a
recording as an outlet :mod:`.live_outlet`.  The stream convention (shared by
:func:`.live_outlet.stream_recording` and :class:`.live_inlet.LiveSource`):
one float32 channel per value, labelled ``<coil>_x``, ``<coil>_y``, ``<coil>_z``
(canonical axes, unit ``millimeters``; NaN for an invalid sample) and, where
the recording has coil axes, ``<coil>_ox``, ``<coil>_oy``, ``<coil>_oz`` (unit
``normalized``), described in the stream's metadata as
``desc/channels/channel/{label, unit, type}``.  A device that sends other
labels or units is read through a layout file (:meth:`StreamLayout.from_file`).

Samples are read in blocks (``pull_chunk`` into numpy, no per-sample Python) and
come back as :class:`LiveBlock` arrays.  Head correction and occlusal alignment
run live with the very functions used on files (:func:`.headcorr.head_correct`
with the reference configuration fixed by a bind recording, then
:func:`.headcorr.apply_transform` with the occlusal matrix of that recording):
see :class:`.live_inlet.LiveCorrector`.  :class:`.live_inlet.LiveRecorder` keeps every sample with its
LSL timestamp and writes an EST file that :func:`.readers.read_recording` opens.

``pylsl`` is imported only when a stream is opened; without it a
:class:`LiveError` says how to install it.  No bpy here.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .errors import EmaError
from .recording import Recording

__all__ = ["AXIS_SUFFIXES", "DEFAULT_TYPE", "LiveBlock", "LiveError", "StreamLayout", "StreamLost", "lsl_error_type",
           "pylsl_module"]

#: LSL stream type of ``ema-rig stream`` and the default type a :class:`LiveSource` looks for.
DEFAULT_TYPE = "EMA"
#: Unit names accepted in channel metadata and layout files → millimetres per unit.
UNITS_MM = {"mm": 1.0, "millimeters": 1.0, "millimetres": 1.0, "millimeter": 1.0, "cm": 10.0,
            "centimeters": 10.0, "centimetres": 10.0, "m": 1000.0, "meters": 1000.0, "metres": 1000.0,
            "0.01mm": 0.01}
_POS = ("x", "y", "z")
AXIS_SUFFIXES = ("ox", "oy", "oz")  # the channel-name endings of a coil axis


class LiveError(EmaError, RuntimeError):
    """A stream could not be found, opened or understood; the message names it and says why."""


class StreamLost(LiveError):
    """The stream's source went away (the device stopped or the network broke)."""


def pylsl_module():
    """The pylsl module, or a LiveError that says how to install it."""
    try:
        import pylsl
    except ImportError as exc:  # pragma: no cover - pylsl is part of the live/test extras
        raise LiveError("live EMA needs the pylsl package: pip install pylsl (the Blender extension "
                        "bundles it)") from exc
    except OSError as exc:  # pragma: no cover - the wheel's liblsl could not be loaded
        raise LiveError(f"pylsl is installed but its liblsl does not load: {exc}") from exc
    return pylsl


def lsl_error_type(name: str) -> type[BaseException]:
    """pylsl's ``LostError`` / ``TimeoutError`` (in pylsl.util since 1.16, at the top level before)."""
    pylsl = pylsl_module()
    try:
        from pylsl import util
    except ImportError:  # pragma: no cover - older pylsl
        util = pylsl
    return getattr(util, name, None) or getattr(pylsl, name)


# ----------------------------------------------------------------------------- layout
@dataclasses.dataclass(frozen=True, eq=False)
class StreamLayout:
    """Which stream channels hold each coil's position (and axis), and the position unit."""

    coils: tuple[str, ...]
    position: np.ndarray  # (C, 3) channel index of x, y, z
    orientation: np.ndarray | None  # (C, 3) channel index of ox, oy, oz, or None
    n_channels: int
    scale: float = 1.0  # mm per stream unit
    source: str = "stream"

    @classmethod
    def for_coils(cls, coils: Sequence[str], orientation: bool = False) -> StreamLayout:
        """The layout ``ema-rig stream`` sends: per coil x, y, z then (with axes) ox, oy, oz."""
        per = 6 if orientation else 3
        idx = np.arange(len(coils) * per).reshape(len(coils), per)
        return cls(coils=tuple(coils), position=idx[:, :3], orientation=idx[:, 3:] if orientation else None,
                   n_channels=len(coils) * per, source="ema-rig")

    @classmethod
    def from_labels(cls, labels: Sequence[str], units: Sequence[str | None] | str | None = None,
                    source: str = "stream") -> StreamLayout:
        """Layout from channel labels ``<coil>_x|y|z[|ox|oy|oz]``; other channels are ignored.

        ``units``: one unit for all position channels or one per channel (None = mm).
        """
        labels = [str(s).strip() for s in labels]
        per_channel = [units] * len(labels) if units is None or isinstance(units, str) else list(units)
        if len(per_channel) != len(labels):
            raise LiveError(f"{source}: {len(per_channel)} units for {len(labels)} channels")
        found: dict[str, dict[str, int]] = {}
        for i, label in enumerate(labels):
            coil, sep, comp = label.rpartition("_")
            if sep and coil and comp.lower() in _POS + AXIS_SUFFIXES:
                slot = found.setdefault(coil, {})
                if comp.lower() in slot:
                    raise LiveError(f"{source}: two channels give {coil}_{comp.lower()}")
                slot[comp.lower()] = i
        coils = [c for c, s in found.items() if any(k in s for k in _POS)]
        if not coils:
            raise LiveError(f"{source}: no <coil>_x/_y/_z channels among the labels {labels[:12]}")
        for c in coils:
            missing = [f"{c}_{k}" for k in _POS if k not in found[c]]
            if missing:
                raise LiveError(f"{source}: coil {c} has no channel {', '.join(missing)}")
        with_axes = [c for c in coils if any(k in found[c] for k in AXIS_SUFFIXES)]
        if with_axes and len(with_axes) != len(coils):
            raise LiveError(f"{source}: only some coils have ox/oy/oz channels ({', '.join(with_axes)})")
        for c in with_axes:
            missing = [f"{c}_{k}" for k in AXIS_SUFFIXES if k not in found[c]]
            if missing:
                raise LiveError(f"{source}: coil {c} has no channel {', '.join(missing)}")
        pos = np.array([[found[c][k] for k in _POS] for c in coils], dtype=np.intp)
        ori = np.array([[found[c][k] for k in AXIS_SUFFIXES] for c in coils], dtype=np.intp) if with_axes else None
        pos_units = {(per_channel[i] or "mm").strip().lower() for i in pos.ravel()}
        bad = sorted(u for u in pos_units if u not in UNITS_MM)
        if bad:
            raise LiveError(f"{source}: unknown position unit {bad[0]!r}; expected one of {sorted(UNITS_MM)}")
        scales = {UNITS_MM[u] for u in pos_units}
        if len(scales) > 1:
            raise LiveError(f"{source}: position channels in several units {sorted(pos_units)}")
        return cls(coils=tuple(coils), position=pos, orientation=ori, n_channels=len(labels),
                   scale=scales.pop(), source=source)

    @classmethod
    def from_file(cls, path: str | os.PathLike) -> StreamLayout:
        """A layout file (TOML or JSON): ``labels = [...]`` in stream order, or ``coils = [...]``
        with ``orientation = true|false`` (the ``ema-rig stream`` order); ``units`` (default "mm")."""
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
            data = json.loads(text) if p.suffix.lower() == ".json" else tomllib.loads(text)
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise LiveError(f"{p}: cannot read the layout file ({exc})") from None
        units = data.get("units", "mm")
        if not isinstance(units, str):
            raise LiveError(f"{p}: units must be a string such as \"mm\"")
        if "labels" in data:
            labels = data["labels"]
        elif "coils" in data:
            coils = [str(c) for c in data["coils"]]
            comps = _POS + (AXIS_SUFFIXES if data.get("orientation", False) else ())
            labels = [f"{c}_{k}" for c in coils for k in comps]
        else:
            raise LiveError(f"{p}: a layout file lists labels = [...] or coils = [...]")
        if not isinstance(labels, list) or not all(isinstance(s, str) for s in labels):
            raise LiveError(f"{p}: labels must be a list of channel names")
        return cls.from_labels(labels, units, source=str(p))

    def labels(self) -> list[str]:
        """Channel labels in stream order (for a layout made by :meth:`for_coils`)."""
        out = [""] * self.n_channels
        for c, coil in enumerate(self.coils):
            for k, comp in enumerate(_POS):
                out[self.position[c, k]] = f"{coil}_{comp}"
            if self.orientation is not None:
                for k, comp in enumerate(AXIS_SUFFIXES):
                    out[self.orientation[c, k]] = f"{coil}_{comp}"
        return out

    def encode(self, positions: np.ndarray, orientations: np.ndarray | None, valid: np.ndarray) -> np.ndarray:
        """(F, n_channels) float32 stream values: mm, NaN where a sample is not valid."""
        out = np.full((positions.shape[0], self.n_channels), np.nan, dtype=np.float32)
        pos = np.where(valid[..., None], positions, np.nan) / self.scale
        out[:, self.position.ravel()] = pos.reshape(len(pos), -1)
        if self.orientation is not None and orientations is not None:
            ori = np.where(valid[..., None], orientations, np.nan)
            out[:, self.orientation.ravel()] = ori.reshape(len(ori), -1)
        return out

    def decode(self, values: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """(positions mm (N, C, 3), orientations (N, C, 3) or None, valid (N, C)) from stream values."""
        v = np.asarray(values, dtype=np.float64)
        pos = v[:, self.position]
        if self.scale != 1.0:
            pos *= self.scale
        valid = np.isfinite(pos).all(axis=-1)
        ori = None
        if self.orientation is not None:
            ori = v[:, self.orientation]
            with np.errstate(invalid="ignore", divide="ignore"):
                ori /= np.linalg.norm(ori, axis=-1, keepdims=True)
            valid &= np.isfinite(ori).all(axis=-1)
        return pos, ori, valid


# ----------------------------------------------------------------------------- blocks
@dataclasses.dataclass(eq=False)
class LiveBlock:
    """Consecutive samples: LSL ``times`` (N,) s, ``positions`` (N, C, 3) mm, ``orientations``, ``valid`` (N, C)."""

    times: np.ndarray
    positions: np.ndarray
    orientations: np.ndarray | None
    valid: np.ndarray

    def __len__(self) -> int:
        return int(self.times.shape[0])

    def as_recording(self, coils: Sequence[str], sample_rate: float, **meta: Any) -> Recording:
        return Recording(coils=tuple(coils), times=self.times, positions=self.positions,
                         orientations=self.orientations, valid=self.valid, sample_rate=sample_rate,
                         source="lsl", meta=dict(meta))

    @classmethod
    def from_recording(cls, rec: Recording) -> LiveBlock:
        return cls(times=rec.times, positions=rec.positions, orientations=rec.orientations, valid=rec.valid)

    @classmethod
    def concat(cls, blocks: Sequence[LiveBlock]) -> LiveBlock:
        ori = None if not blocks or blocks[0].orientations is None else np.concatenate(
            [b.orientations for b in blocks])
        return cls(times=np.concatenate([b.times for b in blocks]),
                   positions=np.concatenate([b.positions for b in blocks]), orientations=ori,
                   valid=np.concatenate([b.valid for b in blocks]))


# ----------------------------------------------------------------------------- outlet (replay)


# ----------------------------------------------------------------------------- inlet


# ----------------------------------------------------------------------------- live correction


# ----------------------------------------------------------------------------- recorder


