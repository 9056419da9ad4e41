"""The data strip under a video: audio waveform or spectrogram, trajectories and the label tier (no bpy).

A strip is drawn once, as one PNG covering the whole recording (matplotlib's
Agg backend); the video then only moves a cursor across it, so it costs one
image per video instead of a plot per frame.  Rows, top to bottom: the audio
(``waveform`` or ``spectrogram``), one row per signal (any spec that
:func:`~ema_rig.ema_bvh.kinematics.parse_signal` reads: ``T1.z``, ``jaw``,
``T1.speed``, ``UL-LL`` …; a multi-component signal draws one line per
component) and the labels as text in their intervals.  Every row shares one
time axis that runs from pixel ``x0_px`` (EMA time ``t0_s``) to ``x1_px``
(``t1_s``), returned in :class:`StripImage` so the cursor lands on the right
sample.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ...ema_bvh.errors import SettingsError
from ...ema_bvh.recording import Recording

__all__ = ["AUDIO_ROWS", "StripImage", "draw_strip", "parse_strip"]

AUDIO_ROWS = ("waveform", "spectrogram")
_LEFT_PX = 92  # room for the row names and ranges
_RIGHT_PX = 8


@dataclasses.dataclass(frozen=True)
class StripImage:
    """A drawn strip: its PNG, size (px) and the pixel columns of EMA times ``t0_s`` and ``t1_s``."""

    path: Path
    size: tuple[int, int]
    t0_s: float
    t1_s: float
    x0_px: float
    x1_px: float

    def x_of(self, t_s: float) -> float:
        """Pixel column (from the left edge) of EMA time ``t_s``."""
        return self.x0_px + (t_s - self.t0_s) / (self.t1_s - self.t0_s) * (self.x1_px - self.x0_px)


def parse_strip(text: str | Sequence[str], coils: Sequence[str]) -> list[str]:
    """The strip's rows from ``"waveform,T1.z,jaw"``: at most one audio row (first), then signals.

    Signals are checked against ``coils`` now (ValueError naming the bad one), before anything is built.
    """
    from ...ema_bvh.kinematics import parse_signal

    items = [t.strip() for t in (text.split(",") if isinstance(text, str) else text)]
    items = [t for t in items if t]
    if not items:
        raise SettingsError("empty strip: give e.g. waveform,T1.z,jaw")
    audio = [t for t in items if t in AUDIO_ROWS]
    if len(audio) > 1:
        raise SettingsError(f"strip {','.join(items)}: choose one of waveform or spectrogram")
    for t in items:
        if t not in AUDIO_ROWS:
            parse_signal(t, coils)
    return audio + [t for t in items if t not in AUDIO_ROWS]


def _audio_row(ax: Any, kind: str, wav: Path, t0: float, t1: float, audio_start_s: float) -> None:
    from ...ema_bvh.audio import read_wav

    x, rate = read_wav(wav)
    if x.ndim > 1:
        x = x.mean(axis=1)
    t = audio_start_s + np.arange(len(x)) / rate
    keep = (t >= t0) & (t <= t1)
    x, t = x[keep], t[keep]
    if kind == "waveform" or len(x) < 512:
        step = max(1, len(x) // 4000)  # an envelope of min/max per bin: every peak stays visible
        n = len(x) // step * step
        if n:
            lo, hi = x[:n].reshape(-1, step).min(axis=1), x[:n].reshape(-1, step).max(axis=1)
            tb = t[:n].reshape(-1, step).mean(axis=1)
            ax.fill_between(tb, lo, hi, color="#333333", linewidth=0)
        ax.set_ylim(-1.05 * max(np.abs(x).max(initial=1e-3), 1e-3), 1.05 * max(np.abs(x).max(initial=1e-3), 1e-3))
    else:
        nfft = int(2 ** np.ceil(np.log2(0.008 * rate)))  # ~8 ms windows: a wide-band spectrogram
        with np.errstate(divide="ignore"):  # silence has no dB
            ax.specgram(x, NFFT=nfft, Fs=rate, noverlap=nfft // 2, xextent=(t[0], t[-1]), cmap="Greys",
                        scale="dB", mode="psd")
        ax.set_ylim(0, min(8000, rate / 2))
    ax.set_yticks([])


def draw_strip(rec: Recording, rows: Sequence[str], path: str | os.PathLike, size: tuple[int, int], *,
               wav: str | os.PathLike | None = None, audio_start_s: float = 0.0,
               labels: Sequence[Any] = (), t_range: tuple[float, float] | None = None,
               filter_hz: float | None = 20.0) -> StripImage:
    """Draw ``rows`` of ``rec`` (from :func:`parse_strip`) into a PNG of ``size`` (w, h) px.

    ``wav``: the sound for an audio row (its sample 0 at EMA time ``audio_start_s``; the row is
    left out when there is no sound).  ``labels`` (on the audio clock) become the bottom row.
    ``t_range`` (EMA s): the time axis, default the recording's first to last sample.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    from ...ema_bvh.kinematics import compute_signals

    w, h = (int(v) for v in size)
    t = rec.times
    t0, t1 = t_range if t_range is not None else (float(t[0]), float(t[-1]))
    if not t1 > t0:
        raise SettingsError(f"strip time range {t0}..{t1} is empty")
    audio = [r for r in rows if r in AUDIO_ROWS and wav is not None]
    sig_rows = [r for r in rows if r not in AUDIO_ROWS]
    signals = compute_signals(rec, sig_rows, filter_hz=filter_hz) if sig_rows else []
    n_rows = len(audio) + len(signals) + (1 if len(labels) else 0)
    if n_rows == 0:
        raise SettingsError("nothing to draw: no sound for the audio row, no signals and no labels")
    dpi = 100.0
    fig = Figure(figsize=(w / dpi, h / dpi), dpi=dpi, facecolor="white")
    left, right = min(_LEFT_PX, 0.3 * w) / w, 1.0 - min(_RIGHT_PX, 0.05 * w) / w  # narrow strips: narrower margins
    weights = [1.3] * len(audio) + [1.0] * len(signals) + ([0.55] if len(labels) else [])
    edges = 1.0 - np.concatenate([[0.0], np.cumsum(weights)]) / sum(weights) * 0.98 - 0.01
    font = max(5.0, min(9.0, 0.28 * h / n_rows))
    axes = []
    for k in range(n_rows):
        ax = fig.add_axes((left, edges[k + 1], right - left, edges[k] - edges[k + 1]))
        ax.set_xlim(t0, t1)
        ax.set_xticks([])
        for side in ("top", "right"):
            ax.spines[side].set_visible(False)
        ax.tick_params(labelsize=font * 0.8, length=2, pad=1)
        axes.append(ax)
    k = 0
    for kind in audio:
        _audio_row(axes[k], kind, Path(wav), t0, t1, audio_start_s)
        axes[k].set_ylabel("sound", rotation=0, ha="right", va="center", fontsize=font)
        k += 1
    for sig in signals:
        _signal_row(axes[k], sig, t, font)
        k += 1
    if len(labels):
        _label_row(axes[k], labels, t0, t1, audio_start_s, font)
    out = Path(path)
    fig.savefig(out, dpi=dpi, facecolor="white")
    return StripImage(out, (w, h), t0, t1, left * w, right * w)


