"""The layers keep their import rules, and the rules come from the folders (see ``rigging/__init__.py``).

``LAYERS`` lists the packages bottom-up; a module may import its own layer and the ones below it,
never one above.  On top of the order: only ``rigging/blender`` and ``addon`` import Blender's
modules (``cli`` only to check that Blender is there); nothing outside ``rigging/cli`` imports it,
the add-on included; ``rigging/geometry`` imports numpy and nothing heavier; no ``_private`` name
(or ``_private`` module) is imported across packages, and no ``_private`` name across modules.
Every import counts, also the ones inside functions.
"""

from __future__ import annotations

import ast
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "ema_rig"

#: Bottom-up: each may import only from itself and the layers before it.
LAYERS = ("ema_bvh", "rigging.geometry", "rigging.mesh", "rigging.plan", "rigging.outputs", "rigging.blender",
          "rigging.cli", "addon")
BLENDER = ("bpy", "mathutils", "bpy_extras", "gpu", "blf", "aud")
#: Layers that may import Blender's modules (cli: only to fail early when the bpy module is missing).
BLENDER_LAYERS = ("rigging.blender", "rigging.cli", "addon")
HEAVY = ("scipy", "trimesh", "pymeshlab", "matplotlib", "tqdm", "h5py", "pylsl")
#: Layers that may import nothing beyond numpy and the standard library.
NUMPY_ONLY = ("ema_bvh", "rigging.geometry")
#: What ema_bvh may still import inside the functions that need it (progress bars, MATLAB v7.3, live, plots).
OPTIONAL_IN = {"ema_bvh": ("tqdm", "h5py", "pylsl", "scipy", "matplotlib")}


def _modules() -> list[Path]:
    out = []
    for top in ("ema_bvh", "rigging", "addon"):
        out += [p for p in sorted((ROOT / top).rglob("*.py")) if "__pycache__" not in p.parts]
    return out


def _dotted(path: Path, root: Path = ROOT) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _layer(dotted: str) -> str | None:
    """The layer a module (dotted below ema_rig) belongs to: the longest matching prefix."""
    hits = [name for name in LAYERS if dotted == name or dotted.startswith(name + ".")]
    return max(hits, key=len) if hits else None


def _imports(path: Path, root: Path = ROOT) -> list[tuple[str, str | None, int]]:
    """``(absolute module below ema_rig or external name, imported name or None, line)`` for every import."""
    dotted = _dotted(path, root)
    package = dotted if path.name == "__init__.py" else dotted.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                name = alias.name
                if name.startswith(PACKAGE + "."):
                    name = name[len(PACKAGE) + 1:]
                out.append((name, None, node.lineno))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
                if module == PACKAGE:
                    module = ""
                elif module.startswith(PACKAGE + "."):
                    module = module[len(PACKAGE) + 1:]
            for alias in node.names:
                out.append((module, alias.name, node.lineno))
    return out


def _internal(module: str) -> bool:
    return _layer(module) is not None or module in ("", "rigging")


def _violations(path: Path, root: Path = ROOT) -> list[str]:
    me = _dotted(path, root)
    layer = _layer(me)
    rank = LAYERS.index(layer) if layer else len(LAYERS)
    where = f"{path.relative_to(root)}"
    bad = []
    for module, name, line in _imports(path, root):
        if _internal(module):
            # a name imported from a package may itself be a module (``from ..geometry import keys``)
            target = _layer(f"{module}.{name}" if name and _layer(f"{module}.{name}") else module) or ""
            if target and LAYERS.index(target) > rank:
                bad.append(f"{where}:{line}: layer {layer} imports {module or PACKAGE} from the higher layer {target}")
            if target == "rigging.cli" and layer != "rigging.cli":
                bad.append(f"{where}:{line}: {module} is the command line: only its entry points use it")
            if name and name.startswith("_") and not name.startswith("__") and module != me:
                bad.append(f"{where}:{line}: imports the private name {name} from {module}")
            parts = module.split(".")
            for k, part in enumerate(parts):
                if part.startswith("_") and not part.startswith("__") and ".".join(parts[:k]) != me.rpartition(".")[0]:
                    bad.append(f"{where}:{line}: imports the private module {module} from outside its package")
            continue
        top = module.split(".")[0]
        if top in BLENDER and layer not in BLENDER_LAYERS:
            bad.append(f"{where}:{line}: layer {layer} imports {module} (only {', '.join(BLENDER_LAYERS)} may)")
        if top in HEAVY and layer in NUMPY_ONLY and top not in OPTIONAL_IN.get(layer, ()):
            bad.append(f"{where}:{line}: layer {layer} imports {module} (numpy only)")
    return bad


MODULES = _modules()


def test_every_module_belongs_to_a_layer():
    orphans = [str(p.relative_to(ROOT)) for p in MODULES if _layer(_dotted(p)) is None and p.parent.name != "rigging"]
    loose = [p.name for p in (ROOT / "rigging").glob("*.py") if p.name != "__init__.py"]
    assert not orphans and not loose, (orphans, loose)


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_follow_the_layers(path):
    bad = _violations(path)
    assert not bad, "\n".join(bad)


def test_the_rules_catch_a_pure_module_importing_bpy(tmp_path):
    """A geometry module that imports bpy (even inside a function) is reported, with file and line."""
    fake = ROOT / "rigging" / "geometry" / "envelope.py"
    copy = tmp_path / "rigging" / "geometry" / "envelope.py"
    copy.parent.mkdir(parents=True)
    copy.write_text(fake.read_text() + "\n\ndef _f():\n    import bpy\n    from ...rigging.blender import rig\n")
    bad = _violations(copy, root=tmp_path)
    assert any("layer rigging.geometry imports bpy" in b for b in bad), bad
    assert any("higher layer rigging.blender" in b for b in bad), bad


BLOCKER = textwrap.dedent(
    """
    import importlib, importlib.abc, pkgutil, sys
    blocked = set(sys.argv[1].split(","))
    class Block(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in blocked:
                raise ImportError(f"blocked import of {name}")
            return None
    sys.meta_path.insert(0, Block())
    n = 0
    for package in sys.argv[2].split(","):
        pkg = importlib.import_module(package)
        for m in pkgutil.walk_packages(pkg.__path__, package + "."):
            importlib.import_module(m.name)
            n += 1
    print(n)
    """
)


@pytest.mark.parametrize(("packages", "blocked"), [
    ("ema_rig.ema_bvh,ema_rig.rigging.geometry", "bpy,mathutils,bpy_extras,scipy,trimesh,pymeshlab,matplotlib,tqdm"),
    ("ema_rig.rigging.mesh,ema_rig.rigging.plan,ema_rig.rigging.outputs", "bpy,mathutils,bpy_extras"),
], ids=["numpy-only", "no-blender"])
def test_pure_layers_import_with_those_modules_missing(packages, blocked):
    """Run, not read: every module of these layers imports while the heavier modules cannot be found."""
    result = subprocess.run([sys.executable, "-c", BLOCKER, blocked, packages], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    assert int(result.stdout.strip()) >= 10


#: A module a reader can hold in their head, a function they can see at once.
MAX_MODULE_LINES, MAX_FUNCTION_LINES = 400, 80


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(ROOT)))
def test_modules_and_functions_stay_small(path):
    text = path.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= MAX_MODULE_LINES, f"{path.name}: {len(text.splitlines())} lines"
    long = [f"{node.name} ({node.end_lineno - node.lineno + 1} lines, line {node.lineno})"
            for node in ast.walk(ast.parse(text)) if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
            and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES]
    assert not long, f"{path.name}: {', '.join(long)}"
