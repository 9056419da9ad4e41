"""Write a :class:`Recording` as BVH: one Y-up ROOT (or JOINT) per coil, absolute positions.

Contract (see also :func:`write_bvh`):

* axes: canonical (x left, y back, z up) → BVH (x, z, −y), so Blender's default
  BVH import (forward −Z, up Y) puts every coil back at its canonical position;
* units: millimetres × ``scale`` (import into Blender with ``global_scale=0.001``);
* positions are absolute: each position channel holds the full coordinate and
  the OFFSET is the coil's first valid position (docs/bvh.md);
* orientation (``rotation="euler"``): per coil a pole axis p and rest axis a are
  chosen (:mod:`.orientation`); the End Site lies along a and the Euler channels
  ``<p> <q> <a>`` = (φ, −θ, 0) satisfy R · a = n exactly;
* no NaN is ever written: invalid samples hold the last valid value.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import warnings
from pathlib import Path

import numpy as np

from .atomic import atomic_write
from .axes import normalize
from .errors import SettingsError
from .orientation import CANONICAL_TO_BVH, axis_to_euler, choose_pole, pole_channels, sign_continuous
from .recording import Recording

__all__ = ["BvhWriteReport", "unique_names", "write_bvh"]

_ROTATION_MODES = ("euler", "normal", "none")
_POLES = {"auto": None, "x": 0, "y": 2, "z": 1}  # canonical axis name → BVH axis index
_CHUNK_ROWS = 32768


@dataclasses.dataclass(frozen=True)
class BvhWriteReport:
    """What :func:`write_bvh` wrote.  Dicts are keyed by the Recording's coil names."""

    path: Path
    frames: int
    coils: tuple[str, ...]
    names: dict[str, str]  # coil → name written in the file (whitespace replaced)
    held_samples: dict[str, int]  # invalid samples replaced by the last (or first) valid one
    sign_flips: dict[str, int]  # axis sign flips applied for continuity (rotation="euler")
    rotation_orders: dict[str, str]  # rotation channel letters, e.g. "ZYX"; "" without rotations
    rotation: str
    single_root: bool


# ----------------------------------------------------------------- formatting
def _digit_tables() -> tuple[np.ndarray, np.ndarray]:
    dig4 = np.frombuffer("".join(f"{i:04d}" for i in range(10000)).encode(), np.uint8).reshape(10000, 4)
    signed = [str(i).rjust(5) for i in range(10000)] + [("-" + str(i)).rjust(5) for i in range(10000)]
    int5 = np.frombuffer("".join(signed).encode(), np.uint8).reshape(20000, 5)
    return dig4, int5


_DIG4, _INT5 = _digit_tables()
_SPACE, _DOT, _NL, _ZERO = 32, 46, 10, 48
_MAX_FAST = 1e8  # |value| limit of the table formatter (9 integer digits with sign)


def _format_column(col: np.ndarray, decimals: int) -> np.ndarray:
    """ASCII bytes (n, width) of ``'%.{decimals}f '`` for every value; all-zero columns give ``'0 '``."""
    n = col.shape[0]
    if not col.any():
        field = np.empty((n, 2), np.uint8)
        field[:, 0], field[:, 1] = _ZERO, _SPACE
        return field
    unit = 10**decimals
    v = np.rint(col * unit).astype(np.int64)
    neg = v < 0
    ip, fp = np.divmod(np.abs(v), unit)
    width = len(str(int(ip.max()))) + int(neg.any())
    sign_off = neg * 10000
    if ip.max() < 10000:
        int_bytes = _INT5[ip + sign_off][:, 5 - width:]
    else:
        hi, lo = np.divmod(ip, 10000)
        big = np.concatenate([_INT5[hi + sign_off], _DIG4[lo]], axis=1)
        small = np.concatenate([np.full((n, 4), _SPACE, np.uint8), _INT5[lo + sign_off]], axis=1)
        int_bytes = np.where((hi > 0)[:, None], big, small)[:, 9 - width:]
    field = np.empty((n, width + (decimals + 1 if decimals else 0) + 1), np.uint8)
    field[:, :width] = int_bytes
    if decimals:
        field[:, width] = _DOT
        if decimals <= 4:
            field[:, width + 1:width + 1 + decimals] = _DIG4[fp * 10 ** (4 - decimals)][:, :decimals]
        else:
            hi, lo = np.divmod(fp, 10 ** (decimals - 4))
            field[:, width + 1:width + 5] = _DIG4[hi]
            field[:, width + 5:width + 1 + decimals] = _DIG4[lo * 10 ** (8 - decimals)][:, :decimals - 4]
    field[:, -1] = _SPACE
    return field


