"""Write a file through a temporary sibling and rename, so no half-written output survives.

Outputs are regular files only: a path that names a directory, a device
(``/dev/full``), a FIFO or a socket is refused before anything is written, and
a symlink is followed (its target is replaced, the link stays).  Errors name
the output path.  The temporary file ``.<name>.ema-<pid>-<random>.part`` lies
next to the output; one left behind by a killed writer is removed the next time
a process writes into that folder.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO

from ._files import special_kind
from .errors import EmaFormatError

__all__ = ["atomic_write", "check_output_path"]

_PART_MARK = ".ema-"  # between the output name and the writer's pid in a temporary name
_PART_SUFFIX = ".part"
_STALE_AGE_S = 3600.0  # where process ids cannot be checked: a .part this old is stale
_cleaned_dirs: set[str] = set()  # folders whose stale .part files this process has removed


def output_error(path: str | os.PathLike, exc: OSError) -> EmaFormatError:
    """The EmaFormatError for an OSError met while writing the output ``path``."""
    return EmaFormatError(path, f"cannot write the output: {exc.strerror or exc}")


def check_output_path(path: str | os.PathLike) -> Path:
    """The file a writer to ``path`` will replace (symlinks followed); EmaFormatError unless regular.

    A path that does not exist yet is fine (its folder is created when
    written); an existing directory, device, FIFO or socket is refused.
    """
    target = Path(path)
    real = Path(os.path.realpath(target))
    try:
        mode = os.stat(real).st_mode
    except FileNotFoundError:
        return real
    except OSError as exc:
        raise output_error(target, exc) from None
    kind = special_kind(mode)
    if kind is not None:
        link = f" (a symlink to {real})" if real != target.absolute() else ""
        raise EmaFormatError(target, f"the output is {kind}{link}, not a regular file; only a regular "
                             "file path can be written, nothing was replaced")
    return real


def _writer_alive(pid: int, part: Path) -> bool:
    """Whether the process that made a temporary file may still be writing it."""
    if pid == os.getpid():
        return True
    if os.name != "posix":  # no cheap liveness test: go by age
        with contextlib.suppress(OSError):
            return time.time() - part.stat().st_mtime < _STALE_AGE_S
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # alive, another user's
    return True


def remove_stale_parts(folder: Path) -> list[Path]:
    """Remove this module's temporary files in ``folder`` whose writer has died; returns them."""
    removed = []
    with contextlib.suppress(OSError), os.scandir(folder) as entries:
        for entry in entries:
            name = entry.name
            if not (name.startswith(".") and name.endswith(_PART_SUFFIX) and _PART_MARK in name):
                continue
            pid_text = name.rsplit(_PART_MARK, 1)[1].split("-", 1)[0]
            part = folder / name
            if pid_text.isdigit() and _writer_alive(int(pid_text), part):
                continue
            with contextlib.suppress(OSError):
                part.unlink()
                removed.append(part)
    return removed


def _clean_once(folder: Path) -> None:
    key = os.fspath(folder)
    if key not in _cleaned_dirs:
        remove_stale_parts(folder)
        _cleaned_dirs.add(key)


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "wb") -> Iterator[IO]:
    """Open a temporary file next to ``path``; on success rename it to ``path``.

    If the body raises, the temporary file is removed and ``path`` is left as it
    was (absent, or holding its previous content).  ``path`` must be (or become)
    a regular file, see :func:`check_output_path`; errors of the file system
    (no permission, disk full …) raise :class:`EmaFormatError` naming ``path``.
    """
    target = Path(path)
    real = check_output_path(target)
    try:
        real.parent.mkdir(parents=True, exist_ok=True)
        _clean_once(real.parent)
        fd, tmp = tempfile.mkstemp(prefix=f".{real.name}{_PART_MARK}{os.getpid()}-", suffix=_PART_SUFFIX,
                                   dir=real.parent)
    except OSError as exc:
        raise output_error(target, exc) from None
    try:
        with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": "utf-8", "newline": "\n"})) as fh:
            yield fh
        # mkstemp creates 0600; give the output the permissions a plain open() would.
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)
        check_output_path(real)  # nothing special appeared there meanwhile
        os.replace(tmp, real)
    except OSError as exc:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise output_error(target, exc) from None
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
