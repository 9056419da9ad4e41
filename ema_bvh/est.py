"""Edinburgh Speech Tools ``EST_Track`` files (binary and ASCII): reader and writer.

Follows ``docs/formats.md``, *EST_Track*: the header is a key map (any order), the
body is float32 records ``time, [break flag], channels`` (binary) or a token
stream (ASCII).  Break flags (frame absent) and NaN (channel absent) are kept
apart: ``EstTrack.breaks`` and NaN in ``EstTrack.values``.

Mapping channel names onto coils lives in :mod:`.layouts`; :func:`read_est`
does both steps and returns a Recording.
"""

from __future__ import annotations

import dataclasses
import mmap
import os
import re
import sys
import warnings
from typing import TYPE_CHECKING

import numpy as np

from ._files import input_error, input_size
from ._scan import IS_SPACE, nth_true, token_starts
from .errors import EmaFormatError

if TYPE_CHECKING:

    from .layout_spec import Layout
    from .recording import Recording

__all__ = ["EstTrack", "read_est", "read_est_track"]

MAGIC = b"EST_File"
END = b"EST_Header_End"
MAX_HEADER = 1 << 20  # bytes; a header without EST_Header_End in this span is an error
MAX_CHANNELS = 65536  # far above any EMA layout (artk: 86); keeps channel names within bounds
NATIVE = "<" if sys.byteorder == "little" else ">"

_WS = re.compile(rb"[ \t\r\n\f\v]*")
TOKEN = re.compile(rb"[^ \t\r\n\f\v]+")
_CHANNEL_KEY = re.compile(r"Channel_(\d+)")
_UINT = re.compile(r"[0-9]{1,18}")  # 18 digits: beyond any file size, below int-parse limits
#: bytes a plain number token can hold (digits, sign, point, exponent, nan, inf, infinity)
_NUMBER_BYTES = b"0123456789+-.eEnNaAiIfFtTyY"
#: header keys the writers produce themselves (never copied as features)
STRUCTURAL_KEYS = {"DataType", "ByteOrder", "NumFrames", "NumChannels", "NumAuxChannels",
               "EqualSpace", "BreaksPresent"}


@dataclasses.dataclass(eq=False)
class EstTrack:
    """One EST track: times (s), values (F, C) with NaN kept, per-frame break flags."""

    times: np.ndarray
    values: np.ndarray
    channels: tuple[str, ...]
    breaks: np.ndarray | None = None
    header: dict[str, str] = dataclasses.field(default_factory=dict)
    binary: bool = True
    byte_order: str | None = None
    #: byte offset of each header key in the file read (for error messages); empty for made tracks
    header_offsets: dict[str, int] = dataclasses.field(default_factory=dict, repr=False)
    #: byte offset of the first binary record in the file read, None for ascii or made tracks
    data_offset: int | None = dataclasses.field(default=None, repr=False)

    def __post_init__(self) -> None:
        self.times = np.asarray(self.times, dtype=np.float64).reshape(-1)
        n = self.times.shape[0]
        self.channels = tuple(str(c) for c in self.channels)
        self.values = np.asarray(self.values, dtype=np.float64).reshape(n, len(self.channels))
        if self.breaks is None:
            self.breaks = np.zeros(n, dtype=bool)
        self.breaks = np.asarray(self.breaks, dtype=bool).reshape(n)
        self.header = dict(self.header)

    @property
    def frame_valid(self) -> np.ndarray:
        """``(F,)`` True where the frame is present (break flag != 0)."""
        return ~self.breaks

    @property
    def n_frames(self) -> int:
        return int(self.times.shape[0])


# ---------------------------------------------------------------------- reading
def _parse_header(head: bytes, path: str) -> tuple[dict[str, str], dict[str, int], int, int]:
    """Header key map, key offsets, end of the EST_Header_End token, line count before the body."""
    if not head.startswith(MAGIC):
        raise EmaFormatError(path, "not an EST file: expected the magic 'EST_File'", offset=0)
    pos = _WS.match(head, len(MAGIC)).end()
    m = TOKEN.match(head, pos)
    ftype = m.group() if m else b""
    if ftype not in (b"Track", b"track"):
        raise EmaFormatError(path, f"EST file type {ftype[:40]!r} is not a track (expected 'Track')", offset=pos)
    pos = m.end()
    header: dict[str, str] = {}
    offsets: dict[str, int] = {}
    while True:
        pos = _WS.match(head, pos).end()
        m = TOKEN.match(head, pos)
        if m is None:
            what = (f"no EST_Header_End within the first {MAX_HEADER} bytes" if len(head) > MAX_HEADER
                    else "end of file before EST_Header_End")
            raise EmaFormatError(path, what, offset=pos)
        if m.group() == END:
            return header, offsets, m.end(), head.count(b"\n", 0, m.end())
        try:
            key = m.group().decode("ascii")
        except UnicodeDecodeError:
            raise EmaFormatError(path, "header key is not ASCII text (corrupt header?)", offset=pos) from None
        eol = head.find(b"\n", m.end())
        if eol < 0:
            if len(head) > MAX_HEADER:
                raise EmaFormatError(path, f"no EST_Header_End within the first {MAX_HEADER} bytes", offset=pos)
            eol = len(head)
        raw = head[m.end():eol].strip(b" \t\r\f\v")
        try:
            value = raw.decode("utf-8")
        except UnicodeDecodeError:
            value = raw.decode("latin-1")
        header[key] = value  # a repeated key overwrites (as ST does)
        offsets[key] = pos
        pos = eol


