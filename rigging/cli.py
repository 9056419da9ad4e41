"""The ``ema-rig`` command: rigs, the demo, videos, evaluation, glTF export, meshes and the extension zip.

Each subcommand is added by one small ``_add_<name>(subparsers)`` function listed
in :data:`SUBCOMMANDS`; it sets ``func`` to a handler taking the parsed
arguments and returning an exit code.  Errors print on one line and exit 1.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from .cli_build import add_build, add_demo
from .cli_eval import add_evaluate, add_export
from .cli_kinematics import add_kinematics, add_landmarks
from .cli_mesh import add_mesh
from .cli_render import add_render

__all__ = ["SUBCOMMANDS", "build_parser", "main"]


def _extension_build(args: argparse.Namespace) -> int:
    from .extension import build_extension

    zip_path = build_extension(args.output_dir, source_dir=args.source_dir)
    print(zip_path)
    return 0


def _add_extension(subparsers: argparse._SubParsersAction) -> None:
    ext = subparsers.add_parser("extension", help="package ema-rig as a Blender extension")
    actions = ext.add_subparsers(dest="action", required=True, metavar="ACTION")
    build = actions.add_parser("build", help="build and validate the extension zip")
    build.add_argument("-o", "--output-dir", default="dist", help="directory for the zip (default: dist)")
    build.add_argument("--source-dir", default=None,
                       help="package directory to build from (default: the installed ema_rig)")
    build.set_defaults(func=_extension_build)


#: Functions that each add one subcommand to the parser.
SUBCOMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [_add_extension, add_build, add_demo]
SUBCOMMANDS.append(add_render)
SUBCOMMANDS.extend([add_evaluate, add_export, add_mesh])
SUBCOMMANDS.extend([add_kinematics, add_landmarks])


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ema-rig", description=__doc__.splitlines()[0])
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in SUBCOMMANDS:
        add(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except (ValueError, OSError, RuntimeError) as exc:
        print("ema-rig: error: " + " | ".join(str(exc).splitlines()), file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
