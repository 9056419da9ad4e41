"""Channel layouts: which EST channels hold which coil's position, orientation and extras.

Presets (``docs/formats.md``, *Channel layouts*):

* ``generic``: ``<coil>_<component>``; ``x y z`` or ``px py pz`` position,
  ``ox oy oz`` coil axis, anything else (``rms``, ``phi`` …) goes to
  ``meta["extra"][component]``.  Canonical axes, default unit **mm**.
* ``mngu0``: the same names (``T1_px`` …, ``T1_ox`` …), default unit **cm**.
* ``mocha``: midsagittal ``tt_x tt_y`` pairs, unit 0.01 mm, mocha x (backwards)
  → canonical y, mocha y (up) → canonical z, lateral 0; ``****`` dropped.
* ``artk``: Carstens ``Ch1_X … Ch1_phi Ch1_theta Ch1_RMS Ch1_Extra`` in mm and
  degrees, Carstens axes.
* a TOML mapping file (see :meth:`Layout.from_toml`) or a :class:`Layout`.

Auto-detection (``layout=None``): ``****`` channels or only ``_x``/``_y`` pairs
→ mocha; ``ChN_X`` → artk; any ``_px`` → mngu0; otherwise generic.

Units: ``units=`` argument, else the mapping file's ``units``, else a header
key ``units`` (any case), else the preset default.  For mngu0 names the sources
disagree (cm is most likely), so without any of those the unit is decided from
the data range: coils a median of < 20 units apart are in cm, else mm.  A file
written by :func:`.est.write_est` from a Recording (mm, ``_px`` names) therefore
reads back in mm without options.
"""

from __future__ import annotations

import os
import re
import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .axes import CARSTENS_TO_CANONICAL, MOCHA_TO_CANONICAL
from .errors import EmaFormatError, SettingsError
from .est import EstTrack
from .layout_columns import gather_blocks, gather_columns
from .layout_spec import CoilSpec, Layout, matrix_to_axes, unit_scale
from .recording import Recording

__all__ = ["PRESETS", "detect_layout", "est_to_recording", "recording_to_columns"]

PRESETS = ("generic", "mngu0", "mocha", "artk")
_POS = {"x": 0, "y": 1, "z": 2, "px": 0, "py": 1, "pz": 2}
_ORI = {"ox": 0, "oy": 1, "oz": 2}
_ARTK = re.compile(r"(ch\d+)_(x|y|z|phi|theta|rms|extra)", re.IGNORECASE)
_CHANNEL_LINE = re.compile(r"Channel_\d+")


# ------------------------------------------------------------------ presets
def _split(name: str) -> tuple[str, str] | None:
    coil, sep, comp = name.rpartition("_")
    return (coil, comp) if sep and coil and comp else None


def detect_layout(channels: Sequence[str]) -> str:
    """Preset name for these channel names (see the module docstring)."""
    names = [c.strip() for c in channels]
    if "****" in names:
        return "mocha"
    if any(_ARTK.fullmatch(n) and n.lower().endswith("_x") for n in names):
        return "artk"
    if any(n.endswith("_px") for n in names):
        return "mngu0"
    parts = [_split(n) for n in names]
    if parts and all(p is not None and p[1] in ("x", "y") for p in parts):
        coils = {p[0] for p in parts}
        if all((c, "x") in parts and (c, "y") in parts for c in coils):
            return "mocha"
    return "generic"


def _generic(channels: Sequence[str], path: Any, name: str) -> tuple[Layout, list[str]]:
    found: dict[str, dict[str, Any]] = {}
    ignored: list[str] = []
    for ch in channels:
        parts = _split(ch)
        if parts is None:
            ignored.append(ch)
            continue
        coil, comp = parts
        entry = found.setdefault(coil, {"pos": [None] * 3, "ori": [None] * 3, "extra": {}})
        key = comp.lower()
        slot, k = (entry["pos"], _POS[key]) if key in _POS else (entry["ori"], _ORI[key]) if key in _ORI \
            else (None, None)
        if slot is None:
            if comp in entry["extra"]:
                raise EmaFormatError(path, f"coil {coil!r} has two {comp!r} channels")
            entry["extra"][comp] = ch
        elif slot[k] is not None:
            raise EmaFormatError(path, f"channels {slot[k]!r} and {ch!r} both give coil {coil!r} axis {'xyz'[k]}")
        else:
            slot[k] = ch
    coils: dict[str, CoilSpec] = {}
    for coil, e in found.items():
        if all(p is None for p in e["pos"]):
            ignored += [*(o for o in e["ori"] if o), *e["extra"].values()]
            continue
        for what, chans in (("position", e["pos"]), ("orientation", e["ori"])):
            if any(c is None for c in chans) and (what == "position" or any(chans)):
                miss = [f"{coil}_{'xyz'[i]}" for i, c in enumerate(chans) if c is None]
                raise EmaFormatError(path, f"coil {coil!r} has an incomplete {what}: no channel for {miss} "
                                     "(midsagittal data: use layout='mocha' or a mapping file)")
        coils[coil] = CoilSpec(position=tuple(e["pos"]), orientation=tuple(e["ori"]) if e["ori"][0] else None,
                               extra=tuple(e["extra"].items()))
    units = "cm" if name == "mngu0" else "mm"
    return Layout(name=name, coils=coils, default_units=units, sample_rate=200.0 if name == "mngu0" else None,
                  source=None), ignored


