"""The add-on's one error helper: every operator's ``except`` reports through it."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from ema_rig.ema_bvh.errors import EmaFormatError

pytestmark = pytest.mark.blender
ADDON = Path(__file__).resolve().parents[2] / "addon"


class _Op:
    def __init__(self):
        self.reports = []

    def report(self, kind, message):
        self.reports.append((kind, message))


def test_a_bad_file_is_one_line_without_traceback(bpy, capsys):
    from ema_rig.addon.props import report_failure

    op = _Op()
    assert report_failure(op, EmaFormatError("x.ema", "not an EMA file", line=1)) == {"CANCELLED"}
    assert op.reports == [({"ERROR"}, "x.ema (line 1): not an EMA file")]
    assert "Traceback" not in capsys.readouterr().err


def test_a_bug_goes_to_the_console_with_its_traceback(bpy, capsys):
    from ema_rig.addon.props import report_failure

    op = _Op()
    try:
        {}["missing"]
    except KeyError as exc:
        report_failure(op, exc)
    (kind, message), = op.reports
    assert kind == {"ERROR"} and message.startswith("internal error") and "KeyError" in message
    assert "Traceback" in capsys.readouterr().err


def test_every_operator_catches_everything_and_reports_through_the_helper():
    """No operator has its own catch tuple (they used to differ, and catching KeyError hid bugs)."""
    for path in sorted(ADDON.glob("ops_*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ExceptHandler) and node.type is not None:
                caught = ast.unparse(node.type)
                if caught == "ImportError":  # an optional package checked on purpose (matplotlib for the plot)
                    continue
                assert caught == "Exception", f"{path.name}:{node.lineno} catches {caught}"
                body = ast.unparse(node)
                assert "report_failure(" in body, f"{path.name}:{node.lineno} reports on its own"
