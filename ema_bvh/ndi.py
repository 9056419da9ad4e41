"""NDI Wave TSV export reader (docs/formats.md, *NDI Wave*).

Layout: a header row ``AudioTime[s] MeasId WavId`` followed by one group of nine
columns per sensor (``Sensor K Id``, ``Sensor K Status``, ``X[mm] Y[mm] Z[mm]``,
``Q0 Qx Qy Qz``), then one tab-separated line per frame; missing samples are
empty fields.  Groups are walked by position and named after the ``Id`` found in
the data rows (``S0``, ``S8`` …), because the header labels are not trustworthy.

Positions stay in the raw tracker frame (mm, not head-corrected): no axis
permutation is applied unless ``axes`` is given.  The coil axis is the sensor's
local axis ``coil_axis`` (default ``"z"``) rotated by the quaternion; which local
axis NDI's coil really lies along is UNVERIFIED.
"""

from __future__ import annotations

import os
import re
import warnings
from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np

from ._files import read_input
from ._scan import is_plain_number
from .axes import normalize, quaternion_axis, to_canonical_components
from .errors import EmaFormatError, SettingsError
from .recording import Recording, finite_rows

__all__ = ["read_ndi_tsv"]

_LEAD = ("AudioTime[s]", "MeasId", "WavId")
_GROUP_TAIL = ("X[mm]", "Y[mm]", "Z[mm]", "Q0", "Qx", "Qy", "Qz")
_DEFAULT_RATE = 100.0  # NDI Wave's usual rate; used only when fewer than two frames exist
_FIRST_LINE_JUMP = 10.0  # sample periods; a larger (or negative) first step marks the first line bogus


def _check_header(tokens: list[str], path: str | os.PathLike) -> int:
    """Number of sensor groups declared by the header row (line 1)."""
    if tuple(tokens[:3]) != _LEAD:
        raise EmaFormatError(path, f"header must start with {'/'.join(_LEAD)}, got {tokens[:3]}", line=1)
    n_groups, rest = divmod(len(tokens) - 3, 9)
    if rest or n_groups == 0:
        raise EmaFormatError(path, f"{len(tokens)} header columns is not 3 + 9 per sensor", line=1)
    for g in range(n_groups):
        group = tokens[3 + 9 * g : 12 + 9 * g]
        ok = (group[0].startswith("Sensor") and group[0].endswith("Id")
              and group[1].startswith("Sensor") and group[1].endswith("Status")
              and tuple(group[2:]) == _GROUP_TAIL)
        if not ok:
            raise EmaFormatError(
                path, f"columns {4 + 9 * g}-{12 + 9 * g} must be 'Sensor K Id', 'Sensor K Status', "
                f"{', '.join(_GROUP_TAIL)}; got {group}", line=1)
    return n_groups


_BLANK_LINE = re.compile(r"(?m)^[ \t\r\f\v]*(?:\n|\Z)")
_EMPTY_FIELD = re.compile(r"(?m)(?<=\t)(?=\t|\r?$)|^(?=\t)")


#: ASCII characters that ``str.strip`` removes
_STR_SPACE = np.array([chr(i).isspace() for i in range(256)])
#: bytes after a tab that make the field it starts empty
_FIELD_END = np.isin(np.arange(256), [ord("\t"), ord("\n"), ord("\r")])


def _data_lines(body: str, raw: bytes, start: int) -> tuple[Sequence[int], str]:
    """Numbers of the non-blank lines of ``body`` (line 2 on) and the body as numpy's parser takes it: blank
    lines removed, empty fields ``nan``.

    ``raw[start:]`` is ``body`` encoded.  When the body is ASCII and every line
    starts with a character that is not blank (exported files), the lines are
    numbered in one count and the fields filled by plain replacements;
    otherwise line by line and by regular expressions.  Both give the same.
    """
    if body.isascii():
        codes = np.frombuffer(raw, np.uint8, offset=start)
        heads = np.flatnonzero(codes == ord("\n")) + 1
        heads = heads[heads < codes.size]
        if codes.size and not _STR_SPACE[codes[0]] and not _STR_SPACE[codes[heads]].any():
            return range(2, 3 + heads.size), _fill_empty_fields(body, codes)
    lines = [n for n, ln in enumerate(body.split("\n"), start=2) if ln.strip()]
    return lines, _EMPTY_FIELD.sub("nan", _BLANK_LINE.sub("", body))