def _group(channels: Sequence[str], pattern: re.Pattern) -> tuple[dict[str, dict[str, str]], list[str]]:
    """{coil: {lower-case component: channel}} for names matching ``(coil)_(component)``."""
    found: dict[str, dict[str, str]] = {}
    ignored = []
    for ch in channels:
        m = pattern.fullmatch(ch)
        if m:
            found.setdefault(m.group(1), {})[m.group(2).lower()] = ch
        else:
            ignored.append(ch)
    return found, ignored


def _mocha(channels: Sequence[str]) -> tuple[Layout, list[str]]:
    found, ignored = _group(channels, re.compile(r"(.+)_([xy])", re.IGNORECASE))
    coils = {c: CoilSpec(position=(p["x"], p["y"])) for c, p in found.items() if len(p) == 2}
    ignored += [ch for c, p in found.items() if c not in coils for ch in p.values()]
    return Layout(name="mocha", coils=coils, default_units="0.01mm", axes=matrix_to_axes(MOCHA_TO_CANONICAL),
                  dimensions=2, sample_rate=500.0), ignored


def _artk(channels: Sequence[str], path: Any) -> tuple[Layout, list[str]]:
    found, ignored = _group(channels, _ARTK)
    coils = {}
    for coil, f in found.items():
        miss = [f"{coil}_{k.upper()}" for k in "xyz" if k not in f]
        if miss:
            raise EmaFormatError(path, f"Carstens coil {coil!r} has no channel {miss}")
        angles = (f["phi"], f["theta"]) if "phi" in f and "theta" in f else None
        extra = tuple((k, f[k]) for k in ("rms", "extra") if k in f)
        coils[coil] = CoilSpec(position=(f["x"], f["y"], f["z"]), angles=angles, extra=extra)
    return Layout(name="artk", coils=coils, default_units="mm", axes=matrix_to_axes(CARSTENS_TO_CANONICAL),
                  sample_rate=200.0), ignored


def _resolve(layout: str | os.PathLike | Layout | None, channels: Sequence[str], path: Any):
    if isinstance(layout, Layout):
        return layout, []
    channels = [c.strip() for c in channels]
    name = detect_layout(channels) if layout is None else layout
    if name in ("generic", "mngu0"):
        return _generic(channels, path, name)
    if name == "mocha":
        return _mocha(channels)
    if name == "artk":
        return _artk(channels, path)
    if isinstance(name, os.PathLike) or str(name).lower().endswith(".toml") or os.path.isfile(str(name)):
        return Layout.from_toml(name), []
    raise EmaFormatError(path, f"unknown layout {name!r}; expected one of {list(PRESETS)}, a .toml mapping "
                         "file or a Layout")


# ------------------------------------------------------------------ conversion
def _header_units(header: Mapping[str, str]) -> str | None:
    for key, value in header.items():
        if key.lower() == "units":
            return value
    return None


def _sample_rate(times: np.ndarray, layout: Layout, path: Any) -> float:
    if times.size >= 2:
        d = np.diff(times)
        step = float(np.median(d))
        if np.all(np.abs(d - step) <= 0.01 * step):  # evenly spaced: average out float32 rounding
            step = float(times[-1] - times[0]) / (times.size - 1)
        if np.isfinite(step) and step > 0:
            rate = 1.0 / step
            return float(round(rate)) if abs(rate - round(rate)) <= 1e-4 * rate else rate
    if layout.sample_rate:
        return float(layout.sample_rate)
    raise EmaFormatError(path, f"cannot infer the sample rate from {times.size} frame(s); pass sample_rate=")


