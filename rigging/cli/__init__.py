"""The ``ema-rig`` command: rigs, the demo, videos, evaluation, glTF export, meshes and the extension zip.

Each subcommand is added by one small ``_add_<name>(subparsers)`` function listed
in :data:`SUBCOMMANDS`; it sets ``func`` to a handler taking the parsed
arguments and returning an exit code.  Errors print on one line and exit 1.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from .args import failure_message
from .build import add_build, add_demo
from .evaluate import add_evaluate, add_export
from .kinematics import add_kinematics, add_landmarks
from .live import add_record, add_stream, add_wave_bridge
from .mesh import add_mesh
from .render import add_render

__all__ = ["SUBCOMMANDS", "build_parser", "main"]


def _extension_build(args: argparse.Namespace) -> int:
    from .extension import PLATFORMS, build_extension

    platforms = list(PLATFORMS) if args.split_platforms else (args.platform or None)
    wheels = () if args.no_wheels else None
    kwargs = {"wheels": wheels} if wheels is not None else {}
    zips = build_extension(args.output_dir, source_dir=args.source_dir, platforms=platforms,
                           wheel_dir=args.wheel_dir, **kwargs)
    for zip_path in zips:
        print(f"{zip_path}\t{zip_path.stat().st_size / 1e6:.1f} MB")
    return 0


def _add_extension(subparsers: argparse._SubParsersAction) -> None:
    from .extension import PLATFORMS

    ext = subparsers.add_parser("extension", help="package ema-rig as a Blender extension")
    actions = ext.add_subparsers(dest="action", required=True, metavar="ACTION")
    build = actions.add_parser("build", help="build and validate the extension zip(s), one per platform, "
                                             "with the wheels Blender lacks (scipy, matplotlib, trimesh, tqdm, pylsl)")
    build.add_argument("-o", "--output-dir", default="dist", help="directory for the zips (default: dist)")
    build.add_argument("--source-dir", default=None,
                       help="package directory to build from (default: the installed ema_rig)")
    build.add_argument("--split-platforms", action="store_true",
                       help=f"one zip for each of {', '.join(PLATFORMS)} (default: this machine's platform only)")
    build.add_argument("--platform", action="append", choices=list(PLATFORMS),
                       help="build for this platform (repeatable)")
    build.add_argument("--wheel-dir", default=None,
                       help="wheel cache: fetched once with pip download, then reused offline "
                            "(default: $EMA_RIG_WHEEL_DIR or ~/.cache/ema-rig/wheels)")
    build.add_argument("--no-wheels", action="store_true",
                       help="bundle no wheels (only for Blenders that have scipy etc. installed)")
    build.set_defaults(func=_extension_build)


#: Functions that each add one subcommand to the parser.
SUBCOMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [_add_extension, add_build, add_demo]
SUBCOMMANDS.append(add_render)
SUBCOMMANDS.extend([add_evaluate, add_export, add_mesh])
SUBCOMMANDS.extend([add_kinematics, add_landmarks])
SUBCOMMANDS.extend([add_stream, add_record, add_wave_bridge])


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
    except Exception as exc:  # the error policy: ema_bvh.errors
        print(failure_message(exc), file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