_PALETTE = ("#c0392b", "#2471a3", "#1e8449", "#7d3c98")


def _signal_row(ax: Any, sig: Any, t: np.ndarray, font: float) -> None:
    """One signal's row: its components as lines, the value range in the label, a legend for several."""
    vals = sig.values if sig.values.ndim == 2 else sig.values[:, None]
    names = sig.components or ("",)
    for j in range(vals.shape[1]):
        ax.plot(t, vals[:, j], color=_PALETTE[j % len(_PALETTE)], linewidth=1.0,
                label=names[j] if len(names) > 1 else None)
    finite = vals[np.isfinite(vals)]
    span = ""
    if finite.size:
        lo, hi = float(finite.min()), float(finite.max())
        pad = max(0.08 * (hi - lo), 0.5)
        ax.set_ylim(lo - pad, hi + pad)
        span = f"\n{lo:.0f}…{hi:.0f}"
    ax.set_yticks([])
    if len(names) > 1:
        ax.legend(loc="upper right", fontsize=font * 0.75, frameon=False, ncol=len(names), borderpad=0,
                  handlelength=1.0, bbox_to_anchor=(1.0, 1.15))
    ax.set_ylabel(f"{sig.name} ({sig.unit}){span}", rotation=0, ha="right", va="center", fontsize=font * 0.9)


def _label_row(ax: Any, labels: Sequence[Any], t0: float, t1: float, audio_start_s: float, font: float) -> None:
    """The label tier: a line at each interval's start and its text in the middle."""
    ax.set_ylim(0, 1)
    ax.set_yticks([])
    ax.set_ylabel("labels", rotation=0, ha="right", va="center", fontsize=font)
    for lab in labels:
        a, b = lab.start_s + audio_start_s, lab.end_s + audio_start_s
        if b < t0 or a > t1:
            continue
        ax.axvline(max(a, t0), color="#999999", linewidth=0.6)
        if lab.text.strip():
            ax.text(0.5 * (max(a, t0) + min(b, t1)), 0.5, lab.text, ha="center", va="center", fontsize=font,
                    clip_on=True)
