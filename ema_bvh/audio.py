"""WAV reading and the time convention that lines audio up with EMA.

Time convention (one place, used by the sound strip, the labels and the renderer):

* **EMA clock**: ``Recording.times`` in seconds; ``t0 = times[0]``.  EMA time
  ``t`` is drawn at scene frame ``frame_start + (t - t0) * fps / fps_base``
  (as :func:`ema_rig.rigging.geometry.keys.scene_frames` keys it).
* **Audio clock**: seconds from the first audio sample.  ``audio time = EMA
  time + offset_s``.  ``offset_s = 0`` means both clocks started together
  (the usual corpus assumption, e.g. MOCHA); ``offset_s > 0`` means the audio
  started ``offset_s`` seconds before EMA time 0.
* So audio time 0 sits at EMA time ``-offset_s``, i.e. at the (fractional)
  scene frame :func:`audio_start_frame`; labels, which are on the audio clock,
  go to frame ``ema_time_to_frame(label_s - offset_s, ...)``.

WAV files are parsed here rather than with the stdlib ``wave`` module because
the Python inside Blender 5.0 (3.11) rejects ``WAVE_FORMAT_EXTENSIBLE`` files,
which 24-bit and multichannel recorders write, and because reads must be
bounded by the file size and errors must name the byte offset.
"""

from __future__ import annotations

import dataclasses
import math
import os
import struct
import warnings
from pathlib import Path

import numpy as np

from ._files import input_error
from .errors import EmaFormatError, SettingsError

__all__ = [
    "WavInfo",
    "audio_offset_frames",
    "audio_start_frame",
    "ema_time_to_frame",
    "read_wav",
    "sound_strip_placement",
    "wav_duration_s",
    "wav_info",
]

_PCM, _FLOAT, _EXTENSIBLE = 1, 3, 0xFFFE
_GUID_TAIL = b"\x00\x00\x00\x00\x10\x00\x80\x00\x00\xaa\x00\x38\x9b\x71"
_FORMAT_NAMES = {2: "Microsoft ADPCM", 6: "A-law", 7: "mu-law", 0x11: "IMA ADPCM", 0x31: "GSM 6.10",
                 0x50: "MPEG", 0x55: "MPEG layer 3", 0xFF: "AAC", 0x161: "WMA", 0xF1AC: "FLAC"}
_MAX_CHUNKS = 10_000


@dataclasses.dataclass(frozen=True)
class WavInfo:
    """What a WAV header says: rate (Hz), channels, bits per sample, ``"pcm"``/``"float"``, frames."""

    rate: int
    channels: int
    bits: int
    sample_format: str
    frames: int
    data_offset: int

    @property
    def duration_s(self) -> float:
        return self.frames / self.rate


def wav_info(path: str | os.PathLike) -> WavInfo:
    """Parse the RIFF header of ``path`` (no samples read); EmaFormatError for anything but PCM/float WAV."""
    p = Path(path)
    try:
        size = p.stat().st_size
        with open(p, "rb") as fh:
            return _parse_header(p, fh, size)
    except OSError as exc:
        raise input_error(p, exc, "a WAV file") from None


