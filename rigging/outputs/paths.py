"""Checking an output file's path before any work is done (no bpy)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from ...ema_bvh.errors import SettingsError

__all__ = ["check_output_path"]


def check_output_path(path: str | os.PathLike, suffixes: Sequence[str], what: str) -> Path:
    """The absolute path; ValueError ``"<path>: the output must be <what>"`` unless its suffix is one of
    ``suffixes`` (lower case, with the dot), and unless it names a file in an existing folder."""
    out = Path(path).expanduser().resolve()
    if out.suffix.lower() not in suffixes:
        raise SettingsError(f"{path}: the output must be {what}")
    if not out.parent.is_dir():
        raise SettingsError(f"{path}: folder {out.parent} does not exist")
    if out.is_dir():
        raise SettingsError(f"{path}: is a folder")
    return out
