"""Gesture landmarks out of Python: a CSV table, a Praat TextGrid point tier, and a plot of one gesture."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .atomic import atomic_write
from .errors import MissingPackageError
from .kinematics import (
    csv_cell,
)
from .landmarks import LANDMARKS, Gesture, GestureFinder

__all__ = ["landmark_rows", "plot_gesture", "write_landmarks_csv", "write_landmarks_textgrid"]


def landmark_rows(gestures: Sequence[Gesture]) -> tuple[list[str], list[list[Any]]]:
    """Header (units in brackets) and one row per gesture: times, positions and speeds at each landmark."""
    comps: list[str] = []
    for g in gestures:
        for c in g.components:
            if c not in comps:
                comps.append(c)
    header = ["source", "signal", "label", "window start (s)", "window end (s)"]
    header += [f"{k} (s)" for k in LANDMARKS]
    header += [f"{k} {c} (mm)" for c in comps for k in LANDMARKS]
    header += [f"{k} speed (mm/s)" for k in LANDMARKS]
    header += ["pd (mm)", "pd2 (mm)", "invalid samples", "note"]
    rows = []
    for g in gestures:
        row: list[Any] = [g.source, g.signal, g.label, g.window[0], g.window[1]]
        row += [g.time.get(k) for k in LANDMARKS]
        for c in comps:
            i = g.components.index(c) if c in g.components else None
            row += [None if i is None or k not in g.position else float(g.position[k][i]) for k in LANDMARKS]
        row += [g.speed.get(k) for k in LANDMARKS]
        row += [g.peak_displacement if g.found else None, g.peak_displacement2 if g.found else None,
                g.invalid_samples if g.found else None, g.note]
        rows.append(row)
    return header, rows


def write_landmarks_csv(path: str | os.PathLike, gestures: Sequence[Gesture]) -> Path:
    """The landmark table as CSV (one row per gesture; empty cells where nothing was found)."""
    header, rows = landmark_rows(gestures)
    p = Path(path)
    with atomic_write(p, "w") as fh:
        fh.write(",".join(csv_cell(h) for h in header) + "\n")
        seconds = [h.endswith("(s)") for h in header]
        for row in rows:
            fh.write(",".join(csv_cell(v, s) for v, s in zip(row, seconds, strict=True)) + "\n")
    return p


def _tg_text(text: str) -> str:
    return '"' + text.replace('"', '""') + '"'


def write_landmarks_textgrid(path: str | os.PathLike, gestures: Sequence[Gesture], *, xmin: float, xmax: float,
                             tier_names: dict[str, str] | None = None) -> Path:
    """A Praat TextGrid (long text format, UTF-8) with one point tier per signal, marks ``GONS`` … ``GOFFS``.

    Points of one tier are sorted by time; landmarks of neighbouring gestures that
    fall on the same time are joined in one mark (``GOFFS+GONS``), as Praat allows
    only one point per time.  ``xmin``/``xmax`` are widened to cover every point.
    """
    tiers: dict[str, dict[float, list[str]]] = {}
    for g in gestures:
        tier = tiers.setdefault(g.signal, {})
        for k in LANDMARKS:
            if k in g.time:
                tier.setdefault(round(g.time[k], 9), []).append(k.upper())
    names = tier_names or {}
    all_t = [t for tier in tiers.values() for t in tier]
    lo = min([xmin, *all_t]) if all_t else xmin
    hi = max([xmax, *all_t]) if all_t else xmax
    if not hi > lo:
        hi = lo + 1e-3
    lines = ['File type = "ooTextFile"', 'Object class = "TextGrid"', "", f"xmin = {lo!r}", f"xmax = {hi!r}"]
    lines += ["tiers? <exists>", f"size = {len(tiers)}", "item []:"] if tiers else ["tiers? <absent>"]
    for i, (signal, tier) in enumerate(tiers.items(), 1):
        lines += [f"    item [{i}]:", '        class = "TextTier"', f"        name = {_tg_text(names.get(signal, signal))}",
                  f"        xmin = {lo!r}", f"        xmax = {hi!r}", f"        points: size = {len(tier)}"]
        for j, t in enumerate(sorted(tier), 1):
            lines += [f"        points [{j}]:", f"            number = {t!r}",
                      f"            mark = {_tg_text('+'.join(tier[t]))}"]
    p = Path(path)
    with atomic_write(p, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    return p


def plot_gesture(path: str | os.PathLike, finder: GestureFinder, gesture: Gesture, *, margin_s: float = 0.1) -> Path:
    """A PNG of one token: position components (mm) above, speed (mm/s) below, landmarks as lines."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise MissingPackageError("--plot needs matplotlib: pip install 'ema-rig[plot]'") from None
    sig = finder.signal
    a, b = gesture.window
    if gesture.found:
        a, b = min(a, gesture.time["gons"]), max(b, gesture.time["goffs"])
    sel = (finder.times >= a - margin_s) & (finder.times <= b + margin_s)
    t = finder.times[sel]
    fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(7, 5), constrained_layout=True)
    for i, c in enumerate(sig.components):
        ax1.plot(t, sig.values[sel, i], label=c)
    ax1.set_ylabel("position (mm)")
    ax1.legend(loc="upper right", fontsize=8)
    ax2.plot(t, finder.speed[sel], color="k", label="speed")
    ax2.set_ylabel("speed (mm/s)")
    ax2.set_xlabel("time (s)")
    title = f"{sig.name}" + (f" — {gesture.label}" if gesture.label else "")
    if gesture.found:
        for ax in (ax1, ax2):
            ax.axvspan(gesture.time["nons"], gesture.time["noffs"], color="tab:green", alpha=0.2)
            ax.axvspan(gesture.time["gons"], gesture.time["goffs"], color="tab:green", alpha=0.08)
            for k in LANDMARKS:
                ax.axvline(gesture.time[k], color="tab:red", lw=0.8, ls=":")
        top = ax2.get_ylim()[1]
        for k in LANDMARKS:
            ax2.text(gesture.time[k], top, k.upper(), rotation=90, va="top", ha="right", fontsize=7)
    else:
        title += f" (no gesture: {gesture.note})"
    ax1.set_title(title, fontsize=10)
    p = Path(path)
    with atomic_write(p, "wb") as fh:
        fig.savefig(fh, format="png", dpi=110)
    plt.close(fig)
    return p
