"""Carstens AG500 / AG50x (AG501) ``.pos`` and ``.amp`` readers (text tables: :mod:`.carstens_text`; writing: :mod:`.carstens_write`).

Layouts (docs/formats.md, *Carstens*): little-endian float32, per frame and channel
``x y z phi theta rms extra`` (mm, degrees).  AG500 files have no header (12
channels, 200 Hz); AG50x files start with an ``AG50xDATA_V00n`` text header whose
second line gives its size in bytes.  Carstens axes (x front, y subject's left,
z up) are mapped to the canonical axes (x left, y back, z up) with
:data:`~.axes.CARSTENS_TO_CANONICAL`, for positions and coil axes alike.
Coils are named ``Ch1`` … ``ChN`` after their 1-based Sensin socket.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ._files import map_input, read_input
from ._scan import is_plain_number
from .carstens_fields import FIELDS, carstens_arrays, inactive_channels, runs
from .errors import EmaFormatError, SettingsError
from .recording import Recording

__all__ = ["Amplitudes", "read_amplitudes", "read_pos"]

PathLike = str | os.PathLike
ChannelNames = Sequence[str] | Mapping[int, str] | None

_MAGIC = b"AG50xDATA_V"
AG500_CHANNELS, AG500_RATE, _AG500_TRANSMITTERS, _AG50X_TRANSMITTERS = 12, 200.0, 6, 9
_MAX_CHANNELS = 4096  # far above any real device; stops absurd headers before allocation
_RATE_RANGE = (0.01, 1e6)  # Hz; real devices record at 100 … 1250 Hz
#: What an articulograph can write: coordinates within 1 m of the centre (the AG500 transmitters
#: sit 337.5 mm out), |phi| <= 360 and |theta| <= 180 degrees, rms >= 0.  A headerless file is
#: recognised as AG500 only by its values, so read_recording() checks them (see ag500_implausible).
AG500_REACH_MM = 1000.0
_ANGLE_LIMITS = {"phi": 360.0, "theta": 180.0}
#: Largest plausible |amplitude| in an AG500 .amp (normalised: 1 at the centre; about 80 at 250 mm).
AG500_MAX_AMPLITUDE = 1000.0


@dataclasses.dataclass
class CarstensHeader:
    version: str  # "AG500" (headerless) or the first line, e.g. "AG50xDATA_V003"
    size: int  # bytes before the first sample
    n_channels: int
    sample_rate: float
    fields: dict[str, str]
    key_lines: dict[str, int]  # header key -> 1-based line number


def parse_ag50x_header(data: bytes, path: PathLike) -> CarstensHeader:
    """Header of a Carstens file; headerless files get the AG500 defaults."""
    if data[:len(_MAGIC)] != _MAGIC:  # data: bytes or a read-only mapping
        return CarstensHeader("AG500", 0, AG500_CHANNELS, AG500_RATE, {}, {})
    end1 = data.find(b"\n", 0, 64)
    first = data[: end1 if end1 >= 0 else 64].rstrip(b"\r").decode("latin-1")
    if end1 < 0 or not re.fullmatch(r"AG50xDATA_V00[123]", first):
        raise EmaFormatError(path, f"unknown header version {first!r}; expected AG50xDATA_V001…V003", line=1)
    end2 = data.find(b"\n", end1 + 1, end1 + 32)
    second = data[end1 + 1 : end2 if end2 >= 0 else end1 + 10].rstrip(b"\r")
    if end2 < 0 or not re.fullmatch(rb"[0-9]{1,10}", second):
        raise EmaFormatError(path, f"header size must be decimal digits, got {second[:16]!r}", line=2)
    size = int(second)
    if size > len(data):
        raise EmaFormatError(path, f"header size {size} lies beyond the end of the {len(data)}-byte file", line=2)
    if size < end2 + 1:
        raise EmaFormatError(path, f"header size {size} is smaller than the header's own first two lines", line=2)
    text = data[end2 + 1 : size].split(b"\0", 1)[0].decode("latin-1")
    fields: dict[str, str] = {}
    key_lines: dict[str, int] = {}
    for number, raw in enumerate(text.split("\n"), start=3):
        line = raw.rstrip("\r")
        if "=" in line:
            key, value = line.split("=", 1)
            fields[key.strip()] = value.strip()
            key_lines[key.strip()] = number
    n_channels = _header_number(fields, key_lines, "NumberOfChannels", path, integer=True, limit=_MAX_CHANNELS)
    rate = _header_number(fields, key_lines, "SamplingFrequencyHz", path, integer=False, limit=_RATE_RANGE[1])
    return CarstensHeader(first, size, int(n_channels), float(rate), fields, key_lines)


def _header_number(fields: dict, key_lines: dict, key: str, path: PathLike, *, integer: bool,
                   limit: float) -> float:
    """A positive header number no larger than ``limit`` (rates at least 0.01 Hz); else EmaFormatError."""
    if key not in fields:
        raise EmaFormatError(path, f"header has no {key}= line", line=3)
    text, line = fields[key], key_lines[key]
    low = 1 if integer else _RATE_RANGE[0]
    if integer:
        value = int(text) if re.fullmatch(r"[0-9]{1,12}", text) else -1
    else:
        try:
            value = float(text)
        except ValueError:
            value = -1.0
    if not (math.isfinite(value) and low <= value <= limit):
        kind = f"a positive integer up to {limit:g}" if integer else f"a number of Hz from {low:g} to {limit:g}"
        raise EmaFormatError(path, f"{key} must be {kind}, got {text[:40]!r}", line=line)
    return value


def _frames(data: bytes, header: CarstensHeader, values_per_channel: int, path: PathLike, what: str) -> np.ndarray:
    """Body as float64 ``(F, C, values_per_channel)``; the file must end on a frame boundary."""
    with np.errstate(invalid="ignore"):  # signalling NaNs in garbage files
        return _records(data, header, values_per_channel, path, what).astype(np.float64)


def _records(data: bytes, header: CarstensHeader, values_per_channel: int, path: PathLike, what: str) -> np.ndarray:
    """Body as the file's float32 ``(F, C, values_per_channel)`` (a view of ``data``); whole frames only."""
    frame_bytes = header.n_channels * values_per_channel * 4
    body = len(data) - header.size
    n_frames, rest = divmod(body, frame_bytes)
    if rest:
        start = header.size + n_frames * frame_bytes
        raise EmaFormatError(
            path,
            f"{what} data of {body} bytes is not a whole number of {frame_bytes}-byte frames "
            f"({header.n_channels} channels × {values_per_channel} float32); the partial frame starts here",
            offset=start,
        )
    if header.size == 0 and n_frames == 0:
        raise EmaFormatError(path, f"empty file: no {what} frames", offset=0)
    flat = np.frombuffer(data, dtype="<f4", count=n_frames * frame_bytes // 4, offset=header.size)
    return flat.reshape(n_frames, header.n_channels, values_per_channel)


def ag500_implausible(values: np.ndarray, offset: int = 0) -> tuple[str, int] | None:
    """Why headerless AG500 position frames are not an articulograph's output, or None if they could be.

    ``values`` holds float32 frames ``(F, 12, 7)`` read from byte ``offset``.  A
    sample (one channel in one frame) with NaN in x … rms is missing, which is
    allowed; every other sample must have coordinates within
    :data:`AG500_REACH_MM`, |phi| <= 360, |theta| <= 180 and rms >= 0.  Returns
    (what is wrong, byte offset of the first bad value).
    """
    fields = values[..., :6]
    with np.errstate(invalid="ignore"):
        missing = np.isnan(fields).any(axis=-1)
        ok = np.empty(fields.shape, dtype=bool)
        ok[..., :3] = np.abs(fields[..., :3]) <= AG500_REACH_MM
        ok[..., 3] = np.abs(fields[..., 3]) <= _ANGLE_LIMITS["phi"]
        ok[..., 4] = np.abs(fields[..., 4]) <= _ANGLE_LIMITS["theta"]
        ok[..., 5] = fields[..., 5] >= 0
    bad = ~ok & ~missing[..., None]
    if not bad.any():
        return None
    flat = int(np.flatnonzero(bad)[0])
    frame, rest = divmod(flat, fields.shape[1] * 6)
    channel, k = divmod(rest, 6)
    value, name = float(fields[frame, channel, k]), FIELDS[k]
    limit = {"phi": "|phi| <= 360 degrees", "theta": "|theta| <= 180 degrees", "rms": "rms >= 0"}.get(
        name, f"within {AG500_REACH_MM:g} mm of the centre")
    why = (f"frame {frame}, channel Ch{channel + 1}: {name} = {value:.6g}, but an articulograph writes {limit}")
    return why, offset + ((frame * fields.shape[1] + channel) * 7 + k) * 4


def amplitudes_implausible(values: np.ndarray, offset: int = 0) -> tuple[str, int] | None:
    """Why headerless AG500 amplitude frames ``(F, 12, 6)`` cannot be measured ones, or None.

    NaN (a dropped sample) is allowed; every other value must be finite with
    |amplitude| <= :data:`AG500_MAX_AMPLITUDE`.
    """
    with np.errstate(invalid="ignore"):
        bad = ~(np.abs(values) <= AG500_MAX_AMPLITUDE) & ~np.isnan(values)
    if not bad.any():
        return None
    flat = int(np.flatnonzero(bad)[0])
    frame, rest = divmod(flat, values.shape[1] * values.shape[2])
    channel, k = divmod(rest, values.shape[2])
    why = (f"frame {frame}, channel Ch{channel + 1}, transmitter {k + 1}: amplitude "
           f"{float(values[frame, channel, k]):.6g}, but a coil gives |amplitude| <= {AG500_MAX_AMPLITUDE:g}")
    return why, offset + 4 * flat


def _refuse_implausible(path: PathLike, found: tuple[str, int] | None, raw: np.ndarray, what: str) -> None:
    """Raise "not a recognised EMA file" when ``found`` names a bad value or ``raw`` holds no sample."""
    if found is None and not np.any((raw != 0) & ~np.isnan(raw)):
        found = ("every value is zero or NaN: there is no recorded sample", 0)
    if found is not None:
        why, offset = found
        raise EmaFormatError(path, f"not a recognised EMA file: as a headerless AG500 {what} (the only "
                             f"format a file without header can be), {why}", offset=offset)


def channel_coil_names(n: int, channel_names: ChannelNames) -> list[str]:
    """Coil names for ``n`` sockets: ``Ch1 … ChN``, renamed by a {socket: name} map or a list in socket order."""
    names = [f"Ch{i + 1}" for i in range(n)]
    if isinstance(channel_names, Mapping):
        for socket, name in channel_names.items():
            if not 1 <= int(socket) <= n:
                raise SettingsError(f"channel_names: socket {socket} outside 1…{n}")
            names[int(socket) - 1] = str(name)
    elif channel_names is not None:
        given = [str(c) for c in channel_names]
        if len(given) > n:
            raise SettingsError(f"channel_names has {len(given)} names for {n} channels")
        names[: len(given)] = given
    return names


def raw_to_recording(
    raw: np.ndarray,
    rate: float,
    *,
    source: str,
    meta: dict[str, Any],
    channel_names: ChannelNames,
    rms_max: float | None,
    drop_inactive: bool,
    path: PathLike,
) -> Recording:
    """Raw Carstens samples ``(F, C, 7)`` (x, y, z, phi, theta, rms, extra; mm, degrees; any float dtype) → a
    canonical Recording (shared by all readers)."""
    n_frames, n_ch, _ = raw.shape
    names = channel_coil_names(n_ch, channel_names)
    inactive = inactive_channels(raw)
    keep = np.flatnonzero(~inactive) if drop_inactive else np.arange(n_ch)
    if keep.size != n_ch:
        raw, inactive = raw[:, keep], inactive[keep]
    names = [names[i] for i in keep]
    arrays = carstens_arrays(raw, unused=inactive)  # their positions and axes become NaN below
    valid = arrays.finite & ~inactive[None, :]
    if rms_max is not None:
        with np.errstate(invalid="ignore"):
            valid &= ~(arrays.extra["rms"] > rms_max)
    for run in runs(np.flatnonzero(inactive)):  # a pass per run of sockets, not a boolean-mask index
        arrays.positions[:, run] = np.nan
        arrays.axes[:, run] = np.nan
    meta = dict(meta)
    meta.update(
        units="mm",
        sockets=[int(i) + 1 for i in keep],
        inactive_channels=[n for n, off in zip(names, inactive, strict=True) if off],
        extra=arrays.extra,
    )
    if drop_inactive:
        meta["dropped_channels"] = [f"Ch{i + 1}" for i in np.flatnonzero(np.isin(np.arange(n_ch), keep, invert=True))]
    try:  # valid excludes every sample whose position or axis is not finite
        return Recording.from_checked_arrays(coils=tuple(names), times=np.arange(n_frames) / rate,
                                             positions=arrays.positions, orientations=arrays.axes, valid=valid,
                                             sample_rate=rate, source=source, meta=meta)
    except ValueError as exc:  # e.g. channel names that repeat
        raise EmaFormatError(path, f"the file does not describe a valid recording: {exc}") from None


def header_meta(header: CarstensHeader) -> dict[str, Any]:
    return {"version": header.version, "header": dict(header.fields), "header_size": header.size}


def read_pos(
    path: PathLike,
    *,
    channel_names: ChannelNames = None,
    rms_max: float | None = None,
    drop_inactive: bool = False,
    check_values: bool = False,
) -> Recording:
    """Read an AG500 (headerless) or AG50x V001–V003 ``.pos`` file; positions mm, canonical axes.

    Channels that are exactly zero for the whole file (empty sockets) stay in the
    Recording as all-invalid coils listed in ``meta["inactive_channels"]`` so that
    socket numbering is stable; ``drop_inactive=True`` removes them instead.
    ``rms_max`` marks samples whose fit rms exceeds it as invalid.  Raw phi/theta,
    rms and extra are kept in ``meta["extra"]``.  ``check_values=True`` refuses a
    headerless file whose values no articulograph writes (:func:`ag500_implausible`)
    or that holds only zeros and NaN: a file without header is AG500 only by its
    values, so :func:`~.readers.read_recording` sets it.
    """
    data = map_input(path)  # the float32 records are read from the mapping, field by field
    header = parse_ag50x_header(data, path)
    if "Calf_Channel_0" in header.fields:
        raise EmaFormatError(
            path, "this is an AG50x amplitude (.amp) file (header has Calf_Channel_0); use read_amplitudes",
            line=header.key_lines["Calf_Channel_0"],
        )
    raw = _records(data, header, 7, path, "position")  # float32: converted field by field
    if check_values and header.size == 0:
        _refuse_implausible(path, ag500_implausible(raw), raw, ".pos")
    source = "carstens-ag500-pos" if header.size == 0 else "carstens-ag50x-pos"
    return raw_to_recording(raw, header.sample_rate, source=source, meta=header_meta(header),
                         channel_names=channel_names, rms_max=rms_max, drop_inactive=drop_inactive, path=path)


@dataclasses.dataclass
class Amplitudes:
    """Raw transmitter amplitudes of a Carstens ``.amp`` file (input of a future position solver)."""

    amps: np.ndarray  # (F, C, T) float64, transmitter index fastest in the file
    sample_rate: float  # Hz
    n_transmitters: int  # 6 for AG500, 9 for AG50x
    calibration: np.ndarray | None  # (C, T) from Calf_Channel_i lines (AG50x), NaN rows where absent
    header: dict[str, str]
    source: str

    @property
    def n_frames(self) -> int:
        return int(self.amps.shape[0])

    @property
    def n_channels(self) -> int:
        return int(self.amps.shape[1])


def read_amplitudes(path: PathLike, *, check_values: bool = False) -> Amplitudes:
    """Read an AG500 (headerless, 12 × 6 float32 per sample) or AG50x (header, C × 9) ``.amp`` file.

    ``check_values=True`` refuses a headerless file whose values no coil gives
    (:func:`amplitudes_implausible`) or that holds only zeros and NaN.
    """
    data = read_input(path)
    header = parse_ag50x_header(data, path)
    n_tx = _AG500_TRANSMITTERS if header.size == 0 else _AG50X_TRANSMITTERS
    calibration = None
    if header.size:
        if "Calf_Channel_0" not in header.fields:
            raise EmaFormatError(path, "AG50x header has no Calf_Channel_0 line: not an amplitude file", line=3)
        calibration = np.full((header.n_channels, n_tx), np.nan)
        for key, value in header.fields.items():
            match = re.fullmatch(r"Calf_Channel_(\d+)", key)
            if match:
                calibration[_calf_channel(key, value, header, n_tx, path)] = value.strip()[1:-1].split()
    amps = _frames(data, header, n_tx, path, "amplitude")
    if check_values and header.size == 0:
        _refuse_implausible(path, amplitudes_implausible(amps), amps, ".amp")
    return Amplitudes(
        amps=amps, sample_rate=header.sample_rate, n_transmitters=n_tx, calibration=calibration,
        header=dict(header.fields), source="carstens-ag500-amp" if header.size == 0 else "carstens-ag50x-amp",
    )


def _calf_channel(key: str, value: str, header: CarstensHeader, n_tx: int, path: PathLike) -> int:
    """Channel index of a ``Calf_Channel_<i>=[ v1 … v9 ]`` line, after checking its syntax."""
    ch, numbers = int(key.rsplit("_", 1)[1]), value.strip()[1:-1].split()
    ok = value.strip().startswith("[") and value.strip().endswith("]") and len(numbers) == n_tx
    if not (ok and all(is_plain_number(t) for t in numbers) and ch < header.n_channels):
        raise EmaFormatError(path, f"expected '{key}=[ v1 … v{n_tx} ]' for a channel below "
                             f"{header.n_channels}, got {value[:60]!r}", line=header.key_lines[key])
    return ch


