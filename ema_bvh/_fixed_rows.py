"""Whitespace-separated decimal tables in one fixed layout, parsed column by column (the fast path of BVH motion).

:func:`write_bvh` writes every motion row with the same bytes in the same
places: each value right-aligned in its own columns, with the same number of
decimals down a column.  Such a table needs no tokenizer: the digits of a value
sit in the same byte columns of every row, so each value is an integer mantissa
built column by column over all rows at once, divided by a power of ten.  With at
most 15 digits the mantissa and the power of ten are exact doubles and their
IEEE quotient is the correctly rounded value of the decimal, bit for bit what
``float()`` and ``np.loadtxt`` give.

:func:`fixed_rows` only accepts what it can prove has this shape (every byte
checked: digits, one ``-`` before the digits, ``.``, space or tab separators,
``\\n`` line ends); anything else (exponents, ``+``, ``nan``, ragged rows, CRLF,
blank lines between rows, more than 15 digits) returns None, and the caller
parses the general way, which also reports the errors.
"""

from __future__ import annotations

import numpy as np

__all__ = ["fixed_rows"]

_SPACE, _TAB, _NL, _MINUS, _DOT, _ZERO, _NINE = 32, 9, 10, 45, 46, 48, 57
_MAX_DIGITS = 15  # 10**15 < 2**53: every mantissa is an exact double
_CHUNK_ROWS = 4096
_MAX_WIDTH = 64  # bytes per value at most (the layout is read by a loop over the columns of one row)
_MIN_RUN_ROWS = 256  # rows per run of one length, on average, for the fast path to take a text of several
_SCAN_BYTES = 1 << 23  # bytes searched for line ends at a time


def _fields(lo: np.ndarray, hi: np.ndarray) -> list[tuple[list[int], list[int], int]] | None:
    """Per value: (digit columns, mixed columns, decimals) from each column's smallest and largest byte.

    A column is a separator (all rows one space or one tab), digits (all rows
    0–9), the decimal point (all rows '.') or mixed (sign or padding in some
    rows: checked row by row by the caller).  A value is a run of non-separator
    columns: sign/padding/digit columns ending in a digit column, then optionally
    '.' and digit columns.
    """
    sep = (lo == hi) & ((lo == _SPACE) | (lo == _TAB))
    digit = (lo >= _ZERO) & (hi <= _NINE)
    dot = (lo == _DOT) & (hi == _DOT)
    mixed = ~(sep | digit | dot) & (lo >= _TAB) & (hi <= _NINE)
    if not (sep | digit | dot | mixed).all():
        return None
    out = []
    edges = np.flatnonzero(np.diff(np.concatenate(([1], sep.view(np.int8), [1]))))
    for a, b in zip(edges[0::2].tolist(), edges[1::2].tolist(), strict=True):
        kinds = ["d" if digit[j] else "." if dot[j] else "m" for j in range(a, b)]
        point = kinds.index(".") if "." in kinds else len(kinds)
        whole, frac = kinds[:point], kinds[point + 1:]
        if not whole or whole[-1] != "d" or "." in frac or "m" in frac or len(whole) + len(frac) > _MAX_DIGITS:
            return None
        columns = [a + k for k in range(len(kinds)) if k != point]
        out.append((columns, [a + k for k, kind in enumerate(whole) if kind == "m"], len(frac)))
    return out


def fixed_rows(body: bytes, n_rows: int, n_cols: int) -> np.ndarray | None:
    """``(n_rows, n_cols)`` float64 from ``body`` (the rest of a header line, then the rows), or None.

    None unless the rest of the first line is blank, ``n_rows`` rows follow (each
    ending in ``\n``, only blank space after them), each holding exactly
    ``n_cols`` values, in runs of rows of one length and one layout each:
    :func:`write_bvh` lays out each block of rows on its own, so a long file has
    one run per block.  Values with the same number of digits are done together:
    their digit columns gathered row by row (cache-friendly), then one Horner
    step per digit over all of them.
    """
    first = body.find(b"\n")
    if first < 0 or n_rows <= 0 or n_cols <= 0 or body[:first].strip(b" \t"):
        return None
    start = first + 1
    width = body.find(b"\n", start) - start + 1
    if width < 2:  # no second line end, or a blank first row
        return None
    end = start + n_rows * width
    uniform = len(body) >= end and body[end - 1] == _NL and not body[end:].strip(b" \t\n")
    if uniform:  # one run, as most files are (or runs whose lengths happen to add up to it)
        out = np.empty((n_rows, n_cols))
        parsed = _run(body, start, width, out)
        if parsed is not None:  # the line ends lined up: one run, parsed or refused
            return out if parsed else None
    runs = _runs(body, start, n_rows)  # the rows are there before anything is allocated for them
    if runs is None:
        return None
    out = np.empty((n_rows, n_cols))
    for (row, offset, run_width), (next_row, _, _) in zip(runs, [*runs[1:], (n_rows, 0, 0)], strict=True):
        if not _run(body, offset, run_width, out[row:next_row]):  # runs of one length always line up
            return None
    return out