def _uint(header: dict[str, str], offsets: dict[str, int], key: str, path: str, header_end: int) -> int:
    if key not in header:
        raise EmaFormatError(path, f"header has no {key} (required)", offset=header_end)
    text = header[key]
    if not _UINT.fullmatch(text):
        raise EmaFormatError(path, f"{key} must be a non-negative integer (at most 18 digits), got {text[:40]!r}",
                             offset=offsets[key])
    return int(text)


def _channel_names(header: dict[str, str], offsets: dict[str, int], n_channels: int,
                   path: str) -> tuple[str, ...]:
    names: dict[int, str] = {}
    for key, value in header.items():
        m = _CHANNEL_KEY.fullmatch(key)  # Aux_Channel_N does not match: it never renames channel N
        if m:
            idx = int(m.group(1))
            if idx >= n_channels:
                raise EmaFormatError(path, f"header names {key} but NumChannels is {n_channels}",
                                     offset=offsets[key])
            names[idx] = value
    return tuple(names.get(i, f"ch{i}") for i in range(n_channels))


def read_est_track(path: str | os.PathLike, *, records: bool = False) -> EstTrack:
    """Read a binary or ASCII EST track; any malformed input raises :class:`EmaFormatError`.

    Missing files, folders and other non-regular files raise it too.  Memory
    stays within a small multiple of the file size and time is linear in it.
    ``records=True`` leaves a binary track's values as the file's float32 records
    (a read-only view, mapped from the file) for :func:`.layouts.est_to_recording`
    to convert in one pass.
    """
    spath = os.fspath(path)
    input_size(spath)  # a regular file, or EmaFormatError
    try:
        with open(spath, "rb") as fh:
            return _read_open_track(fh, spath, records)
    except OSError as exc:
        raise input_error(spath, exc) from None


def _read_open_track(fh, spath: str, records: bool = False) -> EstTrack:
    size = os.fstat(fh.fileno()).st_size
    head = fh.read(MAX_HEADER + 1)
    header, offsets, end, n_lines = _parse_header(head, spath)
    n_frames = _uint(header, offsets, "NumFrames", spath, end)
    n_channels = _uint(header, offsets, "NumChannels", spath, end)
    if n_channels > MAX_CHANNELS:
        raise EmaFormatError(spath, f"NumChannels {n_channels} is more than any EMA track has (at most "
                             f"{MAX_CHANNELS})", offset=offsets["NumChannels"])
    if n_frames and n_channels > size:
        raise EmaFormatError(spath, f"NumChannels {n_channels} is more than a {size}-byte file can hold",
                             offset=offsets["NumChannels"])
    channels = _channel_names(header, offsets, n_channels, spath)
    has_breaks = "BreaksPresent" in header  # presence alone counts (docs/formats.md, EST_Track)
    binary = header.get("DataType") == "binary"
    data_offset = None
    if binary:
        bo = header.get("ByteOrder")
        order = NATIVE if bo is None else ("<" if bo == "01" else ">")
        times, breaks, values, data_offset = _read_binary(fh, spath, size, end + 1, n_frames, n_channels,
                                                          has_breaks, order, records)
    else:
        order = None
        fh.seek(end)
        times, breaks, values = _read_ascii(fh.read(), spath, n_lines, n_frames, n_channels, has_breaks)
    as_read = values
    if values.dtype != np.float64:  # float32 records: EstTrack would convert them, the caller will
        values = np.empty(values.shape)  # never touched, so never given memory
    track = EstTrack(times=times, values=values, channels=channels, breaks=breaks, header=header,
                     binary=binary, byte_order=order, header_offsets=offsets, data_offset=data_offset)
    track.values = as_read
    return track


def _byte_at(fh, offset: int) -> bytes:
    fh.seek(offset)
    return fh.read(1)


