"""Carstens AG500 position solver: raw amplitudes (``.amp``) → coil positions and axes.

The model is TAPADM's (:mod:`.ag500_model`, docs/formats.md, *AG500 amplitudes*); every sample
is fitted by Levenberg–Marquardt from its predecessor's result, as TAPADM does,
but many samples at once (:mod:`.ag500_track`).  The output is what reading the
equivalent ``.pos`` with :func:`~.carstens.read_pos` gives: canonical axes, mm,
``meta["extra"]`` with Carstens ``phi``, ``theta`` (degrees, Autokal frame),
``rms`` (TAPADM scaling ``sqrt(resnorm) · 2500/√6``) and ``extra`` (LM
iterations, negative where the sample failed), plus ``status`` (codes in
``meta["solver"]["status_codes"]``).

Calibration files: one row of 6 whitespace-separated factors per channel
(12 rows for an AG500; a single row applies to every channel), ``#`` starts a
comment; or a ``.npy`` array of shape (12, 6) or (6,).  Each factor multiplies
TAPADM's default ``s_i / H0`` for that channel and transmitter.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from .ag500_model import scale_factors
from .ag500_track import STATUS, TrackOptions, rms_from_cost, track
from .atomic import atomic_write
from .axes import axis_to_phi_theta, phi_theta_to_axis
from .carstens import Amplitudes, channel_coil_names, raw_to_recording, read_amplitudes
from .errors import EmaFormatError, SettingsError
from .recording import Recording

__all__ = ["load_calibration", "solve_amplitude_file", "solve_amplitudes", "write_amp"]

PathLike = str | os.PathLike
_AG500_CHANNELS, _AG500_TX = 12, 6
_MIN_AMPLITUDE_NORM = 0.04  # half the smallest ‖A‖ of a unit coil anywhere within 200 mm of the centre
_AG501_MESSAGE = (
    "AG50x (AG501) amplitudes have 9 transmitters whose geometry Carstens does not publish, so they "
    "can be read (read_amplitudes) but not solved here; convert them to .pos with the Carstens "
    "software (calcpos)"
)


def _check_factors(cal: np.ndarray, n_channels: int, path: PathLike | None) -> np.ndarray:
    """Calibration factors as (C, 6); raises naming the expected shape."""
    if cal.ndim == 1:
        cal = cal[None, :]
    if cal.ndim != 2 or cal.shape[1] != _AG500_TX or cal.shape[0] not in (1, n_channels):
        message = (f"calibration must hold 6 factors per channel: shape ({n_channels}, 6) or (6,), "
                   f"got {cal.shape}")
        raise SettingsError(message) if path is None else EmaFormatError(path, message)
    if not (np.isfinite(cal).all() and (cal != 0).all()):
        message = "calibration factors must be finite and non-zero"
        raise SettingsError(message) if path is None else EmaFormatError(path, message)
    return np.broadcast_to(cal, (n_channels, _AG500_TX)).astype(np.float64)


def load_calibration(calibration: PathLike | np.ndarray | None, n_channels: int = _AG500_CHANNELS):
    """Calibration factors (C, 6) from a text or ``.npy`` file or an array; ``None`` stays ``None``."""
    if calibration is None:
        return None
    if not isinstance(calibration, str | os.PathLike):
        return _check_factors(np.asarray(calibration, dtype=np.float64), n_channels, None)
    path = Path(calibration)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise EmaFormatError(path, f"cannot read calibration file: {exc.strerror or exc}") from None
    if data.startswith(b"\x93NUMPY"):
        try:
            import io

            cal = np.load(io.BytesIO(data), allow_pickle=False)
            cal = np.asarray(cal, dtype=np.float64)
        except (ValueError, TypeError, OSError) as exc:
            raise EmaFormatError(path, f"unreadable .npy calibration: {exc}") from None
        return _check_factors(cal, n_channels, path)
    rows = []
    text = data.decode("latin-1")
    for number, line in enumerate(text.splitlines(), start=1):
        tokens = line.split("#", 1)[0].split()
        if not tokens:
            continue
        try:
            values = [float(t) for t in tokens]
        except ValueError:
            raise EmaFormatError(path, f"calibration rows hold 6 numbers, got {line[:60]!r}", line=number) from None
        if len(values) != _AG500_TX:
            raise EmaFormatError(path, f"expected 6 factors per row (one row per channel), got {len(values)}",
                                 line=number)
        rows.append(values)
    if not rows:
        raise EmaFormatError(path, f"empty calibration file: expected {n_channels} rows of 6 factors", line=1)
    return _check_factors(np.array(rows), n_channels, path)


def write_amp(path: PathLike, amps: Amplitudes | np.ndarray) -> None:
    """Write a headerless AG500 ``.amp``: little-endian float32, 12 channels × 6 transmitters per frame.

    ``amps`` (F, C, 6) with C ≤ 12; missing channels are written as zeros (read
    back as empty sockets).
    """
    raw = np.asarray(amps.amps if isinstance(amps, Amplitudes) else amps, dtype=np.float64)
    if raw.ndim != 3 or raw.shape[2] != _AG500_TX or not 1 <= raw.shape[1] <= _AG500_CHANNELS:
        raise SettingsError(f"AG500 amplitudes must have shape (F, C ≤ 12, 6), got {raw.shape}")
    full = np.zeros((raw.shape[0], _AG500_CHANNELS, _AG500_TX))
    full[:, : raw.shape[1]] = raw
    with atomic_write(path, "wb") as fh:
        fh.write(full.astype("<f4").tobytes())


def _start_poses(start, n_coils: int):
    """User start values (5,) or (C, 5) as x, y, z mm, phi, theta degrees → positions, axes (C, 3)."""
    s = np.asarray(start, dtype=np.float64)
    s = np.broadcast_to(s, (n_coils, 5)) if s.shape in ((5,), (1, 5), (n_coils, 5)) else None
    if s is None or not np.isfinite(s).all():
        raise SettingsError(f"start must be finite (x, y, z, phi, theta) of shape (5,) or ({n_coils}, 5)")
    return s[:, :3].copy(), phi_theta_to_axis(s[:, 3], s[:, 4])


def solve_amplitudes(
    amps: Amplitudes | np.ndarray,
    calibration: PathLike | np.ndarray | None = None,
    *,
    sample_rate: float = 200.0,
    coil_names: Any = None,
    max_iter: int = 50,
    tol: float = 1e-2,
    rms_max: float | None = 50.0,
    max_radius_mm: float = 200.0,
    start: np.ndarray | None = None,
    drop_inactive: bool = False,
    path: PathLike | None = None,
) -> Recording:
    """Solve AG500 amplitudes (F, C, 6) (or an :class:`Amplitudes`) into a canonical :class:`Recording`.

    ``tol``: LM stops once a Gauss-Newton step is below ``tol`` mm and degrees
    (the remaining error is then far smaller).  Samples are invalid (NaN) when
    LM does not converge in ``max_iter`` steps (also from a global search), the
    fit rms exceeds ``rms_max`` (None: no limit) or the position lies more than
    ``max_radius_mm`` from the origin.  Non-finite amplitudes, and amplitude
    vectors too weak for any sensor in the volume (‖A‖ < 0.04), give invalid
    samples; channels that are all zero are empty sockets (as in read_pos).
    ``start``: optional start (x, y, z mm, phi, theta degrees, Autokal), (5,) or
    (C, 5), for the first frame (TAPADM ``-s``); the global search runs too and
    the better fit wins.  Coils are ``Ch1`` … unless ``coil_names`` (a list or
    {socket: name}) says otherwise; ``drop_inactive`` as in read_pos; ``path``
    only names the source in error messages.
    """
    a, sample_rate, source_meta = _amplitude_array(amps, sample_rate, path)
    n_coils = a.shape[1]
    cal = load_calibration(calibration, n_coils)
    names = channel_coil_names(n_coils, coil_names)
    if not (int(max_iter) >= 1 and float(tol) > 0 and float(max_radius_mm) > 0
            and (rms_max is None or float(rms_max) > 0)):
        raise SettingsError(f"need max_iter >= 1 and positive tol, max_radius_mm, rms_max; got {max_iter}, {tol}, "
                         f"{max_radius_mm}, {rms_max}")
    opts = TrackOptions(max_iter=int(max_iter), tol=float(tol), rms_max=None if rms_max is None else float(rms_max),
                        max_radius_mm=float(max_radius_mm))
    with np.errstate(invalid="ignore"):
        finite = np.isfinite(a).all(axis=-1)
        inactive = np.all(a == 0.0, axis=(0, 2))
    k = np.broadcast_to(scale_factors(cal), (n_coils, _AG500_TX))
    with np.errstate(invalid="ignore"):
        # within 200 mm of the centre a unit coil axis always gives ‖A / CF‖ ≥ 0.082: weaker is no sensor
        weak = np.linalg.norm(a / (k / scale_factors()), axis=-1) < _MIN_AMPLITUDE_NORM
    usable = finite & ~inactive[None, :] & ~weak
    if not usable.any():
        message = "no usable amplitudes: all non-finite, zero or too weak for a sensor in the volume"
        raise SettingsError(message) if path is None else EmaFormatError(path, message, offset=0)
    starts = None if start is None else _start_poses(start, n_coils)
    res = track(np.where(usable[..., None], a, 0.0), k, usable, opts, start=starts)

    raw = _raw_samples(res, inactive)
    meta = dict(source_meta)
    meta["solver"] = {
        "model": "TAPADM calcamps (AG500, 6 dipole transmitters)",
        "calibration": None if cal is None else cal.tolist(),
        "max_iter": opts.max_iter, "tol": opts.tol, "rms_max": opts.rms_max, "max_radius_mm": opts.max_radius_mm,
        "status_codes": dict(STATUS),
        "status_counts": {STATUS[int(s)]: int(n) for s, n in zip(*np.unique(res.status[:, ~inactive],
                                                                            return_counts=True), strict=True)},
    }
    rec = raw_to_recording(raw, float(sample_rate), source="carstens-ag500-amp", meta=meta,
                        channel_names=dict(enumerate(names, start=1)), rms_max=None, drop_inactive=drop_inactive,
                        path=path)
    keep = [names.index(c) for c in rec.coils]
    rec.meta["extra"]["status"] = res.status[:, keep].astype(np.int64)
    return rec


def solve_amplitude_file(
    path: PathLike,
    calibration: PathLike | np.ndarray | None = None,
    *,
    channel_names: Any = None,
    check_values: bool = False,
    **options: Any,
) -> Recording:
    """Read a Carstens ``.amp`` (:func:`~.carstens.read_amplitudes`) and solve it (:func:`solve_amplitudes`).

    AG500 files only: AG50x files (9 transmitters) raise :class:`EmaFormatError`.
    Bad calibration or unusable amplitudes raise before anything is computed;
    ``check_values=True`` also refuses values no coil gives (what
    :func:`~.readers.read_recording` asks for, as the file has no header).
    """
    amps = read_amplitudes(path, check_values=check_values)
    if amps.n_transmitters != _AG500_TX:
        raise EmaFormatError(path, _AG501_MESSAGE, line=1)
    if channel_names is not None:
        options.setdefault("coil_names", channel_names)
    return solve_amplitudes(amps, calibration, path=path, **options)


def _amplitude_array(amps: Amplitudes | np.ndarray, sample_rate: float, path: PathLike | None,
                     ) -> tuple[np.ndarray, float, dict[str, Any]]:
    """The amplitudes as float64 (F, C, 6), the sample rate and the file's header metadata; a clear error for
    AG501 (9-transmitter) data or another shape (EmaFormatError naming ``path``, else SettingsError)."""
    source_meta: dict[str, Any] = {}
    if isinstance(amps, Amplitudes):
        if amps.n_transmitters != _AG500_TX:
            raise EmaFormatError(path, _AG501_MESSAGE)
        sample_rate, source_meta = amps.sample_rate, {"header": dict(amps.header)}
        amps = amps.amps
    a = np.asarray(amps, dtype=np.float64)
    if a.ndim != 3 or a.shape[2] != _AG500_TX or a.shape[0] < 1 or a.shape[1] < 1:
        if a.ndim == 3 and a.shape[2] == 9:
            raise EmaFormatError(path, _AG501_MESSAGE)
        message = f"amplitudes must have shape (frames, channels, 6), got {a.shape}"
        raise SettingsError(message) if path is None else EmaFormatError(path, message)
    return a, sample_rate, source_meta


def _raw_samples(res: Any, inactive: np.ndarray) -> np.ndarray:
    """The solver's result as raw Carstens samples (F, C, 7): position, phi, theta, rms, ±iterations;
    NaN where it failed, zeros for empty sockets."""
    n_frames, n_coils = res.status.shape
    raw = np.full((n_frames, n_coils, 7), np.nan)
    ok = res.status == 0
    phi, theta = axis_to_phi_theta(res.o)
    raw[..., 0:3] = np.where(ok[..., None], res.p, np.nan)
    raw[..., 3] = np.where(ok, phi, np.nan)
    raw[..., 4] = np.where(ok, theta, np.nan)
    converged = (res.status == 0) | (res.status == 2) | (res.status == 3)
    raw[..., 5] = np.where(converged, rms_from_cost(res.cost), np.nan)
    raw[..., 6] = np.where(ok, res.iters, -res.iters)
    raw[:, inactive] = 0.0
    return raw
