"""The error policy: what ema-rig reports as one line, and what it treats as a bug.

Every failure a user can cause or fix is an :class:`EmaError` (or an ``OSError``
from the file system): a file that is not what it claims (:class:`EmaFormatError`),
a setting that cannot be used (:class:`SettingsError`), a package this Python
lacks (:class:`MissingPackageError`), a live stream that is lost, Blender refusing
to write a file.  The command line and the Blender panel report those as one line
naming the file, the place or the setting.  Anything else is a bug: both print
its traceback (to the terminal, or Blender's console) and report it as one line
that says so (:func:`failure_line`).
"""

from __future__ import annotations

import os


class EmaError(Exception):
    """A failure ema-rig reports as its message alone (one line): the user can fix its cause."""

    __str__ = BaseException.__str__  # also for the KeyError-based subclasses (no quotes)


class SettingsError(EmaError, ValueError):
    """A setting, option or name that cannot be used (a role map, a rig setting, a coil that is not there …);
    the message names it and says what would do."""


class NoSuchNameError(SettingsError, KeyError):
    """A coil, channel or other name that the recording or file does not have."""


class MissingPackageError(EmaError, ImportError):
    """A step needs a package this Python does not have; the message says how to get it."""


#: What is reported as one line without a traceback.
REPORTED = (EmaError, OSError)


def error_line(exc: BaseException) -> str:
    """The exception's message on one line (its lines joined with " | "), or its type name."""
    return " | ".join(str(exc).splitlines()) or type(exc).__name__


def is_reported(exc: BaseException) -> bool:
    """True for a failure the user can fix (:data:`REPORTED`), False for a bug."""
    return isinstance(exc, REPORTED)


def failure_line(exc: BaseException) -> str:
    """The one line to show for ``exc``: its message, or, for a bug, what it is and where the traceback went."""
    if is_reported(exc):
        return error_line(exc)
    return f"internal error, please report it: {type(exc).__name__}: {error_line(exc)} (traceback in the console)"


class EmaFormatError(EmaError, ValueError):
    """A file could not be read (or written) as the format it claims to be.

    The message always names the file, where reading stopped (byte offset or
    line number) and what was expected there, so that a user with a corpus of
    thousands of files can find and fix the broken one.
    """

    def __init__(
        self,
        path: str | os.PathLike | None,
        message: str,
        *,
        offset: int | None = None,
        line: int | None = None,
    ) -> None:
        self.path = None if path is None else os.fspath(path)
        self.offset = offset
        self.line = line
        self.reason = message
        where = []
        if line is not None:
            where.append(f"line {line}")
        if offset is not None:
            where.append(f"byte {offset}")
        prefix = self.path if self.path is not None else "<data>"
        if where:
            prefix += " (" + ", ".join(where) + ")"
        super().__init__(f"{prefix}: {message}")
