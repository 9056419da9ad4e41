"""Replaying a recording as a Lab Streaming Layer outlet: what ``ema-rig stream`` runs, and a background replay."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from .errors import SettingsError
from .live import AXIS_SUFFIXES, DEFAULT_TYPE, LiveError, StreamLayout, pylsl_module
from .recording import Recording

__all__ = ["replaying", "stream_info", "stream_recording"]


def stream_info(layout: StreamLayout, name: str, sample_rate: float, *, stream_type: str = DEFAULT_TYPE,
                source_id: str = "", recording: str = "") -> Any:
    """The pylsl ``StreamInfo`` of an EMA stream, channels described under ``desc/channels``."""
    pylsl = pylsl_module()
    info = pylsl.StreamInfo(name, stream_type, layout.n_channels, float(sample_rate), pylsl.cf_float32,
                            source_id or f"ema-rig:{name}")
    channels = info.desc().append_child("channels")
    for label in layout.labels():
        is_axis = label.rpartition("_")[2] in AXIS_SUFFIXES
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