def _format_block(values: np.ndarray, decimals: list[int]) -> bytes:
    """Motion rows for ``values`` (n, m): fixed decimals per column, space separated, one row per line.

    Vectorised through digit lookup tables (about 4× faster than ``%`` formatting);
    falls back to Python formatting for absurdly large values.
    """
    if values.shape[1] == 0:
        return b"\n" * values.shape[0]
    if not np.isfinite(values).all():
        raise SettingsError("internal error: non-finite value reached the BVH formatter")
    if np.abs(values).max(initial=0.0) >= _MAX_FAST:
        row = " ".join(f"%.{d}f" for d in decimals) + "\n"
        return "".join(row % tuple(r) for r in values.tolist()).encode("ascii")
    out = np.hstack([_format_column(values[:, c], d) for c, d in enumerate(decimals)])
    out[:, -1] = _NL
    return out.tobytes()


# ----------------------------------------------------------------- preparation
def unique_names(names: list[str]) -> list[str]:
    """``names`` with repeats renamed ``name.001``, ``name.002`` … (Blender's style); linear time.

    The first occurrence keeps its name; a suffix already taken (by an earlier
    name) is skipped.
    """
    out: list[str] = []
    used: set[str] = set()
    last: dict[str, int] = {}  # suffixes 1 … last[name] of name are taken
    for name in names:
        new = name
        if new in used:
            k = last.get(name, 0)
            while new in used:
                k += 1
                new = f"{name}.{k:03d}"
            last[name] = k
        used.add(new)
        out.append(new)
    return out


def _file_names(coils: tuple[str, ...]) -> list[str]:
    """Coil names as BVH node names: whitespace and braces replaced, repeats made unique."""
    return unique_names([re.sub(r"[\s{}]+", "_", coil.strip()) or f"coil{i}" for i, coil in enumerate(coils)])