def _parse_header(p: Path, fh, size: int) -> WavInfo:
    head = fh.read(12)
    if len(head) < 12:
        raise EmaFormatError(p, "too short for a RIFF/WAVE header (12 bytes)", offset=len(head))
    if head[:4] in (b"RIFX", b"RF64", b"BW64"):
        raise EmaFormatError(p, f"{head[:4].decode()} WAV files are not supported; convert to RIFF PCM", offset=0)
    if head[:4] != b"RIFF" or head[8:12] != b"WAVE":
        raise EmaFormatError(p, "not a WAV file: expected 'RIFF....WAVE'", offset=0)
    pos, fmt, data = 12, None, None
    for _ in range(_MAX_CHUNKS):
        if pos + 8 > size or (fmt is not None and data is not None):
            break
        fh.seek(pos)
        cid, csize = struct.unpack("<4sI", fh.read(8))
        body = pos + 8
        if cid == b"fmt ":
            if csize < 16 or body + 16 > size:
                raise EmaFormatError(p, f"fmt chunk of {csize} bytes, expected at least 16", offset=pos)
            fmt = (pos, fh.read(min(csize, 40)))
        elif cid == b"data":
            avail = size - body
            if csize > avail and csize != 0xFFFFFFFF:  # 0xFFFFFFFF: size unknown (streamed), read to the end
                warnings.warn(f"{p}: data chunk declares {csize} bytes but only {avail} follow; "
                              "reading the samples present", stacklevel=3)
            data = (body, min(csize, avail))
        pos = body + csize + (csize & 1)
    if fmt is None:
        raise EmaFormatError(p, "no 'fmt ' chunk before the end of the file", offset=min(pos, size))
    if data is None:
        raise EmaFormatError(p, "no 'data' chunk before the end of the file", offset=min(pos, size))
    fmt_pos, raw = fmt
    tag, channels, rate, _byte_rate, block, bits = struct.unpack("<HHIIHH", raw[:16])
    if tag == _EXTENSIBLE:
        if len(raw) < 40 or raw[26:40] != _GUID_TAIL:
            raise EmaFormatError(p, "WAVE_FORMAT_EXTENSIBLE with an unknown sub-format", offset=fmt_pos + 32)
        tag = struct.unpack("<H", raw[24:26])[0]
    if tag == _PCM and bits in (8, 16, 24, 32):
        kind = "pcm"
    elif tag == _FLOAT and bits in (32, 64):
        kind = "float"
    elif tag in (_PCM, _FLOAT):
        raise EmaFormatError(p, f"{bits}-bit {'PCM' if tag == _PCM else 'float'} samples are not supported "
                                "(8/16/24/32-bit PCM, 32/64-bit float)", offset=fmt_pos + 22)
    else:
        name = _FORMAT_NAMES.get(tag, "unknown")
        raise EmaFormatError(p, f"compressed or unsupported WAV format 0x{tag:04x} ({name}); only PCM and "
                                "float WAV can be read: convert it, e.g. `sox in.wav -e signed -b 16 out.wav`",
                             offset=fmt_pos + 8)
    if channels < 1 or rate < 1 or block != channels * bits // 8:
        raise EmaFormatError(p, f"inconsistent fmt chunk: {channels} channel(s), {rate} Hz, block {block} "
                                f"bytes for {bits}-bit samples", offset=fmt_pos + 8)
    return WavInfo(rate, channels, bits, kind, data[1] // block, data[0])


def read_wav(path: str | os.PathLike) -> tuple[np.ndarray, int]:
    """Samples as float32 in [-1, 1): ``(N,)`` for mono, ``(N, channels)`` otherwise, and the rate (Hz)."""
    p = Path(path)
    info = wav_info(p)
    width = info.bits // 8
    count = info.frames * info.channels
    try:
        with open(p, "rb") as fh:
            fh.seek(info.data_offset)
            if info.bits == 24:
                raw = np.frombuffer(fh.read(count * 3), dtype=np.uint8).reshape(-1, 3).astype(np.int32)
                ints = raw[:, 0] | (raw[:, 1] << 8) | (raw[:, 2] << 16)
                x = ((ints ^ 0x800000) - 0x800000).astype(np.float32) / np.float32(1 << 23)
            else:
                kinds = {"pcm": {8: "u1", 16: "<i2", 32: "<i4"}, "float": {32: "<f4", 64: "<f8"}}
                dtype = kinds[info.sample_format][info.bits]
                raw = np.frombuffer(fh.read(count * width), dtype=dtype)
                if info.sample_format == "float":
                    x = raw.astype(np.float32)
                elif info.bits == 8:
                    x = (raw.astype(np.float32) - 128.0) / np.float32(128.0)
                else:
                    x = raw.astype(np.float32) / np.float32(2.0 ** (info.bits - 1))
    except OSError as exc:
        raise EmaFormatError(p, f"cannot be read: {exc.strerror or exc}", offset=info.data_offset) from None
    if x.size != count:
        raise EmaFormatError(p, f"expected {count} samples, read {x.size}", offset=info.data_offset)
    return (x if info.channels == 1 else x.reshape(info.frames, info.channels)), info.rate


def wav_duration_s(path: str | os.PathLike) -> float:
    """Duration of a WAV file in seconds, from its header (samples present / rate)."""
    return wav_info(path).duration_s


def _frame_rate(fps: float, fps_base: float) -> float:
    if not (fps > 0 and fps_base > 0 and math.isfinite(fps / fps_base)):
        raise SettingsError(f"scene frame rate must be positive, got fps={fps}, fps_base={fps_base}")
    return fps / fps_base


def ema_time_to_frame(t_s, t0_s: float, fps: float, fps_base: float = 1.0, frame_start: float = 1.0):
    """Scene frame (fractional) of EMA time ``t_s``: ``frame_start + (t - t0) * fps / fps_base``."""
    rate = _frame_rate(fps, fps_base)
    if np.ndim(t_s) == 0:
        return frame_start + (float(t_s) - t0_s) * rate
    return frame_start + (np.asarray(t_s, dtype=np.float64) - t0_s) * rate


def audio_offset_frames(audio_start_s: float, ema_start_s: float, fps: float, fps_base: float = 1.0) -> float:
    """Scene frames from the first EMA sample to audio sample 0.

    Both times are on the EMA clock: ``audio_start_s`` is when audio sample 0 was
    taken (``= -offset_s``), ``ema_start_s`` is ``t0``.  Negative: the audio starts first.
    """
    return (audio_start_s - ema_start_s) * _frame_rate(fps, fps_base)


def audio_start_frame(
    t0_s: float, fps: float, fps_base: float = 1.0, frame_start: float = 1.0, offset_s: float = 0.0
) -> float:
    """Fractional scene frame of audio time 0 (EMA time ``-offset_s``)."""
    return frame_start + audio_offset_frames(-offset_s, t0_s, fps, fps_base)


def sound_strip_placement(
    t0_s: float, fps: float, fps_base: float = 1.0, frame_start: int = 1, offset_s: float = 0.0
) -> tuple[int, float]:
    """Whole strip start frame and audio seconds to skip there, for sample-exact sync.

    Blender strips start on whole frames, so audio time 0 (at a fractional frame,
    :func:`audio_start_frame`) is reached by starting the strip at the next whole
    frame, never before ``frame_start``, and skipping ``skip_s >= 0`` seconds of
    audio: at that frame the audio plays time ``skip_s``.
    """
    f = audio_start_frame(t0_s, fps, fps_base, frame_start, offset_s)
    strip = max(int(frame_start), math.ceil(f - 1e-9))
    skip_s = max(0.0, (strip - f) / _frame_rate(fps, fps_base))
    return strip, skip_s
