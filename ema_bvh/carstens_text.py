"""Carstens text exports (7 columns per channel: x y z phi theta rms extra) read into a Recording."""

from __future__ import annotations

import os
import re
import warnings
from typing import Any

import numpy as np

from ._files import read_input
from ._scan import is_plain_number
from .carstens import (
    AG500_CHANNELS,
    AG500_RATE,
    ChannelNames,
    PathLike,
    header_meta,
    parse_ag50x_header,
    raw_to_recording,
)
from .errors import EmaFormatError
from .recording import Recording

__all__ = ["read_carstens_text"]


def read_carstens_text(
    path: PathLike,
    *,
    like_pos: PathLike | None = None,
    channel_names: ChannelNames = None,
    rms_max: float | None = None,
    drop_inactive: bool = False,
) -> Recording:
    """Read a tab-separated Carstens text table (7 columns per channel in ``.pos`` order).

    An optional header row ``Ch1_X Ch1_Y …`` is recognised and skipped.  The sample
    rate and header come from ``like_pos`` (the matching ``.pos``) when given;
    otherwise 200 Hz for 12 channels (AG500) and 250 Hz for any other count (AG50x
    default).  The conversion to canonical axes is that of :func:`read_pos`.
    """
    data = read_input(path)
    try:
        text = data.decode("ascii")
    except UnicodeDecodeError as exc:
        raise EmaFormatError(path, "non-ASCII byte in a numeric text table", offset=exc.start) from None
    n_cols, body_start, first_line = _text_table_header(text, path)
    values = _text_table_values(text, body_start, first_line, n_cols, path)
    rows = values.shape[0]
    n_ch = n_cols // 7
    meta: dict[str, Any] = {"version": "text"}
    rate = AG500_RATE if n_ch == AG500_CHANNELS else 250.0
    if like_pos is not None:
        pos_data = read_input(like_pos)
        header = parse_ag50x_header(pos_data, like_pos)
        if header.n_channels != n_ch:
            raise EmaFormatError(path, f"{n_ch} channels, but {os.fspath(like_pos)} has {header.n_channels}")
        rate, meta = header.sample_rate, header_meta(header)
    meta["text_file"] = os.fspath(path)
    return raw_to_recording(values.reshape(rows, n_ch, 7), rate, source="carstens-text", meta=meta,
                         channel_names=channel_names, rms_max=rms_max, drop_inactive=drop_inactive, path=path)


def _text_table_header(text: str, path: PathLike) -> tuple[int, int, int]:
    """Column count, offset and line number of the first data row of a Carstens text table."""
    pos, number = 0, 1
    while True:
        end = text.find("\n", pos)
        tokens = text[pos:end if end >= 0 else len(text)].split()
        if tokens:
            break
        if end < 0:
            raise EmaFormatError(path, "empty text table", line=1)
        pos, number = end + 1, number + 1
    n_cols = len(tokens)
    if n_cols % 7:
        raise EmaFormatError(path, f"{n_cols} columns is not a multiple of 7 (fields per channel)", line=number)
    if is_plain_number(tokens[0]):
        return n_cols, pos, number
    if not all(re.fullmatch(r"Ch\d+_\w+", t) for t in tokens):
        raise EmaFormatError(path, "header row must hold ChN_field labels", line=number)
    return n_cols, len(text) if end < 0 else end + 1, number + 1


def _text_table_values(text: str, start: int, first_line: int, n_cols: int, path: PathLike) -> np.ndarray:
    """The rows from ``start`` (file line ``first_line``) as float64 ``(F, n_cols)``, by numpy's C parser.

    When that fails the rows are walked once more to name the first bad line.
    """
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "empty input file": checked below
            # a list of lines parses faster than a file object of the same text, to the same values
            values = np.loadtxt(text[start:].split("\n"), dtype=np.float64, comments=None, ndmin=2)
        if values.shape[1] == n_cols or values.size == 0:
            return values.reshape(-1, n_cols)
    except ValueError:
        pass
    for number, line in enumerate(text[start:].split("\n"), start=first_line):
        tokens = line.split()
        if not tokens:
            continue
        if len(tokens) != n_cols:
            raise EmaFormatError(path, f"expected {n_cols} columns, got {len(tokens)}", line=number)
        for col, token in enumerate(tokens, start=1):
            if not is_plain_number(token):
                raise EmaFormatError(path, f"column {col}: {token[:20]!r} is not a number", line=number)
    raise EmaFormatError(path, "unreadable numbers", line=first_line)
