"""The receiving side of live EMA: an LSL inlet read in blocks, live head correction, and a lossless recorder."""

from __future__ import annotations

import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .errors import SettingsError
from .live import DEFAULT_TYPE, LiveBlock, LiveError, StreamLayout, StreamLost, lsl_error_type, pylsl_module
from .recording import Recording

__all__ = ["LiveCorrector", "LiveRecorder", "LiveSource"]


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
        except lsl_error_type("TimeoutError"):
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
        except lsl_error_type("LostError"):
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
        from .est_write import write_est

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
