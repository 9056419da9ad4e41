"""The synthetic speaker's sound: a buzz through formant resonators that follow its tongue and jaw, and a WAV writer."""

from __future__ import annotations

import os
import wave
from pathlib import Path

import numpy as np

from .atomic import atomic_write
from .errors import SettingsError
from .recording import Recording
from .synth import GroundTruth, SyntheticSpeaker, synthetic_ground_truth

__all__ = ["synthetic_audio", "write_wav"]


def _audio_controls(source) -> tuple[np.ndarray, np.ndarray, float, float, int]:
    """Opening envelope (0..1), tongue frontness (0..1) per frame, frame rate, duration, seed."""
    if isinstance(source, Recording):
        rec = source
        opening = np.full(rec.n_frames, np.nan)
        for a, b in (("jaw", "ref"), ("lowerlip", "upperlip")):
            if a in rec.coils and b in rec.coils:
                opening = np.linalg.norm(rec.position(a) - rec.position(b), axis=1)
                break
        front = -rec.position("T2")[:, 1] if "T2" in rec.coils else np.zeros(rec.n_frames)
        controls = []
        for sig in (opening, front):
            ok = np.isfinite(sig)
            if ok.sum() < 2:
                controls.append(np.full(rec.n_frames, 0.5))
                continue
            sig = np.interp(np.arange(len(sig)), np.flatnonzero(ok), sig[ok])
            lo, hi = np.percentile(sig, [10, 99])
            controls.append(np.clip((sig - lo) / max(hi - lo, 1e-9), 0, 1))
        return controls[0], controls[1], rec.sample_rate, rec.duration_s, int(rec.meta.get("seed", 0))
    truth = source if isinstance(source, GroundTruth) else synthetic_ground_truth(source)
    sp = truth.speaker
    env = np.clip((truth.jaw_angle_deg - 1.8) / (sp.jaw_max_deg - 4.0), 0, 1)
    front = 0.5 + 0.5 * truth.articulation["body_front"]
    return env, front, sp.sample_rate, truth.times.shape[0] / sp.sample_rate, sp.seed


def _resonate(x: np.ndarray, freq: float, bandwidth: float, rate: float) -> np.ndarray:
    """Second-order resonator at ``freq`` Hz with unit gain at its peak."""
    from scipy.signal import lfilter

    r, w = np.exp(-np.pi * bandwidth / rate), 2 * np.pi * freq / rate
    a = [1.0, -2 * r * np.cos(w), r * r]
    gain = abs(np.polyval(a[::-1], np.exp(-1j * w)))
    return lfilter([gain], a, x)


def synthetic_audio(source: Recording | SyntheticSpeaker | GroundTruth | None = None,
                    sample_rate: int = 16000) -> np.ndarray:
    """A speech-like mono signal (float32, -1..1) as long as the recording, loud where the mouth opens.

    A glottal pulse train (~120 Hz) through formant resonators: F1 follows the
    opening (jaw angle, or jaw–ref distance for a Recording), F2 the tongue body.
    """
    if sample_rate <= 0:
        raise SettingsError(f"sample_rate must be positive, got {sample_rate!r}")
    env_f, front_f, frame_rate, duration, seed = _audio_controls(source)
    n = round(duration * sample_rate)
    t = np.arange(n) / sample_rate
    frame_t = np.arange(len(env_f)) / frame_rate
    env, front = np.interp(t, frame_t, env_f), np.interp(t, frame_t, front_f)
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 16000])
    f0 = 118.0 * (1 + 0.06 * np.sin(2 * np.pi * 0.21 * t) + 0.03 * np.sin(2 * np.pi * 3.1 * t) + 0.05 * env)
    frac = np.cumsum(f0 / sample_rate) % 1.0
    flow = np.where(frac < 0.6, np.sin(np.pi * frac / 0.6) ** 2, 0.0)
    excitation = np.diff(flow, prepend=0.0) + 0.01 * rng.standard_normal(n)
    out = np.zeros(n)
    for centre, value in zip((0.0, 0.5, 1.0), (300.0, 550.0, 800.0), strict=True):
        out += np.clip(1 - 2 * abs(env - centre), 0, 1) * _resonate(excitation, value, 90.0, sample_rate)
    for centre, value in zip((0.0, 0.5, 1.0), (900.0, 1500.0, 2200.0), strict=True):
        out += 0.6 * np.clip(1 - 2 * abs(front - centre), 0, 1) * _resonate(excitation, value, 120.0, sample_rate)
    out += 0.3 * _resonate(excitation, 2700.0, 160.0, sample_rate)
    out *= np.sqrt(env)
    peak = np.max(np.abs(out)) if n else 0.0
    return (out * (0.8 / peak if peak > 0 else 1.0)).astype(np.float32)


def write_wav(path: str | os.PathLike, samples: np.ndarray, rate: int = 16000) -> Path:
    """Write ``samples`` (N,) or (N, channels) in -1..1 as 16-bit PCM WAV, atomically."""
    data = np.nan_to_num(np.asarray(samples, dtype=np.float64))
    if data.ndim == 1:
        data = data[:, None]
    if data.ndim != 2 or data.shape[1] < 1:
        raise SettingsError(f"samples must have shape (N,) or (N, channels), got {np.shape(samples)}")
    if int(rate) != rate or rate <= 0:
        raise SettingsError(f"rate must be a positive whole number of Hz, got {rate!r}")
    pcm = np.round(np.clip(data, -1.0, 1.0) * 32767).astype("<i2")
    with atomic_write(path, "wb") as fh, wave.open(fh, "wb") as wav:
        wav.setnchannels(data.shape[1])
        wav.setsampwidth(2)
        wav.setframerate(int(rate))
        wav.writeframes(pcm.tobytes())
    return Path(path)