def _hold(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Replace invalid samples of ``values`` (F, C, 3) by the last valid one (leading gaps: first valid)."""
    n_frames, n_coils = valid.shape
    if n_frames == 0:
        return values.copy()
    idx = np.where(valid, np.arange(n_frames)[:, None], -1)
    np.maximum.accumulate(idx, axis=0, out=idx)
    first = valid.argmax(axis=0)
    idx = np.where(idx < 0, first[None, :], idx)
    out = values[idx, np.arange(n_coils)[None, :]]
    out[:, ~valid.any(axis=0)] = 0.0
    return out


def _fmt(x: float) -> str:
    return f"{x:.6f}".rstrip("0").rstrip(".") if x != 0 else "0"


def _header(names, offsets, channels, end_sites, single_root, n_frames, frame_time) -> str:
    lines = ["HIERARCHY"]
    indent = ""
    if single_root:
        dummy, k, taken = "__0", 0, set(names)
        while dummy in taken:
            k += 1
            dummy = f"__{k}"
        lines += [f"ROOT {dummy}", "{", "\tOFFSET 0 0 0", "\tCHANNELS 0"]
        indent = "\t"
    kind = "JOINT" if single_root else "ROOT"
    for name, off, chans, end in zip(names, offsets, channels, end_sites, strict=True):
        t = indent
        lines += [
            f"{t}{kind} {name}",
            f"{t}{{",
            f"{t}\tOFFSET {' '.join(_fmt(v) for v in off)}",
            f"{t}\tCHANNELS {len(chans)} {' '.join(chans)}".rstrip(),
            f"{t}\tEnd Site",
            f"{t}\t{{",
            f"{t}\t\tOFFSET {' '.join(_fmt(v) for v in end)}",
            f"{t}\t}}",
            f"{t}}}",
        ]
    if single_root:
        lines.append("}")
    time_text = f"{frame_time:.8f}" if frame_time >= 1e-4 else f"{frame_time:.8g}"
    lines += ["MOTION", f"Frames: {n_frames}", f"Frame Time: {time_text}"]
    return "\n".join(lines) + "\n"


def write_bvh(
    recording: Recording,
    path: str | os.PathLike,
    rotation: str = "euler",
    single_root: bool = False,
    scale: float = 1.0,
    end_site_mm: float = 5.0,
    *,
    pole: str = "auto",
    sign_continuity: bool = True,
) -> BvhWriteReport:
    """Write ``recording`` to ``path`` as Y-up BVH in mm × ``scale``; return what was written.

    ``rotation``: ``"euler"`` (coil axis as Euler angles, R · a = n; zero angles
    when the recording has no orientations), ``"normal"`` (raw axis components
    in the rotation channels, not interpretable as Euler angles) or ``"none"``
    (position channels only).  ``single_root`` nests the coils as JOINTs of a
    channel-less ``ROOT __0`` (for bvhio, ``bvh`` and similar libraries).
    ``pole``: BVH axis the Euler encoding is singular along: ``"auto"`` (per
    coil, the axis the coil direction stays farthest from) or the canonical
    axis ``"x"``, ``"y"``, ``"z"``.  ``sign_continuity`` flips n when it points
    away from the previous sample's axis.  Invalid samples are held (never
    NaN) and reported with one warning.
    """
    scale = _check_options(recording, rotation, pole, scale, end_site_mm)
    n_frames, n_coils = recording.n_frames, recording.n_coils
    valid = recording.valid.copy()
    axes = None
    if recording.orientations is not None and rotation != "none":
        axes = normalize(recording.orientations @ CANONICAL_TO_BVH.T)
        valid &= np.isfinite(axes).all(axis=-1)
    positions = _hold(recording.positions @ CANONICAL_TO_BVH.T * scale, valid)
    held = {c: int(n_frames - valid[:, i].sum()) for i, c in enumerate(recording.coils)}
    never = [c for i, c in enumerate(recording.coils) if n_frames and not valid[:, i].any()]

    names = _file_names(recording.coils)
    pos_dec = int(min(8, max(4, math.ceil(4 - math.log10(scale) - 1e-9))))
    blocks: list[np.ndarray] = [positions]
    decimals = [pos_dec] * 3
    channels, end_sites, flips, orders, rot_block, rot_dec = _rotation_channels(
        recording, rotation, axes, valid, end_site_mm * scale, _POLES[pole], sign_continuity)
    if rot_block is not None:
        blocks.append(rot_block)
        decimals += [rot_dec] * 3

    # Column matrix (F, C*k): per coil its position then rotation channels.
    values = np.concatenate(blocks, axis=-1)
    values = values.reshape(n_frames, n_coils * values.shape[-1])
    decimals_all = decimals * n_coils
    offsets = positions[0] if n_frames else np.zeros((n_coils, 3))

    _warn_held(held, never)

    frame_time = 1.0 / recording.sample_rate
    header = _header(names, offsets, channels, end_sites, single_root, n_frames, frame_time)
    with atomic_write(path, "wb") as fh:
        fh.write(header.encode("utf-8"))
        for start in range(0, n_frames, _CHUNK_ROWS):
            fh.write(_format_block(values[start:start + _CHUNK_ROWS], decimals_all))

    return BvhWriteReport(
        path=Path(path),
        frames=n_frames,
        coils=recording.coils,
        names=dict(zip(recording.coils, names, strict=True)),
        held_samples=held,
        sign_flips=flips,
        rotation_orders=orders,
        rotation=rotation,
        single_root=single_root,
    )


def _check_options(recording: Recording, rotation: str, pole: str, scale: float, end_site_mm: float) -> float:
    """SettingsError for an option :func:`write_bvh` cannot use; the scale as a float."""
    if rotation not in _ROTATION_MODES:
        raise SettingsError(f"rotation must be one of {_ROTATION_MODES}, got {rotation!r}")
    if pole not in _POLES:
        raise SettingsError(f"pole must be one of {tuple(_POLES)}, got {pole!r}")
    scale = float(scale)
    if not (math.isfinite(scale) and scale > 0):
        raise SettingsError(f"scale must be a positive number, got {scale!r}")
    if not (math.isfinite(end_site_mm) and end_site_mm > 0):
        raise SettingsError(f"end_site_mm must be a positive number of mm, got {end_site_mm!r}")
    if recording.n_coils == 0:
        raise SettingsError("a BVH file needs at least one coil")
    if rotation == "normal" and recording.orientations is None:
        raise SettingsError("rotation='normal' needs orientations; the recording has none (use 'euler' or 'none')")
    return scale


def _rotation_channels(recording: Recording, rotation: str, axes: np.ndarray | None, valid: np.ndarray,
                       length: float, fixed_pole: int | None, sign_continuity: bool):
    """Per coil its channel names and End Site, the sign flips and Euler orders, and the rotation columns
    ``(F, C, 3)`` with their decimals (None for ``rotation="none"``)."""
    n_frames, n_coils = recording.n_frames, recording.n_coils
    pos_names = ["Xposition", "Yposition", "Zposition"]
    channels: list[list[str]] = []
    end_sites: list[np.ndarray] = []
    flips = {c: 0 for c in recording.coils}
    orders = {c: "" for c in recording.coils}
    if rotation == "euler":
        angles = np.zeros((n_frames, n_coils, 3))
        filled = None if axes is None else _hold(axes, valid)
        for i, coil in enumerate(recording.coils):
            p = 2
            if filled is not None and valid[:, i].any():
                n, flips[coil] = sign_continuous(filled[:, i]) if sign_continuity else (filled[:, i], 0)
                p = choose_pole(n[valid[:, i]]) if fixed_pole is None else fixed_pole
                angles[:, i] = axis_to_euler(n, p)
            elif fixed_pole is not None:
                p = fixed_pole
            letters, a = pole_channels(p)
            orders[coil] = letters
            channels.append(pos_names + [f"{ch}rotation" for ch in letters])
            end_sites.append(np.eye(3)[a] * length)
        return channels, end_sites, flips, orders, angles, 4
    for coil in recording.coils:
        rot = ["Xrotation", "Yrotation", "Zrotation"] if rotation == "normal" else []
        orders[coil] = "XYZ" if rotation == "normal" else ""
        channels.append(pos_names + rot)
        end_sites.append(np.eye(3)[0] * length)
    if rotation == "normal":
        return channels, end_sites, flips, orders, _hold(axes, valid), 6
    return channels, end_sites, flips, orders, None, 0


def _warn_held(held: dict[str, int], never: list[str]) -> None:
    """One warning counting the invalid samples held at their last valid value, per coil."""
    if any(held.values()):
        summary = ", ".join(f"{c}: {k}" for c, k in held.items() if k)
        extra = f"; never valid (written as zeros): {', '.join(never)}" if never else ""
        warnings.warn(
            f"write_bvh: held {sum(held.values())} invalid samples at the last valid value ({summary}){extra}",
            stacklevel=3,
        )
