"""Headless entry point: the ``ema-rig`` commands inside Blender or any Python with bpy.

    python -m ema_rig.rigging.cli.batch build rec.ema -o scene.blend
    blender -b --python <ema_rig>/rigging/cli/batch.py -- build rec.ema -o scene.blend
    blender -b base.blend --python <ema_rig>/rigging/cli/batch.py -- build rec.ema --keep-scene -o out.blend

Arguments after ``--`` (Blender's own arguments come before it) go to the same
parser as ``ema-rig``, so every subcommand and flag is the same.  Run as a
file (``--python``) this module is not inside its package; it then finds the
``ema_rig`` package it belongs to (the enabled extension ``bl_ext.*.ema_rig``,
or the checkout it sits in, loaded under its own name) and runs from there.
This module imports nothing from the package at module level for that reason.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from collections.abc import Sequence
from pathlib import Path

__all__ = ["main", "script_args"]


def script_args(argv: Sequence[str]) -> list[str]:
    """The arguments meant for ema-rig: those after the first ``--``, else all but the program name."""
    args = list(argv)
    if "--" in args:
        return args[args.index("--") + 1:]
    return args[1:]


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``ema-rig`` on :func:`script_args` of ``argv`` (default ``sys.argv``); returns the exit code."""
    try:  # Blender's start-up puts the extensions' bundled wheels (tqdm, scipy …) on sys.path
        import bpy  # noqa: F401
    except ImportError:  # pragma: no cover - the commands that need bpy say so themselves
        pass
    from . import main as cli_main

    return cli_main(script_args(sys.argv if argv is None else argv))


def _package_name(root: Path) -> str:
    """Name under which the package in ``root`` is (or is now) imported."""
    init = (root / "__init__.py").resolve()
    for name, module in list(sys.modules.items()):
        file = getattr(module, "__file__", None)
        if file and Path(file).resolve() == init:
            return name
    name = "ema_rig" if "ema_rig" not in sys.modules else "_ema_rig_batch"
    spec = importlib.util.spec_from_file_location(name, init, submodule_search_locations=[str(root)])
    if spec is None or spec.loader is None:  # pragma: no cover - the file is right there
        raise ImportError(f"cannot load the ema_rig package from {root}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return name


if __name__ == "__main__":
    if __package__:  # python -m ema_rig.rigging.cli.batch
        sys.exit(main())
    package = _package_name(Path(__file__).resolve().parents[2])
    sys.exit(importlib.import_module(f"{package}.rigging.cli.batch").main(sys.argv))
