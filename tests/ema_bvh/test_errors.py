"""The error policy (ema_bvh.errors): what is reported as one line, what is a bug, and how both read."""

from __future__ import annotations

import pytest

from ema_rig.ema_bvh import synth
from ema_rig.ema_bvh.errors import (
    EmaError,
    EmaFormatError,
    MissingPackageError,
    NoSuchNameError,
    SettingsError,
    error_line,
    failure_line,
    is_reported,
)


def test_user_failures_are_ema_errors_and_keep_their_builtin_bases():
    assert issubclass(EmaFormatError, EmaError) and issubclass(EmaFormatError, ValueError)
    assert issubclass(SettingsError, EmaError) and issubclass(SettingsError, ValueError)
    assert issubclass(NoSuchNameError, SettingsError) and issubclass(NoSuchNameError, KeyError)
    assert issubclass(MissingPackageError, ImportError)
    assert str(NoSuchNameError("no coil 'X'")) == "no coil 'X'"  # a KeyError, printed without extra quotes


def test_reported_failures_are_their_message_and_bugs_say_so():
    assert is_reported(SettingsError("bad")) and is_reported(FileNotFoundError(2, "missing"))
    assert failure_line(EmaFormatError("a.ema", "truncated", offset=12)) == "a.ema (byte 12): truncated"
    assert failure_line(SettingsError("two\nlines")) == "two | lines"
    bug = TypeError("unsupported operand")
    assert not is_reported(bug) and not is_reported(ValueError("numpy said so"))
    line = failure_line(bug)
    assert line.startswith("internal error") and "TypeError: unsupported operand" in line and "\n" not in line
    assert error_line(RuntimeError()) == "RuntimeError"


def test_a_missing_coil_is_a_reported_failure():
    rec = synth.synthetic_recording(duration_s=0.1)
    with pytest.raises(NoSuchNameError, match="no coil 'T9'") as info:
        rec.index("T9")
    assert is_reported(info.value)
