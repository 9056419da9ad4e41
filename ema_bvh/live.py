"""Live EMA over Lab Streaming Layer (LSL): stream layout, inlet, live head correction, recorder and replay.

The stream convention (shared by :func:`stream_recording` and :class:`LiveSource`):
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
see :class:`LiveCorrector`.  :class:`LiveRecorder` keeps every sample with its
LSL timestamp and writes an EST file that :func:`.readers.read_recording` opens.

``pylsl`` is imported only when a stream is opened; without it a
:class:`LiveError` says how to install it.  No bpy here.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import threading
import time
import tomllib
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .errors import EmaError, SettingsError
from .recording import Recording

__all__ = ["DEFAULT_TYPE", "LiveBlock", "LiveCorrector", "LiveError", "LiveRecorder", "LiveSource",
           "StreamLayout", "StreamLost", "replaying", "stream_info", "stream_recording"]

#: LSL stream type of ``ema-rig stream`` and the default type a :class:`LiveSource` looks for.
DEFAULT_TYPE = "EMA"
#: Unit names accepted in channel metadata and layout files → millimetres per unit.
UNITS_MM = {"mm": 1.0, "millimeters": 1.0, "millimetres": 1.0, "millimeter": 1.0, "cm": 10.0,
            "centimeters": 10.0, "centimetres": 10.0, "m": 1000.0, "meters": 1000.0, "metres": 1000.0,
            "0.01mm": 0.01}
_POS = ("x", "y", "z")
_ORI = ("ox", "oy", "oz")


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


def _lsl_error(name: str) -> type[BaseException]:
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
            if sep and coil and comp.lower() in _POS + _ORI:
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
        with_axes = [c for c in coils if any(k in found[c] for k in _ORI)]
        if with_axes and len(with_axes) != len(coils):
            raise LiveError(f"{source}: only some coils have ox/oy/oz channels ({', '.join(with_axes)})")
        for c in with_axes:
            missing = [f"{c}_{k}" for k in _ORI if k not in found[c]]
            if missing:
                raise LiveError(f"{source}: coil {c} has no channel {', '.join(missing)}")
        pos = np.array([[found[c][k] for k in _POS] for c in coils], dtype=np.intp)
        ori = np.array([[found[c][k] for k in _ORI] for c in coils], dtype=np.intp) if with_axes else None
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
            comps = _POS + (_ORI if data.get("orientation", False) else ())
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
                for k, comp in enumerate(_ORI):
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
def stream_info(layout: StreamLayout, name: str, sample_rate: float, *, stream_type: str = DEFAULT_TYPE,
                source_id: str = "", recording: str = "") -> Any:
    """The pylsl ``StreamInfo`` of an EMA stream, channels described under ``desc/channels``."""
    pylsl = pylsl_module()
    info = pylsl.StreamInfo(name, stream_type, layout.n_channels, float(sample_rate), pylsl.cf_float32,
                            source_id or f"ema-rig:{name}")
    channels = info.desc().append_child("channels")
    for label in layout.labels():
        is_axis = label.rpartition("_")[2] in _ORI
        ch = channels.append_child("channel")
        ch.append_child_value("label", label)
        ch.append_child_value("unit", "normalized" if is_axis else "millimeters")
        ch.append_child_value("type", "Orientation" if is_axis else "Position")
        ch.append_child_value("coil", label.rpartition("_")[0])
    ema = info.desc().append_child("ema")
    ema.append_child_value("axes", "x=left, y=back, z=up")
    ema.append_child_value("recording", recording)
    info.desc().append_child("acquisition").append_child_value("manufacturer", "ema-rig")
    return info


def stream_recording(rec: Recording, name: str = "ema-rig", *, stream_type: str = DEFAULT_TYPE,
                     speed: float = 1.0, loop: bool = False, stop: threading.Event | None = None,
                     wait_for_consumer: float | None = None, on_ready: Callable[[Any], None] | None = None,
                     source_id: str = "", linger: float = 1.0) -> int:
    """Replay ``rec`` as an LSL outlet at its real rate (times ``speed``); return the samples pushed.

    Each sample leaves when its time has come and carries its own timestamp
    (``local_clock`` at the start + its time in the recording / ``speed``), so
    the receiver sees the recording's timing.  ``loop`` starts over after the
    last sample until ``stop`` is set.  ``wait_for_consumer`` seconds: first
    wait for an inlet (LiveError if none comes), so that nothing is sent into
    the void.  ``on_ready(outlet)`` is called once the outlet exists; after the
    last sample (or ``stop``) the outlet stays ``linger`` seconds, so that what was pushed arrives.
    """
    if not (np.isfinite(speed) and speed > 0):
        raise SettingsError(f"speed must be a positive factor, got {speed!r}")
    if rec.n_frames == 0:
        raise SettingsError("the recording has no samples to stream")
    pylsl = pylsl_module()
    layout = StreamLayout.for_coils(rec.coils, rec.orientations is not None)
    values = layout.encode(rec.positions, rec.orientations, rec.valid)
    rel = (rec.times - rec.times[0]) / speed
    period = rec.duration_s / speed
    info = stream_info(layout, name, rec.sample_rate * speed, stream_type=stream_type, source_id=source_id,
                       recording=str(rec.meta.get("name", "")))
    outlet = pylsl.StreamOutlet(info, chunk_size=0, max_buffered=360)
    try:
        if on_ready is not None:
            on_ready(outlet)
        if wait_for_consumer is not None and not outlet.wait_for_consumers(wait_for_consumer):
            raise LiveError(f"stream {name!r}: no receiver connected within {wait_for_consumer:g} s")
        stop = stop or threading.Event()
        pushed, lap = 0, 0
        t0 = pylsl.local_clock()
        while not stop.is_set():
            start = t0 + lap * period
            k = 0
            while k < rec.n_frames and not stop.is_set():
                now = pylsl.local_clock()
                due = int(np.searchsorted(rel, now - start, side="right"))
                if due > k:
                    outlet.push_chunk(values[k:due], (start + rel[k:due]).tolist())
                    pushed += due - k
                    k = due
                if k < rec.n_frames:
                    wait = start + rel[k] - pylsl.local_clock()
                    if wait > 0:
                        stop.wait(min(wait, 0.05))
            if not loop:
                break
            lap += 1
        time.sleep(linger)  # let the last samples reach the receivers before the outlet goes, stopped or not
        return pushed
    finally:
        del outlet


@contextlib.contextmanager
def replaying(rec: Recording, name: str, *, speed: float = 1.0, wait_for_consumer: float | None = 10.0,
              join_s: float = 15.0) -> Iterator[threading.Thread]:
    """Replay ``rec`` as an LSL outlet (:func:`stream_recording`) in a background thread while the block runs,
    e.g. to try live mode without an articulograph; on leaving the block the replay stops and the thread is
    joined (for up to ``join_s`` seconds; the thread is yielded, so a caller can check that it ended)."""
    stop = threading.Event()
    thread = threading.Thread(target=stream_recording, args=(rec, name), daemon=True,
                              kwargs={"stop": stop, "wait_for_consumer": wait_for_consumer, "speed": speed})
    thread.start()
    try:
        yield thread
    finally:
        stop.set()
        thread.join(join_s)


# ----------------------------------------------------------------------------- inlet
class LiveSource:
    """An LSL inlet on an EMA stream, found by name and/or type; :meth:`pull` returns :class:`LiveBlock`.

    The layout comes from the stream's ``desc/channels`` metadata, or from
    ``layout`` (a :class:`StreamLayout` or a layout file).  A lost source raises
    :class:`StreamLost` from :meth:`pull`; :meth:`reconnect` then looks for the
    stream again.  Timestamps are the sender's LSL timestamps; :attr:`clock_offset`
    (refreshed by :meth:`clock_offset_now`) maps them onto this machine's ``local_clock``.
    """

    def __init__(self, name: str | None = None, stream_type: str | None = DEFAULT_TYPE, *,
                 layout: StreamLayout | str | os.PathLike | None = None, timeout: float = 5.0,
                 max_samples: int = 4096) -> None:
        if not name and not stream_type:
            raise SettingsError("give a stream name or type to look for")
        self.name, self.stream_type, self.timeout, self.max_samples = name, stream_type, float(timeout), max_samples
        self._given_layout = StreamLayout.from_file(layout) if isinstance(layout, (str, os.PathLike)) else layout
        self.layout: StreamLayout | None = None
        self.sample_rate = 0.0
        self.inlet: Any = None
        self.info: Any = None
        self.clock_offset = 0.0
        self.samples = 0

    @property
    def label(self) -> str:
        parts = [f"name {self.name!r}" if self.name else "", f"type {self.stream_type!r}" if self.stream_type else ""]
        return "LSL stream " + " and ".join(p for p in parts if p)

    def _predicate(self) -> str:
        parts = [f"name='{self.name}'" if self.name else "", f"type='{self.stream_type}'" if self.stream_type else ""]
        return " and ".join(p for p in parts if p)

    def open(self, timeout: float | None = None) -> LiveSource:
        """Find the stream and open it (LiveError naming the stream when it is not there or not EMA)."""
        pylsl = pylsl_module()
        timeout = self.timeout if timeout is None else float(timeout)
        found = pylsl.resolve_bypred(self._predicate(), 1, timeout)
        if not found:
            raise LiveError(f"{self.label}: not found within {timeout:g} s (is the device or "
                            "`ema-rig stream` running?)")
        info = found[0]
        if info.channel_format() not in (pylsl.cf_float32, pylsl.cf_double64):
            raise LiveError(f"{self.label}: channel format {info.channel_format()} is not float32/double")
        inlet = pylsl.StreamInlet(info, max_buflen=360, max_chunklen=0, recover=False)
        try:
            full = inlet.info(timeout)
            layout = self._given_layout or self._layout_from(full)
            if layout.n_channels != full.channel_count():
                raise LiveError(f"{self.label}: the layout has {layout.n_channels} channels, the stream "
                                f"{full.channel_count()}")
            inlet.open_stream(timeout)
        except _lsl_error("TimeoutError"):
            inlet.close_stream()
            raise LiveError(f"{self.label}: no answer within {timeout:g} s") from None
        except BaseException:
            inlet.close_stream()
            raise
        self.inlet, self.info, self.layout = inlet, full, layout
        self.sample_rate = float(full.nominal_srate())
        self.clock_offset_now(timeout=min(timeout, 2.0))
        return self

    def _layout_from(self, info: Any) -> StreamLayout:
        labels, units = [], []
        ch = info.desc().child("channels").child("channel")
        while not ch.empty() and len(labels) < info.channel_count():
            labels.append(ch.child_value("label"))
            units.append(ch.child_value("unit") or None)
            ch = ch.next_sibling("channel")
        if len(labels) != info.channel_count():
            raise LiveError(f"{self.label}: its metadata describes {len(labels)} of {info.channel_count()} "
                            "channels (desc/channels/channel/label); pass a layout file")
        return StreamLayout.from_labels(labels, units, source=self.label)

    def clock_offset_now(self, timeout: float = 0.5) -> float:
        """Refresh :attr:`clock_offset` (local_clock − sender clock, s); keeps the old value on timeout."""
        try:
            self.clock_offset = float(self.inlet.time_correction(timeout))
        except Exception:  # timeout or lost: the previous estimate stays
            pass
        return self.clock_offset

    def pull(self, timeout: float = 0.0) -> LiveBlock | None:
        """All samples available now (waiting up to ``timeout`` s for the first), or None."""
        if self.inlet is None:
            raise LiveError(f"{self.label}: not open")
        try:
            values, stamps = self.inlet.pull_chunk(timeout=timeout, max_samples=self.max_samples,
                                                   min_samples=1, as_numpy=True)
        except _lsl_error("LostError"):
            raise StreamLost(f"{self.label}: connection lost after {self.samples} samples") from None
        if values is None or len(stamps) == 0:
            return None
        pos, ori, valid = self.layout.decode(values)
        self.samples += len(stamps)
        return LiveBlock(times=np.asarray(stamps, dtype=np.float64), positions=pos, orientations=ori, valid=valid)

    def collect(self, seconds: float, timeout: float | None = None) -> LiveBlock:
        """Block until ``seconds`` of samples arrived (LiveError after ``timeout``, default seconds + 5)."""
        limit = time.monotonic() + (seconds + self.timeout if timeout is None else timeout)
        blocks: list[LiveBlock] = []
        span = 0.0
        while time.monotonic() < limit:
            block = self.pull(timeout=0.1)
            if block is not None:
                blocks.append(block)
                span = float(blocks[-1].times[-1] - blocks[0].times[0])
                if span + 1.0 / max(self.sample_rate, 1.0) >= seconds:
                    return LiveBlock.concat(blocks)
        n = sum(len(b) for b in blocks)
        raise LiveError(f"{self.label}: only {n} samples ({span:.2f} s) arrived, {seconds:g} s needed")

    def reconnect(self, timeout: float = 0.2) -> bool:
        """After :class:`StreamLost`: look for the stream again; True once it is open again."""
        self.close()
        try:
            self.open(timeout)
        except LiveError:
            return False
        return True

    def close(self) -> None:
        if self.inlet is not None:
            try:
                self.inlet.close_stream()
            finally:
                self.inlet = None


# ----------------------------------------------------------------------------- live correction
def _names(value: Sequence[str] | str | None) -> list[str]:
    if not value:
        return []
    return [s.strip() for s in value.split(",") if s.strip()] if isinstance(value, str) else list(value)


class LiveCorrector:
    """Head correction and occlusal alignment of live blocks, fixed by a bind recording.

    ``reference`` coils: :func:`.headcorr.head_correct` of ``bind`` gives the
    reference configuration (the median configuration, as for files); every live
    block is then corrected onto that same configuration.  ``occlusal`` (front,
    left, right): the matrix :func:`.headcorr.align_occlusal` finds on the
    corrected bind recording is applied to every block with
    :func:`.headcorr.apply_transform`.  :attr:`bind` is the corrected bind recording.
    """

    def __init__(self, bind: Recording | None, reference: Sequence[str] | str | None = None,
                 occlusal: Sequence[str] | str | None = None) -> None:
        from .headcorr import align_occlusal, head_correct

        self.reference, self.occlusal = _names(reference), _names(occlusal)
        self.target: dict[str, list[float]] | None = None
        self.matrix: np.ndarray | None = None
        out = bind
        if (self.reference or self.occlusal) and bind is None:
            raise SettingsError("live head correction needs a bind recording to fix the reference configuration")
        if self.reference:
            out = head_correct(out, self.reference)
            self.target = out.meta["processing"][-1]["target_mm"]
        if self.occlusal:
            out = align_occlusal(out, self.occlusal)
            self.matrix = np.asarray(out.meta["processing"][-1]["matrix"])
        self.bind = out

    @property
    def active(self) -> bool:
        return bool(self.reference or self.occlusal)

    def apply(self, block: LiveBlock, coils: Sequence[str], sample_rate: float) -> LiveBlock:
        if not self.active:
            return block
        from .headcorr import apply_transform, head_correct

        rec = block.as_recording(coils, sample_rate)
        if self.target is not None:
            rec = head_correct(rec, self.reference, target=self.target)
        if self.matrix is not None:
            rec = apply_transform(rec, self.matrix, step="align_occlusal")
        return LiveBlock.from_recording(rec)

    def describe(self) -> dict[str, Any]:
        return {"head_correct": self.reference, "occlusal": self.occlusal,
                "target_mm": self.target, "occlusal_matrix": None if self.matrix is None else self.matrix.tolist()}


# ----------------------------------------------------------------------------- recorder
class LiveRecorder:
    """Every sample of a live session, with its LSL timestamp, written as an ASCII EST file.

    Samples go to a journal (``<path>.part``: raw float64 rows, flushed per
    block) as they come, so nothing already received is lost if the session
    breaks off; :meth:`close` writes ``path`` (EST, channels ``<coil>_px`` …,
    times in LSL seconds to the nanosecond, values as float32-exact decimals)
    and removes the journal.  :meth:`recording` is what was received so far.
    """

    def __init__(self, path: str | os.PathLike, coils: Sequence[str], orientation: bool,
                 sample_rate: float, meta: Mapping[str, Any] | None = None) -> None:
        self.path = Path(path)
        if self.path.suffix.lower() not in (".est", ".ema"):
            raise SettingsError(f"{self.path}: the live recording is written as EST: use a .est or .ema file")
        if not self.path.parent.is_dir():
            raise SettingsError(f"{self.path}: folder {self.path.parent} does not exist")
        self.coils, self.orientation, self.sample_rate = tuple(coils), bool(orientation), float(sample_rate)
        self.meta = dict(meta or {})
        self.journal = self.path.with_name(self.path.name + ".part")
        self._blocks: list[LiveBlock] = []
        self._last = -np.inf
        self._fh = open(self.journal, "wb")
        self.dropped = 0  # samples not newer than the last one (a restarted source replaying old stamps)

    @property
    def n_samples(self) -> int:
        return sum(len(b) for b in self._blocks)

    def append(self, block: LiveBlock) -> None:
        keep = block.times > self._last
        if not keep.all():
            keep &= np.concatenate(([True], np.diff(block.times) > 0)) if len(block) > 1 else keep
            self.dropped += int((~keep).sum())
            block = LiveBlock(block.times[keep], block.positions[keep],
                              None if block.orientations is None else block.orientations[keep], block.valid[keep])
        if not len(block):
            return
        self._last = float(block.times[-1])
        self._blocks.append(block)
        if self._fh is not None:
            parts = [block.times[:, None], block.positions.reshape(len(block), -1)]
            if block.orientations is not None:
                parts.append(block.orientations.reshape(len(block), -1))
            self._fh.write(np.hstack(parts).astype(np.float64).tobytes())
            self._fh.flush()

    def recording(self) -> Recording:
        """The samples received so far as a Recording (source "lsl")."""
        if not self._blocks:
            raise SettingsError(f"{self.path}: no sample was received")
        all_ = LiveBlock.concat(self._blocks)
        if self.orientation and all_.orientations is None:
            all_.orientations = np.full_like(all_.positions, np.nan)
        rate = self.sample_rate if self.sample_rate > 0 else _rate_of(all_.times)
        return all_.as_recording(self.coils, rate, **self.meta)

    def close(self) -> Path | None:
        """Write the EST file (None when nothing arrived); the journal goes once the file is complete."""
        from .est import write_est

        if self._fh is not None:
            self._fh.close()
            self._fh = None
        if not self._blocks:
            self.journal.unlink(missing_ok=True)
            return None
        write_est(self.recording(), self.path, binary=False, time_decimals=9)
        self.journal.unlink(missing_ok=True)
        return self.path


def _rate_of(times: np.ndarray) -> float:
    d = np.diff(times)
    return float(1.0 / np.median(d)) if d.size and np.median(d) > 0 else 1.0
