"""The three layers keep their import rules (design.md): checked by running them."""

from __future__ import annotations

import ast
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

BLOCKER = textwrap.dedent(
    """
    import importlib.abc, sys
    BLOCKED = set(sys.argv[1].split(","))
    class Block(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCKED:
                raise ImportError(f"blocked import of {name}")
            return None
    sys.meta_path.insert(0, Block())
    import importlib, pkgutil
    import ema_rig.ema_bvh as pkg
    names = [m.name for m in pkgutil.iter_modules(pkg.__path__, pkg.__name__ + ".")]
    for name in names:
        importlib.import_module(name)
    print(len(names))
    """
)


def _run_blocked(blocked: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", BLOCKER, blocked], capture_output=True, text=True, timeout=120
    )


def test_ema_bvh_imports_without_blender():
    result = _run_blocked("bpy,mathutils,bpy_extras")
    assert result.returncode == 0, result.stderr
    assert int(result.stdout.strip()) >= 3  # every submodule was imported


def test_ema_bvh_imports_without_scipy_or_tqdm():
    """Inside Blender only numpy is guaranteed: scipy and tqdm are imported lazily."""
    result = _run_blocked("bpy,mathutils,scipy,tqdm")
    assert result.returncode == 0, result.stderr


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            found.add("." * node.level + mod)
    return found


@pytest.mark.parametrize("path", sorted((ROOT / "ema_bvh").glob("*.py")), ids=lambda p: p.name)
def test_ema_bvh_never_reaches_up(path):
    for name in _imports(path):
        assert not name.startswith(("bpy", "mathutils")), f"{path.name} imports {name}"
        assert not name.startswith(("..rigging", "..addon", "ema_rig.rigging", "ema_rig.addon")), name


@pytest.mark.parametrize("path", sorted((ROOT / "rigging").glob("*.py")), ids=lambda p: p.name)
def test_rigging_never_imports_addon(path):
    for name in _imports(path):
        assert not name.startswith(("..addon", "ema_rig.addon")), f"{path.name} imports {name}"
