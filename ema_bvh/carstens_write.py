"""Writing a Recording as a Carstens AG50x .pos file (V003 header, float32 samples in Carstens axes)."""

from __future__ import annotations

from typing import Any

import numpy as np

from .atomic import atomic_write
from .axes import CARSTENS_TO_CANONICAL, axis_to_phi_theta, to_canonical
from .carstens import AG500_CHANNELS, AG500_RATE, PathLike
from .errors import SettingsError
from .recording import Recording

__all__ = ["recording_to_raw", "write_pos"]


def _header_line(key: str, value: Any) -> str:
    text = f"{key}={value}"
    if any(c in text for c in "\n\r\0"):
        raise SettingsError(f"header entry {key!r} contains a line break or NUL")
    return text + "\n"


def _rate_text(rate: float) -> str:
    return str(int(rate)) if float(rate).is_integer() else repr(float(rate))


def write_pos(
    recording: Recording | np.ndarray,
    path: PathLike,
    *,
    version: str = "ag500",
    sample_rate: float | None = None,
) -> None:
    """Write a Carstens ``.pos``: ``version="ag500"`` (headerless, 12 channels, 200 Hz) or ``"ag50x"`` (V003).

    A Recording is converted back to Carstens axes (positions and coil axes →
    phi/theta, 0 without orientations); rms and extra come from ``meta["extra"]``
    when present, else 0;
    invalid samples are written as NaN, inactive channels as zeros.  Coil names
    are not stored (``.pos`` knows only socket numbers).  AG500 output is padded
    with all-zero channels up to 12, which read back as inactive.  An ndarray
    ``(F, C, 7)`` is taken as raw samples already in Carstens order and axes.
    """
    if version not in ("ag500", "ag50x"):
        raise SettingsError(f"version must be 'ag500' or 'ag50x', got {version!r}")
    header_fields: dict[str, str] = {}
    if isinstance(recording, Recording):
        raw = recording_to_raw(recording)
        rate = recording.sample_rate if sample_rate is None else float(sample_rate)
        header_fields = dict(recording.meta.get("header", {})) if recording.source.startswith("carstens") else {}
    else:
        raw = np.asarray(recording, dtype=np.float64)
        if raw.ndim != 3 or raw.shape[2] != 7:
            raise SettingsError(f"raw samples must have shape (F, C, 7), got {raw.shape}")
        rate = AG500_RATE if sample_rate is None else float(sample_rate)
    n_frames, n_ch, _ = raw.shape
    if version == "ag500":
        if n_ch > AG500_CHANNELS:
            raise SettingsError(f"an AG500 .pos holds 12 channels, got {n_ch}; use version='ag50x'")
        if rate != AG500_RATE:
            raise SettingsError(f"an AG500 .pos is 200 Hz by definition, got {rate:g} Hz; use version='ag50x'")
        raw = np.concatenate([raw, np.zeros((n_frames, AG500_CHANNELS - n_ch, 7))], axis=1)
        head = b""
    else:
        if not (np.isfinite(rate) and rate > 0):
            raise SettingsError(f"sample rate must be positive, got {rate}")
        lines = [_header_line("NumberOfChannels", n_ch), _header_line("SamplingFrequencyHz", _rate_text(rate))]
        lines += [_header_line(k, v) for k, v in header_fields.items()
                  if k not in ("NumberOfChannels", "SamplingFrequencyHz") and not k.startswith("Calf_")]
        text = "".join(lines).encode("latin-1", errors="replace")
        base = len(b"AG50xDATA_V003\n00000000\n") + len(text) + 1  # at least one NUL after the text
        size = -(-base // 512) * 512
        head = b"AG50xDATA_V003\n" + f"{size:08d}\n".encode() + text
        head += b"\0" * (size - len(head))
    with atomic_write(path, "wb") as fh:
        fh.write(head)
        fh.write(raw.astype("<f4").tobytes())


def recording_to_raw(rec: Recording) -> np.ndarray:
    """Canonical Recording → raw Carstens samples ``(F, C, 7)`` (inverse of :func:`raw_to_recording`)."""
    back = CARSTENS_TO_CANONICAL.T
    raw = np.zeros((rec.n_frames, rec.n_coils, 7))
    raw[..., 0:3] = to_canonical(rec.positions, back)
    if rec.orientations is not None:
        phi, theta = axis_to_phi_theta(to_canonical(rec.orientations, back))
        raw[..., 3], raw[..., 4] = phi, theta
    for k, name in ((5, "rms"), (6, "extra")):
        values = rec.meta.get("extra", {}).get(name)
        if values is not None and np.shape(values) == (rec.n_frames, rec.n_coils):
            raw[..., k] = values
    raw[..., 0:6][~rec.valid] = np.nan
    inactive = set(rec.meta.get("inactive_channels", ()))
    for c, name in enumerate(rec.coils):
        if name in inactive:
            raw[:, c] = 0.0
    return raw
