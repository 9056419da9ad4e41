"""``ema-rig``'s error policy: a failure the user can fix is one line; a bug also prints its traceback."""

from __future__ import annotations

import argparse

from ema_rig.ema_bvh.errors import SettingsError
from ema_rig.rigging import cli


def _command(monkeypatch, handler):
    """Make ``ema-rig demo`` run ``handler`` instead of the demo."""
    def add_demo(subparsers: argparse._SubParsersAction) -> None:
        subparsers.add_parser("demo").set_defaults(func=handler)

    monkeypatch.setattr(cli, "SUBCOMMANDS", [add_demo])


def _fails(exc):
    def handler(args):
        raise exc
    return handler


def test_a_bad_setting_is_one_line(monkeypatch, capsys):
    _command(monkeypatch, _fails(SettingsError("--chain-bones must be at least 2")))
    assert cli.main(["demo"]) == 1
    err = capsys.readouterr().err
    assert err == "ema-rig: error: --chain-bones must be at least 2\n"


def test_a_file_system_error_is_one_line(monkeypatch, capsys):
    _command(monkeypatch, _fails(PermissionError(13, "Permission denied", "/out/x.blend")))
    assert cli.main(["demo"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Permission denied" in err and "Traceback" not in err


def test_a_bug_prints_its_traceback_then_one_line_that_says_so(monkeypatch, capsys):
    _command(monkeypatch, _fails(ZeroDivisionError("division by zero")))
    assert cli.main(["demo"]) == 1
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("Traceback") and any("ZeroDivisionError" in line for line in err[:-1])
    assert err[-1].startswith("ema-rig: error: internal error") and "ZeroDivisionError" in err[-1]
