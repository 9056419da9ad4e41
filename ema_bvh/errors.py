"""The one exception type every reader and writer raises for bad input."""

from __future__ import annotations

import os


class EmaFormatError(ValueError):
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