def _units_from_spread(positions: np.ndarray) -> str:
    """"cm" or "mm" for mngu0-style data, from the typical distance between coils.

    Coils on tongue, lips, jaw and head lie some 15-130 mm apart, so a median
    pairwise distance under 20 can only be centimetres.  A single coil (e.g. a
    palate trace) has no distances to judge by: in the head frame no point of
    the vocal tract is 20 cm from the origin, so a coil that ever gets 20 units
    away is in mm, else cm.
    """
    sample = positions[:: max(1, positions.shape[0] // 200)]
    if sample.shape[1] < 2:
        reach = np.linalg.norm(sample, axis=-1)
        reach = reach[np.isfinite(reach)]
        return "mm" if reach.size and float(reach.max()) >= 20.0 else "cm"
    diffs = sample[:, :, None, :] - sample[:, None, :, :]
    dist = np.linalg.norm(diffs, axis=-1)
    iu = np.triu_indices(sample.shape[1], k=1)
    values = dist[:, iu[0], iu[1]]
    values = values[np.isfinite(values)]
    if values.size == 0:
        return "cm"
    return "cm" if float(np.median(values)) < 20.0 else "mm"


def _channel_list_offset(track: EstTrack) -> int | None:
    """Byte offset of the first ``Channel_N`` line of the file the track was read from, if known."""
    found = [off for key, off in track.header_offsets.items() if _CHANNEL_LINE.fullmatch(key)]
    return min(found) if found else None


def est_to_recording(track: EstTrack, layout: str | os.PathLike | Layout | None = None,
                     units: str | None = None, path: str | os.PathLike | None = None,
                     sample_rate: float | None = None) -> Recording:
    """Map a track's channels onto coils (canonical axes, mm) as a Recording (source ``"est"``).

    A sample is valid when its frame is not a break and its position (and axis)
    is finite.  Units: ``units=`` > mapping-file ``units`` > header ``units`` >
    preset default (generic mm, mngu0 cm, mocha 0.01 mm, artk mm).  ``path`` only
    names the file in error messages; ``sample_rate`` overrides the rate taken
    from the time steps (needed for a generic file of fewer than 2 frames).
    Errors about the file's channels point at its channel list (byte offset).
    """
    try:
        return _est_to_recording(track, layout, units, path, sample_rate)
    except EmaFormatError as exc:
        same_file = path is not None and exc.path == os.fspath(path)
        offset = _channel_list_offset(track)
        if same_file and exc.line is None and exc.offset is None and offset is not None:
            raise EmaFormatError(exc.path, exc.reason, offset=offset) from None
        raise


def _est_to_recording(track: EstTrack, layout: str | os.PathLike | Layout | None, units: str | None,
                      path: str | os.PathLike | None, sample_rate: float | None) -> Recording:
    """:func:`est_to_recording` without the error placement."""
    lay, ignored = _resolve(layout, track.channels, path)
    where = lay.source or path
    by_name: dict[str, list[int]] = {}
    for i, ch in enumerate(track.channels):
        by_name.setdefault(ch.strip(), []).append(i)

    def col(name: str, coil: str, what: str) -> int:
        hits = by_name.get(name, [])
        if len(hits) != 1:
            problem = "is not in" if not hits else f"appears {len(hits)} times in"
            src = f" {os.fspath(path)}" if path is not None else " the track"
            raise EmaFormatError(where, f"channel {name!r} (coil {coil} {what}) {problem}{src}; channels are "
                                 f"{list(track.channels)[:40]}")
        return hits[0]

    if not lay.coils:
        raise EmaFormatError(path, f"layout {lay.name!r} finds no coils in channels {list(track.channels)[:40]}")
    names = list(lay.coils)
    perm, sign = lay.permutation()
    has_ori = [s.orientation is not None or s.angles is not None for s in lay.coils.values()]
    if any(has_ori) and not all(has_ori):
        warnings.warn(f"{where}: only some coils have orientation channels; orientations dropped", stacklevel=2)
    # column of every coil component (-1: none), gathered from the track in one step each
    pos_cols = np.full((len(names), 3), -1)
    ori_cols = np.full((len(names), 3), -1)
    angle_cols = np.full((len(names), 2), -1)
    extra_names = list(dict.fromkeys(k for s in lay.coils.values() for k, _ in s.extra))
    extra_cols = {k: np.full(len(names), -1) for k in extra_names}
    for c, (coil, spec) in enumerate(lay.coils.items()):
        pos_cols[c, :len(spec.position)] = [col(ch, coil, "position") for ch in spec.position]
        if all(has_ori) and spec.orientation is not None:
            ori_cols[c] = [col(ch, coil, "orientation") for ch in spec.orientation]
        elif all(has_ori):
            angle_cols[c] = [col(spec.angles[0], coil, "phi"), col(spec.angles[1], coil, "theta")]
        for key, ch in spec.extra:
            extra_cols[key][c] = col(ch, coil, f"extra {key!r}")
    pos_cols, ori_cols = pos_cols[:, perm], ori_cols[:, perm]  # canonical order; a 2-D coil has file z = 0
    values = track.values
    n = track.n_frames

    unit, unit_from = next((u, f) for u, f in ((units, "argument"), (lay.units, "layout"),
                                               (_header_units(track.header), "header"),
                                               (lay.default_units, "preset")) if u is not None)
    if unit_from == "preset" and lay.name == "mngu0":
        # docs/formats.md, Channel layouts: sources disagree on mngu0's unit; decide from the data range.
        # distances: the axis order does not matter; the rows _units_from_spread samples
        sample = gather_columns(values[:: max(1, values.shape[0] // 200)], pos_cols, fill=0.0).astype(np.float64)
        unit, unit_from = _units_from_spread(sample), "data range"
    try:
        scale = unit_scale(unit)
    except ValueError as exc:
        raise EmaFormatError(path if unit_from == "header" else where, str(exc)) from None
    valid = np.repeat(~track.breaks[:, None], len(names), axis=1)  # and, below: position and axis finite
    positions, orientations, extra = gather_blocks(values, pos_cols, sign * scale, ori_cols if all(has_ori)
                                                    else None, angle_cols, perm, sign, extra_cols, valid)
    if n > 1 and not np.all(np.diff(track.times) > 0):
        bad = int(np.argmin(np.diff(track.times) > 0)) + 1
        record = 4 * (1 + int("BreaksPresent" in track.header) + track.values.shape[1])
        at = None if track.data_offset is None else track.data_offset + bad * record
        raise EmaFormatError(path, f"times must increase: frame {bad} has t = {track.times[bad]!r} after "
                             f"{track.times[bad - 1]!r}", offset=at)
    rate = float(sample_rate) if sample_rate is not None else _sample_rate(track.times, lay, path)
    meta = {"units": str(unit).strip(), "units_from": unit_from, "layout": lay.name,
            "header": dict(track.header), "dimensions": lay.dimensions, "extra": extra}
    if ignored:
        meta["ignored_channels"] = ignored
    if path is not None:
        meta["path"] = os.fspath(path)
    try:
        return Recording.from_checked_arrays(coils=tuple(names), times=np.asarray(track.times, dtype=np.float64),
                                      positions=positions, orientations=orientations, valid=valid,
                                      sample_rate=rate, source="est", meta=meta)
    except ValueError as exc:
        raise EmaFormatError(path, str(exc)) from None


def recording_to_columns(rec: Recording) -> tuple[tuple[str, ...], np.ndarray]:
    """EST columns of a Recording: per coil ``_px _py _pz`` (mm), ``_ox _oy _oz``, ``_<extra>``.

    Positions and axes of invalid samples are NaN; extras are written as they are.
    """
    names: list[str] = []
    cols: list[np.ndarray] = []
    inv = ~rec.valid
    extras = rec.meta.get("extra", {}) or {}
    for c, coil in enumerate(rec.coils):
        groups = [("p", rec.positions)] + ([("o", rec.orientations)] if rec.orientations is not None else [])
        for prefix, arr in groups:
            for k, ax in enumerate("xyz"):
                v = arr[:, c, k].copy()
                v[inv[:, c]] = np.nan
                names.append(f"{coil}_{prefix}{ax}")
                cols.append(v)
        for key, arr in extras.items():
            arr = np.asarray(arr, dtype=np.float64)
            if arr.shape != (rec.n_frames, rec.n_coils):
                raise SettingsError(f"meta['extra'][{key!r}] has shape {arr.shape}, expected "
                                 f"{(rec.n_frames, rec.n_coils)}")
            names.append(f"{coil}_{key}")
            cols.append(arr[:, c])
    values = np.stack(cols, axis=1) if cols else np.zeros((rec.n_frames, 0))
    return tuple(names), values
