"""Writing EST_Track files (binary or ASCII) from a Recording or an EstTrack, as speech_tools and our reader read them."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence

import numpy as np

from .atomic import atomic_write
from .errors import NoSuchNameError, SettingsError
from .est import END, STRUCTURAL_KEYS, TOKEN, EstTrack
from .recording import Recording

__all__ = ["write_est"]


def _equal_space(track: EstTrack) -> bool:
    if "EqualSpace" in track.header:  # keep what the source file said (ST semantics)
        return track.header["EqualSpace"] in ("true", "1")
    d = np.diff(track.times)
    return bool(d.size == 0 or (np.all(np.isfinite(d)) and np.allclose(d, np.median(d), rtol=1e-4, atol=0)))


def _check_text(text: str, what: str) -> str:
    if "\n" in text or "\r" in text:
        raise SettingsError(f"{what} {text!r} contains a line break and cannot be written to an EST header")
    return text.strip()


def _as_track(obj: EstTrack | Recording, channels: Sequence[str] | None) -> EstTrack:
    if not isinstance(obj, EstTrack):
        from .layouts import recording_to_columns

        names, values = recording_to_columns(obj)
        breaks = ~obj.valid.any(axis=1) if obj.n_coils else np.zeros(obj.n_frames, dtype=bool)
        obj = EstTrack(times=obj.times, values=values, channels=names, breaks=breaks,
                       header={"units": "mm"})
    if channels is not None:
        idx = []
        for name in channels:
            if name not in obj.channels:
                raise NoSuchNameError(f"no channel {name!r}; channels are {list(obj.channels)}")
            idx.append(obj.channels.index(name))
        obj = dataclasses.replace(obj, values=obj.values[:, idx], channels=tuple(channels))
    return obj


def _channel_lines(track: EstTrack) -> list[str]:
    return [f"Channel_{i} {_check_text(n, 'channel name')}\n" for i, n in enumerate(track.channels)]


def _unit_lines(track: EstTrack) -> list[str]:
    """The track's ``units`` header features (any spelling of the key), as header lines."""
    return [f"{key} {_check_text(str(value), 'header value')}\n" for key, value in track.header.items()
            if key.lower() == "units" and TOKEN.fullmatch(key.encode("utf-8"))]


def write_est(obj: EstTrack | Recording, path: str | os.PathLike, binary: bool = True,
              channels: Sequence[str] | None = None, byte_order: str = "<",
              time_decimals: int | None = None) -> None:
    """Write an EstTrack or a Recording as an EST track (float32 binary or ASCII).

    Binary output has the header of speech_tools' ``save_est_binary_ts`` plus,
    when the track says its unit, one ``units`` feature line after the channel
    lines (speech_tools keeps unknown keys as features, so ``ch_track`` still
    reads the file); other extra features are dropped, as ST does.
    ``byte_order='>'`` writes big-endian data with ``ByteOrder 10``.  ASCII
    output follows ``save_est_ts`` (time ``%f`` when that keeps float32
    precision, values ``%.9g``) and keeps extra features after the channel
    lines.  A Recording becomes the columns of
    :func:`.layouts.recording_to_columns` (positions in mm), frames where no
    coil is valid get break flag 0, and both headers carry ``units mm``, so
    reading the file back never has to guess the unit.  ``channels``
    optionally selects and orders the columns written.  ``time_decimals``
    (ASCII only) writes times with that many decimals, e.g. 9 for LSL timestamps
    (large float64 seconds that ``%f``/``%.9g`` would round to 1-10 µs).
    """
    if byte_order not in ("<", ">"):
        raise SettingsError(f"byte_order must be '<' or '>', got {byte_order!r}")
    track = _as_track(obj, channels)
    n_frames, n_channels = track.values.shape
    eq = int(_equal_space(track))
    lines = _channel_lines(track)
    if binary:
        head = ["EST_File Track\n", "DataType binary\n", f"ByteOrder {'01' if byte_order == '<' else '10'}\n",
                f"NumFrames {n_frames}\n", f"NumChannels {n_channels}\n", f"EqualSpace {eq}\n",
                "BreaksPresent true\n", "CommentChar ;\n", "\n", *lines, *_unit_lines(track),
                "EST_Header_End\n"]
        rec = np.empty((n_frames, 2 + n_channels), dtype=np.dtype(byte_order + "f4"))
        rec[:, 0] = track.times
        rec[:, 1] = np.where(track.breaks, 0.0, 1.0)
        rec[:, 2:] = track.values
        with atomic_write(path, "wb") as fh:
            fh.write("".join(head).encode("utf-8"))
            fh.write(rec.tobytes())
        return
    features = []
    for key, value in track.header.items():
        if key in STRUCTURAL_KEYS or "Channel_" in key or key == "EST_File":
            continue  # written by us, or would rename channels when read by ST
        if not TOKEN.fullmatch(key.encode("utf-8")) or key == END.decode():
            raise SettingsError(f"header key {key!r} cannot be written to an EST header")
        features.append(f"{key} {_check_text(str(value), 'header value')}\n")
    head = ["EST_File Track\n", "DataType ascii\n", f"NumFrames {n_frames}\n", f"NumChannels {n_channels}\n",
            "NumAuxChannels 0\n", f"EqualSpace {eq}\n", "BreaksPresent true\n", *lines, *features,
            "EST_Header_End\n"]
    t32 = track.times.astype(np.float32)
    if time_decimals is not None:
        tfmt = f"%.{int(time_decimals)}f"
    else:  # %f when six decimals keep every time as the float32 the binary format would hold
        tfmt = "%f" if np.array_equal(np.round(track.times, 6).astype(np.float32), t32, equal_nan=True) else "%.9g"
    row = tfmt + "\t%s \t" + "%.9g " * n_channels + "\n"
    flags = np.where(track.breaks, "0", "1").tolist()
    body = [row % (t, f, *v) for t, f, v in zip(track.times.tolist(), flags, track.values.tolist(), strict=True)]
    with atomic_write(path, "w") as fh:
        fh.write("".join(head))
        fh.write("".join(body))
