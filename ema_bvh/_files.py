"""Opening input files: every failure becomes one :class:`EmaFormatError` naming the file.

Readers read whole files into memory (EMA recordings are small), but only
regular files: a FIFO or a device would block or never end, so it is refused
before it is opened.
"""

from __future__ import annotations

import mmap
import os
import stat

from .errors import EmaFormatError

__all__ = ["input_error", "input_size", "map_input", "read_head", "read_input", "special_kind"]

_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def special_kind(mode: int) -> str | None:
    """What a file of ``st_mode`` ``mode`` is ("a directory", "a FIFO (named pipe)" …); None if regular."""
    for test, kind in _KINDS:
        if test(mode):
            return kind
    return None if stat.S_ISREG(mode) else "not a regular file"


def input_error(path: str | os.PathLike, exc: OSError, expected: str = "an EMA file") -> EmaFormatError:
    """The EmaFormatError for an OSError raised while opening or reading ``path`` (``expected``: what it
    should have been, for the message about a folder)."""
    if isinstance(exc, FileNotFoundError):
        return EmaFormatError(path, "no such file")
    if isinstance(exc, IsADirectoryError):
        return EmaFormatError(path, f"is a directory, expected {expected}")
    if isinstance(exc, NotADirectoryError):
        return EmaFormatError(path, "no such file (a folder on the way is a file)")
    return EmaFormatError(path, f"cannot be read: {exc.strerror or exc}")


def input_size(path: str | os.PathLike) -> int:
    """Size of ``path`` in bytes; EmaFormatError unless it is a regular file (symlinks followed)."""
    try:
        st = os.stat(path)
    except OSError as exc:
        raise input_error(path, exc) from None
    kind = special_kind(st.st_mode)
    if kind == "a directory":
        raise EmaFormatError(path, "is a directory, expected an EMA file")
    if kind is not None:
        raise EmaFormatError(path, f"is {kind}, not a regular file")
    return st.st_size


def read_input(path: str | os.PathLike) -> bytes:
    """The whole content of the regular file ``path``; any failure raises EmaFormatError."""
    input_size(path)
    try:
        with open(path, "rb") as fh:
            return fh.read()
    except OSError as exc:
        raise input_error(path, exc) from None
    except MemoryError:
        raise EmaFormatError(path, "file too large to read into memory") from None


def map_input(path: str | os.PathLike) -> bytes | mmap.mmap:
    """The content of the regular file ``path`` mapped read-only (bytes where it cannot be mapped, e.g. empty).

    A mapping is read straight from the page cache without the copy :func:`read_input`
    makes; arrays made from it with ``np.frombuffer`` keep it open, and it closes with them.
    """
    if input_size(path) == 0:
        return b""
    try:
        with open(path, "rb") as fh:
            try:
                return mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
            except (OSError, ValueError):
                return fh.read()
    except OSError as exc:
        raise input_error(path, exc) from None
    except MemoryError:
        raise EmaFormatError(path, "file too large to read into memory") from None


def read_head(path: str | os.PathLike, n_bytes: int) -> tuple[bytes, int]:
    """The first ``n_bytes`` of the regular file ``path`` and its size; failures raise EmaFormatError."""
    size = input_size(path)
    try:
        with open(path, "rb") as fh:
            return fh.read(n_bytes), size
    except OSError as exc:
        raise input_error(path, exc) from None