def _read_binary(fh, path: str, size: int, start: int, n_frames: int, n_channels: int,
                 has_breaks: bool, order: str, records: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """float32 records (time, [flag], channels) and where they start; the payload size must match exactly.

    Values are float64, or with ``records`` the float32 columns of the records
    themselves (a view of the mapped file, which stays mapped while it is used).
    """
    n_flag = int(has_breaks)
    stride = 1 + n_flag + n_channels
    record = 4 * stride
    expected = n_frames * record
    start = min(start, size)
    available = size - start
    if (available == expected + 1 and start > 0 and _byte_at(fh, start - 1) == b"\r"
            and _byte_at(fh, start) == b"\n"):
        warnings.warn(f"{path}: EST header has CRLF line ends; binary data taken to start at byte "
                      f"{start + 1}, one byte later than speech_tools would", stacklevel=3)
        start += 1
        available -= 1
    if available < expected:
        whole = available // record
        raise EmaFormatError(path, f"truncated: {n_frames} frames of {record} bytes need {expected} "
                             f"bytes from byte {start}, the file has {available} (frame {whole} is "
                             "incomplete)", offset=start + whole * record)
    if available > expected:
        raise EmaFormatError(path, f"{available - expected} unexpected bytes after the last of "
                             f"{n_frames} frames ({record}-byte records)", offset=start + expected)
    dtype = np.dtype(order + "f4")
    count = n_frames * stride
    try:  # mapping the file avoids an intermediate float32 copy (about twice as fast)
        mm = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) if count else None
    except (OSError, ValueError):
        mm = None
    try:
        if mm is not None:
            raw = np.frombuffer(mm, dtype=dtype, count=count, offset=start)
        else:
            fh.seek(start)
            raw = np.fromfile(fh, dtype=dtype, count=count)
        if raw.size != count:
            raise ValueError
    except ValueError:  # the file changed while we read it
        raise EmaFormatError(path, "file shorter than its size said while reading", offset=start) from None
    raw = raw.reshape(n_frames, stride)
    times = raw[:, 0].astype(np.float64)
    breaks = raw[:, 1] == 0 if has_breaks else np.zeros(n_frames, dtype=bool)
    if records:
        return times, breaks, raw[:, 1 + n_flag:], start  # the view keeps the mapping; it closes with the view
    values = raw[:, 1 + n_flag:].astype(np.float64)
    del raw
    if mm is not None:
        mm.close()
    return times, breaks, values, start


def _read_ascii(body: bytes, path: str, n_lines: int, n_frames: int, n_channels: int,
                has_breaks: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Body as a token stream: time, [flag token, '0' = break], channel numbers, per frame.

    ``n_lines`` is the number of line ends before the body (for error lines).
    Tokens are counted and, when the body holds only number characters,
    parsed in one pass of numpy's C parser; otherwise (a break flag that is a
    word, or a bad number) token by token, which finds the first bad token.
    """
    stride = 1 + int(has_breaks) + n_channels
    expected = n_frames * stride
    starts = token_starts(body)
    n_tokens = int(np.count_nonzero(starts))
    if n_tokens != expected:
        if n_tokens < expected:
            line = n_lines + 1 + body.count(b"\n")
            msg = f"end of data after {n_tokens} of {expected} values ({n_frames} frames × {stride})"
        else:
            line = n_lines + 1 + body.count(b"\n", 0, nth_true(starts, expected))
            msg = f"{n_tokens - expected} values left over after the last of {n_frames} frames"
        raise EmaFormatError(path, msg, line=line)
    if has_breaks:
        # ST: exactly the token "0" marks a break ("0.0" does not)
        exact_zero = starts & (np.frombuffer(body, np.uint8) == ord("0"))
        exact_zero[:-1] &= IS_SPACE[np.frombuffer(body, np.uint8)[1:]]
        breaks = exact_zero[starts][1::stride].copy()
        del exact_zero
    else:
        breaks = np.zeros(n_frames, dtype=bool)
    del starts
    flat = _parse_numbers(body, expected)
    if flat is None:
        flat = _parse_tokens(body, path, n_lines, stride, expected, has_breaks)
    table = flat.reshape(n_frames, stride)
    return table[:, 0].copy(), breaks, table[:, 1 + int(has_breaks):].copy()


def _parse_numbers(body: bytes, expected: int) -> np.ndarray | None:
    """All tokens as float64 in one C pass, or None unless every token is a plain number."""
    if expected == 0:
        return np.zeros(0)
    if body.translate(None, _NUMBER_BYTES + b" \t\r\n\f\v"):
        return None  # a byte that no number holds
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy warns (will raise) when it stops at unparsable text
        try:
            flat = np.fromstring(body, dtype=np.float64, sep=" ")
        except (DeprecationWarning, ValueError):
            return None
    return flat if flat.size == expected else None


def _parse_tokens(body: bytes, path: str, n_lines: int, stride: int, expected: int,
                  has_breaks: bool) -> np.ndarray:
    """Token by token (break-flag tokens may be any word, stored as 0): float64 ``(expected,)``."""
    flat = np.zeros(expected)
    for k, m in enumerate(TOKEN.finditer(body)):
        if has_breaks and k % stride == 1:
            continue
        tok = m.group()
        try:
            if b"_" in tok:
                raise ValueError
            flat[k] = float(tok)
        except ValueError:
            raise EmaFormatError(path, f"expected a number, got {tok[:40]!r} (frame {k // stride})",
                                 line=n_lines + 1 + body.count(b"\n", 0, m.start())) from None
    return flat


# ---------------------------------------------------------------------- writing


def read_est(path: str | os.PathLike, layout: str | os.PathLike | Layout | None = None, units: str | None = None,
             sample_rate: float | None = None) -> Recording:
    """Read an EST file straight into a Recording (see :func:`.layouts.est_to_recording`)."""
    from .layouts import est_to_recording

    return est_to_recording(read_est_track(path, records=True), layout=layout, units=units, path=path,
                            sample_rate=sample_rate)
