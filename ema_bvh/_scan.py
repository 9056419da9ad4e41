"""Linear-time helpers for locating tokens and lines in text files (used by the text readers).

Tokens are runs of bytes other than ASCII whitespace (space, tab, CR, LF, FF,
VT), as ``bytes.split()`` and the EST and BVH tokenizers see them.
"""

from __future__ import annotations

import numpy as np

__all__ = ["IS_SPACE", "is_plain_number", "line_at", "nth_true", "token_offset", "token_starts"]

#: ASCII whitespace as a lookup table over byte values.
IS_SPACE = np.zeros(256, dtype=bool)
IS_SPACE[list(b" \t\r\n\f\v")] = True


def token_starts(data: bytes) -> np.ndarray:
    """Boolean mask of the bytes of ``data`` that start a token (one byte of memory per byte)."""
    space = IS_SPACE[np.frombuffer(data, np.uint8)]
    starts = ~space
    starts[1:] &= space[:-1]
    return starts


def nth_true(mask: np.ndarray, k: int, chunk: int = 1 << 20) -> int:
    """Index of the ``k``-th (0-based) True in ``mask``, or ``len(mask)``; memory bounded by ``chunk``."""
    for lo in range(0, mask.size, chunk):
        part = mask[lo:lo + chunk]
        count = int(np.count_nonzero(part))
        if k < count:
            return lo + int(np.flatnonzero(part)[k])
        k -= count
    return mask.size


def token_offset(data: bytes, k: int) -> int:
    """Byte offset of token ``k`` (0-based) of ``data``, or ``len(data)`` if it has fewer tokens."""
    return nth_true(token_starts(data), k)


def line_at(data: bytes, offset: int) -> int:
    """1-based line number of byte ``offset`` of ``data``."""
    return data.count(b"\n", 0, offset) + 1


def is_plain_number(token: str) -> bool:
    """Whether ``token`` is a number as numpy's text parsers read it (``float()`` without underscores)."""
    if "_" in token:
        return False
    try:
        float(token)
    except ValueError:
        return False
    return True