def _fill_empty_fields(body: str, codes: np.ndarray) -> str:
    """``_EMPTY_FIELD.sub("nan", body)`` for a body whose lines all start with a non-blank character
    (``codes``: its bytes): no tab is followed by a tab, a line end or the end, or each such one gets ``nan``."""
    after = codes[np.flatnonzero(codes[:-1] == ord("\t")) + 1]  # the byte after each tab but a last one
    if codes[-1] != ord("\t") and not _FIELD_END[after].any():
        return body  # no empty field (searching the text for each pattern takes longer)
    filled = body.replace("\t\t", "\tnan\t").replace("\t\t", "\tnan\t")  # twice: runs of tabs overlap
    filled = filled.replace("\t\r\n", "\tnan\r\n").replace("\t\n", "\tnan\n")
    if filled.endswith("\t"):
        filled += "nan"
    elif filled.endswith("\t\r"):
        filled = filled[:-1] + "nan\r"
    return filled


def _parse_rows(filled: str, body: str, lines: Sequence[int], n_cols: int, path: str | os.PathLike) -> np.ndarray:
    """Data lines → float64 ``(F, n_cols)``; empty fields become NaN.

    ``body`` is the text after the header line (line 2 on), ``filled`` that text
    as :func:`_data_lines` gives it and ``lines`` the numbers of its non-blank
    lines.  numpy's C parser reads the rows; when it fails the lines are walked
    to name the first bad one.
    """
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "empty input file": checked below
            # a list of lines parses faster than a file object of the same text, to the same values
            values = np.loadtxt(filled.split("\n"), dtype=np.float64, delimiter="\t", comments=None, ndmin=2)
        if values.shape == (len(lines), n_cols) or (not lines and values.size == 0):
            return values.reshape(len(lines), n_cols)
    except ValueError:
        pass
    del filled
    for number, line in enumerate(body.split("\n"), start=2):
        if not line.strip():
            continue
        fields = line.rstrip("\r").split("\t")
        if len(fields) != n_cols:
            raise EmaFormatError(path, f"expected {n_cols} tab-separated columns, got {len(fields)}", line=number)
        for col, field in enumerate(fields, start=1):
            if field.strip() and not is_plain_number(field):
                raise EmaFormatError(path, f"column {col}: {field[:20]!r} is not a number", line=number)
    raise EmaFormatError(path, "unreadable numbers", line=lines[0] if lines else 1)


def _sensor_names(ids: np.ndarray, lines: Sequence[int], path: str | os.PathLike) -> list[str]:
    """``S<id>`` per group from the Id column ``ids`` (F, G); ids must be constant and unique."""
    names = []
    for g in range(ids.shape[1]):
        column = ids[:, g]
        known = np.flatnonzero(np.isfinite(column))
        if known.size == 0:
            names.append(f"G{g + 1}")  # no Id anywhere: fall back to the group's position
            continue
        first = column[known[0]]
        if first < 0 or first != int(first):
            raise EmaFormatError(path, f"sensor Id {first!r} is not a non-negative integer",
                                 line=lines[known[0]])
        differs = known[column[known] != first]
        if differs.size:
            raise EmaFormatError(path, f"sensor group {g + 1}: Id changes from {int(first)} to "
                                 f"{column[differs[0]]:g}", line=lines[differs[0]])
        names.append(f"S{int(first)}")
    dupes = sorted(n for n, k in Counter(names).items() if k > 1)
    if dupes:
        raise EmaFormatError(path, f"sensor Ids occur in more than one column group: {dupes}", line=2)
    return names