def _runs(body: bytes, start: int, n_rows: int) -> list[tuple[int, int, int]] | None:
    """``(first row, byte offset, row length)`` of each run of rows of one length from ``start``, or None.

    None when there are fewer than ``n_rows`` line ends, anything but blank space
    after the last row, or more runs than one per :data:`_MIN_RUN_ROWS` rows
    (ragged text, left to the general parser).  Line ends are found block by
    block and only where the length changes is kept, so the scan's memory is
    bounded by the block, whatever the text.
    """
    limit = max(1, n_rows // _MIN_RUN_ROWS)
    runs: list[tuple[int, int, int]] = []
    row, last = 0, -1  # rows found so far; the last line end, relative to start
    for at in range(start, len(body), _SCAN_BYTES):
        block = np.frombuffer(body, np.uint8, min(_SCAN_BYTES, len(body) - at), at)
        ends = (np.flatnonzero(block == _NL) + (at - start))[:n_rows - row]
        if not len(ends):
            continue
        lengths = np.diff(ends, prepend=last)
        firsts = (np.flatnonzero(lengths[1:] != lengths[:-1]) + 1).tolist()
        if not runs or int(lengths[0]) != runs[-1][2]:
            firsts.insert(0, 0)
        for k in firsts:
            runs.append((row + k, start + int(ends[k - 1] if k else last) + 1, int(lengths[k])))
        if len(runs) > limit:
            return None
        row, last = row + len(ends), int(ends[-1])
        if row == n_rows:
            break
    if row < n_rows or body[start + last + 1:].strip(b" \t\n"):
        return None
    return runs


def _run(body: bytes, offset: int, width: int, out: np.ndarray) -> bool | None:
    """Parse ``len(out)`` rows of ``width`` bytes from ``offset`` into ``out`` if they share one layout.

    True when parsed; False when the rows line up (each ends in ``\n``) but their layout is not one this
    parser takes; None when they do not line up.
    """
    n_rows, n_cols = out.shape
    if width < 2 or width > _MAX_WIDTH * n_cols:
        return False
    rows = np.frombuffer(body, np.uint8, n_rows * width, offset).reshape(n_rows, width)
    lo, hi = rows.min(axis=0), rows.max(axis=0)
    if lo[-1] != _NL or hi[-1] != _NL:
        return None
    fields = _fields(lo[:-1], hi[:-1])
    if fields is None or len(fields) != n_cols:
        return False
    if not _signs_ok(rows, [j for _, mixed, _ in fields for j in mixed]):
        return False
    zero = width - 1  # the line ends: a column of zeros once the digits are masked
    longest = max(len(columns) for columns, _, _ in fields)
    size = 8 if longest <= 8 else 16
    index = np.full((n_cols, size), zero, dtype=np.intp)  # each value's digits right-aligned, zeros before
    signs = np.full((n_cols, max(1, max(len(mixed) for _, mixed, _ in fields))), zero, dtype=np.intp)
    for f, (columns, mixed, _) in enumerate(fields):
        index[f, size - len(columns):] = columns
        signs[f, :len(mixed)] = mixed
    power = np.array([10.0 ** decimals for _, _, decimals in fields])
    for r in range(0, n_rows, _CHUNK_ROWS):  # cache-sized blocks of rows, bounded temporaries
        _mantissas(rows[r:r + _CHUNK_ROWS], index.T.reshape(-1), signs.T.reshape(-1), power, out[r:r + _CHUNK_ROWS])
    return True


def _mantissas(rows: np.ndarray, index: np.ndarray, signs: np.ndarray, power: np.ndarray, out: np.ndarray) -> None:
    """``out`` = ± mantissa / ``power`` for a block of rows; ``index`` digit-major (the k-th digits of every value, …)."""
    n_rows, n_cols = out.shape
    digits = rows - np.uint8(_ZERO)
    np.multiply(digits, (digits <= 9).view(np.uint8), out=digits)  # padding, signs, '.', blanks, line ends: 0
    # digit k of every value in one contiguous run per row, so each step below works on whole runs;
    # two digits at a time in the narrowest integers: 0-99 in uint8, 0-9999 in uint16, 0-99999999 in uint32
    block = np.take(digits, index, axis=1).reshape(n_rows, -1, n_cols)
    two = block[:, 0::2] * np.uint8(10) + block[:, 1::2]
    four = two[:, 0::2].astype(np.uint16) * np.uint16(100) + two[:, 1::2]
    eight = four[:, 0::2].astype(np.uint32) * np.uint32(10000) + four[:, 1::2]
    mantissa = eight[:, 0] if eight.shape[1] == 1 else eight[:, 0].astype(np.int64) * 100000000 + eight[:, 1]
    minus = np.take(rows, signs, axis=1).reshape(n_rows, -1, n_cols) == _MINUS
    neg = minus[:, 0]
    for k in range(1, minus.shape[1]):
        neg |= minus[:, k]
    np.divide(mantissa, np.where(neg, -power, power), out=out)  # m / -p is -(m / p) exactly, -0.0 included


def _signs_ok(rows: np.ndarray, mixed: list[int]) -> bool:
    """Whether every row's bytes in the ``mixed`` columns are a blank, '-' or a digit, '-' and digits followed by a digit.

    So a value reads blanks, one optional '-', then digits (the last mixed
    column of a value is followed by a digit column).
    """
    if not mixed:
        return True
    idx = np.array(mixed, dtype=np.intp)
    c = np.take(rows, idx, axis=1)
    after = np.take(rows, idx + 1, axis=1)
    signed = (c == _MINUS) | ((c >= _ZERO) & (c <= _NINE))
    ok = signed | (c == _SPACE) | (c == _TAB)
    return bool(ok.all()) and not (signed & ((after < _ZERO) | (after > _NINE))).any()
