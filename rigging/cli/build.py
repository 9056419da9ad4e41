"""``ema-rig build`` and ``ema-rig demo``: a rigged, animated .blend from a recording, or from nothing.

The flags map one to one onto :class:`..plan.spec.RigSpec` fields; flags not given
keep the spec's defaults (roles detected from the coil names, built-in meshes,
automatic bind sample and hinge).  The handlers import bpy only when they run,
so ``ema-rig --help`` works without Blender.  The same parser serves
``blender -b --python rigging/cli/batch.py -- build …`` (see :mod:`.batch`).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from ...ema_bvh.errors import EmaError, SettingsError
from .args import (
    LAYOUTS,
    NO_BPY,
    add_spec_flags,
    missing_module,
    print_head_correction,
    read_input,
    spec_from_args,
)

__all__ = ["add_build", "add_demo"]


def _labels(args: argparse.Namespace) -> Path | None:
    """The label file for ``--labels``: the one given, none (``none``), or a .lab/.TextGrid beside INPUT."""
    from ...ema_bvh.labels import LABEL_SUFFIXES, find_companion

    if args.labels is None:
        return find_companion(args.input, LABEL_SUFFIXES)
    if args.labels.strip().lower() == "none":
        return None
    path = Path(args.labels)
    if not path.is_file():
        raise SettingsError(f"{args.labels}: no such label file")
    return path


def _build(args: argparse.Namespace) -> int:
    from ..blender.scene import check_blend_path

    out = check_blend_path(args.output)
    rec = read_input(args)
    spec = spec_from_args(args, rec)
    try:
        import bpy  # fail here, before any work, when Blender is missing
    except ImportError:
        raise EmaError("ema-rig build " + NO_BPY.format(command="build")) from None
    from ..blender.scene import build_scene, new_scene, save_blend

    labels = _labels(args)  # a missing --labels file fails before the build
    scene = None if args.keep_scene else new_scene()
    try:
        coll, rig = build_scene(rec, spec, name=Path(args.input).stem, scene=scene,
                                set_frame_range=args.frame_range)
    except ImportError as exc:
        raise missing_module(exc, "build") from None
    markers = []
    if labels is not None:
        from ..blender.labels import add_labels_for_recording

        markers = add_labels_for_recording(bpy.context.scene, coll, labels, offset_s=args.audio_offset)
    save_blend(out)
    bones = len(rig.armature.data.bones) if rig.armature is not None else 0
    print(f"{out}: {rig.collection.name}, {rec.n_coils} coils, {rec.n_frames} samples, {bones} bones, "
          f"bound at sample {rig.bind_frame}")
    if labels is not None:
        print(f"labels: {len(markers)} timeline markers from {labels}")
    print_head_correction(rig)
    for note in rig.notes:
        print(f"note: {note}")
    return 0


def add_build(subparsers: argparse._SubParsersAction) -> None:
    """``ema-rig build INPUT … -o scene.blend``."""
    p = subparsers.add_parser("build", help="build a rigged, animated .blend from a recording",
                              description="Read a recording (any supported format or BVH), add its coils "
                                          "to a new scene, build the tongue/jaw rig and save a .blend.")
    p.add_argument("input", help="recording (.ema/.pos/.tsv/.txt/.bvh)")
    p.add_argument("-o", "--output", required=True, metavar="SCENE.blend", help="the .blend to write")
    p.add_argument("--layout", help=f"EST channel layout ({', '.join(LAYOUTS)}) or a TOML map (default: auto)")
    p.add_argument("--units", choices=("mm", "cm", "m", "0.01mm"), help="unit of the positions in the file")
    p.add_argument("--frame-range", action=argparse.BooleanOptionalAction, default=True,
                   help="make the scene's frame range cover the recording (default: yes)")
    p.add_argument("--keep-scene", action="store_true",
                   help="add to the file Blender has open (blender -b base.blend --python …) instead of "
                        "an empty one")
    p.add_argument("--labels", metavar="FILE",
                   help="segment labels (.lab/.TextGrid) as timeline markers; 'none' for no markers "
                        "(default: a label file named like INPUT beside it, if any)")
    p.add_argument("--audio-offset", type=float, default=0.0, metavar="S",
                   help="audio (label) time minus EMA time, s (default 0: both clocks start together)")
    add_spec_flags(p)
    p.set_defaults(func=_build)


# --------------------------------------------------------------------- demo
def _demo(args: argparse.Namespace) -> int:
    try:
        import bpy  # noqa: F401
    except ImportError:
        raise EmaError("ema-rig demo " + NO_BPY.format(command="demo")) from None
    from .demo import run_demo

    out = Path(args.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    try:
        demo = run_demo(out, duration_s=args.duration, seed=args.seed,
                        log=None if args.quiet else lambda line: print(line, flush=True))
    except ImportError as exc:
        raise missing_module(exc, "demo") from None
    files = ", ".join(str(p) for p in demo.files.values())
    print(f"demo done in {time.perf_counter() - start:.1f} s: {files}")
    return 0


def add_demo(subparsers: argparse._SubParsersAction) -> None:
    """``ema-rig demo -o DIR``."""
    p = subparsers.add_parser("demo", help="the built-in synthetic speaker: video with sound, evaluation, .blend, .glb",
                              description="Write DIR/synthetic.bvh, DIR/synthetic.wav and DIR/demo.blend: "
                                          "the synthetic speaker with built-in meshes, rigged and animated, "
                                          "with the speech as a sound strip.")
    p.add_argument("-o", "--output-dir", required=True, metavar="DIR", help="folder for the demo files")
    p.add_argument("--duration", type=float, default=3.0, metavar="S", help="seconds of speech (default 3)")
    p.add_argument("--seed", type=int, default=0, help="syllable sequence seed (default 0)")
    p.add_argument("-q", "--quiet", action="store_true", help="print only the final line")
    p.set_defaults(func=_demo)