def read_ndi_tsv(
    path: str | os.PathLike,
    *,
    coil_axis: str = "z",
    axes: np.ndarray | None = None,
    drop_empty: bool = False,
) -> Recording:
    """Read an NDI Wave TSV export; positions mm in the tracker frame, times from ``AudioTime[s]``.

    ``coil_axis`` picks the sensor-local axis ('x', 'y', 'z') taken as the coil
    axis; ``axes`` is an optional 3×3 matrix applied to positions and axes (the
    default is the identity: raw tracker frame).  The first line is kept unless its
    AudioTime step to the next line is negative or exceeds 10 sample periods
    (ematoblender always drops it as possibly bogus); ``meta["dropped_first_line"]``
    says what happened.  Sensors with no sample at all stay as all-invalid coils
    (``meta["empty_sensors"]``) unless ``drop_empty=True``.  The sample rate is
    ``round(1 / median step)`` Hz.
    """
    if coil_axis not in ("x", "y", "z"):
        raise SettingsError(f"coil_axis must be 'x', 'y' or 'z', got {coil_axis!r}")
    matrix = np.eye(3) if axes is None else np.asarray(axes, dtype=np.float64)
    if matrix.shape != (3, 3) or not np.isfinite(matrix).all():
        raise SettingsError(f"axes must be a finite 3x3 matrix, got shape {matrix.shape}")
    data = read_input(path)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise EmaFormatError(path, "not UTF-8 text", offset=exc.start) from None
    first, _, body = text.partition("\n")
    header = first.rstrip("\r").split("\t")
    n_groups = _check_header(header, path)
    lines, filled = _data_lines(body, data, len(data) - len(body))  # ASCII: as many bytes as characters
    values = _parse_rows(filled, body, lines, len(header), path)
    del body, filled, data, text

    values, times, lines, rate, dropped = _timing(values, lines, path)

    groups = values[:, 3:].reshape(len(lines), n_groups, 9)
    names = _sensor_names(groups[..., 0], lines, path)
    quats = groups[..., 5:9]
    with np.errstate(all="ignore"):  # garbage may hold huge values; they end up non-finite → invalid
        positions, valid = to_canonical_components((groups[..., 2], groups[..., 3], groups[..., 4]), matrix)
        local = quaternion_axis(quats, "xyz".index(coil_axis))
        orientations = normalize(to_canonical_components(local, matrix)[0])
    valid &= finite_rows(quats)  # a sample is valid where its position and quaternion are finite
    empty = ~valid.any(axis=0) if len(lines) else np.zeros(n_groups, dtype=bool)
    keep = np.flatnonzero(~empty) if drop_empty else np.arange(n_groups)
    chosen = keep if keep.size != n_groups else slice(None)  # all groups: the arrays as they are, not copies

    extra = {"status": groups[..., 1]}
    extra.update({k: quats[..., i] for i, k in enumerate(("q0", "qx", "qy", "qz"))})
    meta: dict[str, Any] = {
        "units": "mm",
        "axes": "raw NDI tracker frame" if axes is None else "custom matrix applied",
        "coil_axis": coil_axis,
        "sensor_ids": [int(n[1:]) if n.startswith("S") else None for n in (names[i] for i in keep)],
        "empty_sensors": [names[i] for i in np.flatnonzero(empty)],
        "dropped_first_line": dropped,
        "meas_id": values[:, 1].copy(),
        "wav_id": values[:, 2].copy(),
        "extra": {k: v[:, chosen].copy() for k, v in extra.items()},
    }
    return Recording(
        coils=tuple(names[i] for i in keep),
        times=times.copy(),
        positions=positions[:, chosen],
        orientations=orientations[:, chosen],
        valid=valid[:, chosen],
        sample_rate=rate,
        source="ndi-wave-tsv",
        meta=meta,
    )


def _timing(values: np.ndarray, lines: Sequence[int], path: str | os.PathLike,
            ) -> tuple[np.ndarray, np.ndarray, Sequence[int], float, bool]:
    """The rows, their AudioTime times and line numbers (a bogus first line dropped), the rate, and whether
    the first line was dropped; EmaFormatError for missing or non-increasing times."""
    times = values[:, 0]
    bad_time = np.flatnonzero(~np.isfinite(times))
    if bad_time.size:
        raise EmaFormatError(path, "AudioTime[s] is missing", line=lines[bad_time[0]])
    dropped = False
    with np.errstate(all="ignore"):
        steps = np.diff(times)
    if len(times) >= 3:
        period = float(np.median(steps[1:]))
        first_step = times[1] - times[0]
        if period > 0 and (first_step <= 0 or first_step > _FIRST_LINE_JUMP * period):
            values, times, lines, steps, dropped = values[1:], times[1:], lines[1:], steps[1:], True
    if np.any(steps <= 0):
        at = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise EmaFormatError(path, f"AudioTime[s] does not increase ({times[at - 1]:g} then {times[at]:g})",
                             line=lines[at])
    rate = _DEFAULT_RATE
    if steps.size:
        step = float(np.median(steps))
        if not 1e-6 <= step < np.inf:
            raise EmaFormatError(path, f"implausible median AudioTime step {step:g} s", line=lines[0])
        rate = float(round(1.0 / step)) or _DEFAULT_RATE  # steps > 2 s: nominal rate, times stay exact
    return values, times, lines, rate, dropped
