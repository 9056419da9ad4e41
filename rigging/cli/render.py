"""``ema-rig render``: recordings to MP4 videos (Workbench, headless), a whole corpus in parallel.

One input with ``--jobs 1`` renders in this process.  Otherwise every input gets
its own process (bpy keeps one scene state per process, and a crash stays with
its file): ``python <ema_rig>/rigging/cli/batch.py render <input> -o <out> …`` with
this Python's bpy, or ``BLENDER -b --factory-startup --python batch.py -- render …``
with ``--blender`` (or when running inside Blender).  Outputs that already exist
are skipped (they are written atomically, so an existing one is complete) unless
``--force``; ``--shard K/N`` takes every input whose 0-based index i in sorted
order has ``i % N == K - 1``.  Failures print one line per file; exit status 1 if any.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import functools
import importlib.util
import os
import re
import subprocess
import sys
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from ...ema_bvh.errors import EmaError, SettingsError
from .args import LAYOUTS, NO_BPY, add_spec_flags, failure_message, missing_module, spec_from_args

__all__ = ["add_render", "child_command", "output_paths", "parse_resolution", "parse_shard", "quiet_stdout",
           "select_shard"]

#: Options the parent handles itself and does not hand to the per-file processes.
_PARENT_ONLY = {"help", "inputs", "output", "out_dir", "jobs", "shard", "force", "blender", "quiet"}
_ERROR = "ema-rig: error: "


def parse_resolution(text: str) -> tuple[int, int]:
    """``WxH`` (or ``W,H``) in pixels, both even and at least 16 (H.264 needs even sizes)."""
    parts = [p for p in re.split(r"[x×,\s]+", text.strip().lower()) if p]
    try:
        w, h = (int(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected WIDTHxHEIGHT, e.g. 640x360") from None
    if w < 16 or h < 16 or w % 2 or h % 2:
        raise argparse.ArgumentTypeError(f"{text!r}: width and height must be even and at least 16")
    return w, h


def parse_shard(text: str) -> tuple[int, int]:
    """``K/N`` with 1 <= K <= N."""
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", text)
    if not m or not 1 <= int(m[1]) <= int(m[2]):
        raise argparse.ArgumentTypeError(f"{text!r}: expected K/N with 1 <= K <= N, e.g. 2/8")
    return int(m[1]), int(m[2])


def select_shard(items: Sequence[Any], k: int, n: int) -> list[Any]:
    """The items of shard ``k`` of ``n`` (1-based ``k``): index i with ``i % n == k - 1``."""
    return [item for i, item in enumerate(items) if i % n == k - 1]


def output_paths(args: argparse.Namespace) -> list[tuple[Path, Path]]:
    """``(input, output .mp4)`` pairs in sorted input order, before sharding and resume."""
    from ...ema_bvh.cli import expand_inputs

    found = sorted(expand_inputs(args.inputs), key=lambda pair: str(pair[0]))
    if not found:
        raise SettingsError("no input files found")
    if args.output is not None:
        if len(found) != 1:
            raise SettingsError(f"-o names one video but there are {len(found)} inputs: use --out-dir")
        pairs = [(found[0][0], Path(args.output))]
    else:
        pairs = [(src, Path(args.out_dir) / rel.with_suffix(".mp4")) for src, rel in found]
    seen: dict[Path, Path] = {}
    for src, out in pairs:
        if out.suffix.lower() != ".mp4":
            raise SettingsError(f"{out}: the output must be an .mp4 file")
        key = out.resolve()
        if key in seen:
            raise SettingsError(f"{seen[key]} and {src} would both be rendered to {out}")
        seen[key] = src
    if len(pairs) > 1 and (args.audio or args.labels):
        raise SettingsError("--audio/--labels name one file: with several inputs they are found next to each input")
    return pairs


def _flag_text(value: Any) -> str:
    if isinstance(value, tuple | list):
        return ",".join(_flag_text(v) for v in value)
    return repr(value) if isinstance(value, float) else str(value)


def child_command(parser: argparse.ArgumentParser, args: argparse.Namespace, src: Path, out: Path,
                  blender: str | None = None) -> list[str]:
    """The command that renders one input in its own process, with every option of ``args`` that was set."""
    from . import batch

    flags: list[str] = [str(src), "-o", str(out), "--force", "--quiet"]
    for action in parser._actions:
        if not action.option_strings or action.dest in _PARENT_ONLY:
            continue
        value, default = getattr(args, action.dest, None), action.default
        if value is None or value == default:
            continue
        if isinstance(action, argparse.BooleanOptionalAction):
            flags.append(action.option_strings[0 if value else 1])  # --x / --no-x
        elif action.nargs == 0:
            flags.append(action.option_strings[-1])
        else:
            flags.append(f"{action.option_strings[-1]}={_flag_text(value)}")
    script = str(Path(batch.__file__).resolve())
    if blender:
        return [blender, "-b", "--factory-startup", "--python", script, "--", "render", *flags]
    return [sys.executable, script, "render", *flags]


def _have_bpy() -> bool:
    if "bpy" in sys.modules:
        return True
    try:
        return importlib.util.find_spec("bpy") is not None
    except (ImportError, ValueError):
        return False


def _blender_binary(args: argparse.Namespace) -> str | None:
    """``--blender``, or Blender's own binary when running inside it (None: this Python's bpy module)."""
    if args.blender:
        return args.blender
    bpy = sys.modules.get("bpy")
    return getattr(getattr(bpy, "app", None), "binary_path", "") or None


@contextlib.contextmanager
def quiet_stdout(enabled: bool) -> Iterator[None]:
    """Send file descriptor 1 (Blender's per-frame log) to /dev/null while rendering."""
    if not enabled:
        yield
        return
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def _companion(given: str | None, off: bool, src: Path, suffixes: tuple[str, ...]) -> Path | bool:
    from ...ema_bvh.labels import find_companion

    if off:
        return False
    if given:
        return Path(given)
    return find_companion(src, suffixes) or False


def _render_here(args: argparse.Namespace, src: Path, out: Path) -> str:
    """Render one input in this process; returns the success line."""
    from ...ema_bvh.labels import LABEL_SUFFIXES
    from ...ema_bvh.readers import read_recording

    if not _have_bpy():
        raise EmaError("ema-rig render " + NO_BPY.format(command="render") + ", or pass --blender PATH")
    layout = None if args.layout in (None, "auto") else args.layout
    rec = read_recording(src, layout=layout, units=args.units)
    rec.meta.setdefault("path", str(src))
    one = copy.copy(args)
    one.input = str(src)
    spec = spec_from_args(one, rec)
    try:
        from tqdm import tqdm

        from ..blender.render_scene import render_recording
    except ImportError as exc:
        raise missing_module(exc, "render") from None
    with tqdm(total=0, unit="frame", desc=src.name, disable=True if args.quiet else None) as bar:
        def progress(done: int, total: int) -> None:
            bar.total = total
            bar.update(done - bar.n)

        with quiet_stdout(not args.verbose):
            result = render_recording(
                rec, out, spec, audio=_companion(args.audio, args.no_audio, src, (".wav",)),
                audio_offset_s=args.audio_offset, labels=_companion(args.labels, args.no_labels, src, LABEL_SUFFIXES),
                caption=args.caption, view=args.view, fps=args.fps, resolution=args.resolution,
                render_aa=args.aa, frame=args.frame, name=src.stem, progress=progress,
                strip=getattr(args, "strip", None), strip_height=getattr(args, "strip_height", None))
    return (f"{result.path}: {result.frames} frames at {result.fps:g} fps ({result.duration_s:.2f} s), "
            f"rendered in {result.seconds:.1f} s" + (f"; {result.head_correction}" if result.head_correction else ""))


def _render_child(command: list[str]) -> str | None:
    """Run one per-file process; None on success, else its one-line error."""
    proc = subprocess.run(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                          errors="replace", check=False)
    if proc.returncode == 0:
        return None
    lines = [ln.strip() for ln in proc.stderr.splitlines() if ln.strip()]
    errors = [ln[len(_ERROR):] for ln in lines if ln.startswith(_ERROR)]
    return errors[-1] if errors else (lines[-1] if lines else f"exit status {proc.returncode}")


def _one_line(src: Path, message: str) -> str:
    message = " | ".join(str(message).splitlines())
    return message if str(src) in message else f"{src}: {message}"


def _render(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    if args.jobs < 1:
        raise SettingsError(f"--jobs must be at least 1, got {args.jobs}")
    pairs = output_paths(args)
    if args.shard:
        pairs = select_shard(pairs, *args.shard)
    todo = [(s, o) for s, o in pairs if args.force or not o.exists()]
    skipped = len(pairs) - len(todo)
    failed = 0
    if len(todo) == 1 and args.jobs == 1 and not args.blender:
        src, out = todo[0]
        out.parent.mkdir(parents=True, exist_ok=True)
        try:
            line = _render_here(args, src, out)
        except Exception as exc:
            print(failure_message(exc, src), file=sys.stderr)
            return 1
        if not args.quiet:
            print(line)
        return 0
    blender = _blender_binary(args)
    if blender is None and not _have_bpy() and todo:
        raise EmaError("ema-rig render " + NO_BPY.format(command="render") + ", or pass --blender PATH")
    from tqdm import tqdm

    for _, out in todo:
        out.parent.mkdir(parents=True, exist_ok=True)
    with tqdm(total=len(todo), unit="file", disable=True if args.quiet else None) as bar, \
            ThreadPoolExecutor(max_workers=args.jobs) as pool:
        futures = {pool.submit(_render_child, child_command(parser, args, s, o, blender)): (s, o) for s, o in todo}
        for future in as_completed(futures):
            src, out = futures[future]
            error = future.result()
            if error is None and not out.is_file():
                error = "the render process ended without writing the video"
            if error is not None:
                failed += 1
                for leftover in out.parent.glob(f".{out.stem}.*.tmp-*"):  # a process that crashed
                    leftover.unlink(missing_ok=True)
                bar.write(_ERROR + _one_line(src, error), file=sys.stderr)
            elif not args.quiet:
                bar.write(str(out))
            bar.update(1)
    if not args.quiet:
        print(f"{len(todo) - failed} rendered, {skipped} skipped (already there), {failed} failed")
    return 1 if failed else 0


def add_render(subparsers: argparse._SubParsersAction) -> None:
    """``ema-rig render INPUT… (-o OUT.mp4 | --out-dir DIR)``."""
    p = subparsers.add_parser(
        "render", help="render rigged recordings to MP4 (with sound) headless",
        description="Rig each recording in a new scene and render it with Workbench to an H.264/AAC MP4: "
                    "a midsagittal view (face to the left), an oblique 3-D view, or both side by side.")
    p.add_argument("inputs", nargs="+", help="recordings, directories (searched recursively) or glob patterns")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("-o", "--output", metavar="OUT.mp4", help="the video (one input only)")
    where.add_argument("--out-dir", metavar="DIR", help="one <input stem>.mp4 per input, sub-folders mirrored")
    p.add_argument("--layout", help=f"EST channel layout ({', '.join(LAYOUTS)}) or a TOML map (default: auto)")
    p.add_argument("--units", choices=("mm", "cm", "m", "0.01mm"), help="unit of the positions in the file")
    sound = p.add_mutually_exclusive_group()
    sound.add_argument("--audio", metavar="WAV", help="the sound (default: the WAV found next to the input)")
    sound.add_argument("--no-audio", action="store_true", help="render without sound")
    p.add_argument("--audio-offset", type=float, default=0.0, metavar="S",
                   help="EMA time (s) of the first audio sample; labels move with it (default 0)")
    labels = p.add_mutually_exclusive_group()
    labels.add_argument("--labels", metavar="FILE", help="label file (.lab/.TextGrid; default: found next to "
                        "the input): timeline markers at the label starts")
    labels.add_argument("--no-labels", action="store_true", help="ignore label files")
    p.add_argument("--caption", action="store_true", help="show each label as a caption while it lasts")
    p.add_argument("--strip", metavar="ROWS",
                   help="a data strip under the view: waveform or spectrogram, then signals and coils, e.g. "
                        "waveform,T1.z,jaw or spectrogram,T1.speed,UL-LL (the labels come as its last row)")
    p.add_argument("--strip-height", type=int, metavar="PX", help="height of the strip (default 0.6 x the view's)")
    p.add_argument("--view", choices=("sagittal", "oblique", "both"), default="sagittal",
                   help="sagittal (orthographic, face to the left), oblique (3-D) or both side by side")
    p.add_argument("--frame", choices=("all", "rig"), default="all",
                   help="frame every coil and mesh (all), or leave the head reference coils out (rig)")
    p.add_argument("--fps", type=float, default=25.0, help="video frame rate (default 25)")
    p.add_argument("--resolution", type=parse_resolution, default=(640, 360), metavar="WxH",
                   help="size of each view in pixels (default 640x360; both views: twice as wide)")
    p.add_argument("--aa", choices=("OFF", "FXAA", "5", "8", "11", "16", "32"), default="FXAA",
                   help="Workbench anti-aliasing (default FXAA; 8 is about 2x slower)")
    add_spec_flags(p)
    p.add_argument("--jobs", type=int, default=1, help="files rendered at once, one process each (default 1)")
    p.add_argument("--shard", type=parse_shard, metavar="K/N", help="render only shard K of N of the inputs")
    p.add_argument("--force", action="store_true", help="render even where the output exists")
    p.add_argument("--blender", metavar="PATH", help="render with this Blender binary (blender -b …) instead "
                   "of this Python's bpy module")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar, only errors")
    p.add_argument("-v", "--verbose", action="store_true", help="show Blender's render log")
    p.set_defaults(func=functools.partial(_render, parser=p))
