"""``ema2bvh``: convert EMA recordings (one file or a whole corpus) to BVH.

Examples::

    ema2bvh mngu0_s1_0001.ema -o mngu0_s1_0001.bvh
    ema2bvh corpus/ --out-dir bvh/ --jobs 2          # every .ema/.pos/.tsv below corpus/
    ema2bvh 'data/*.pos' --out-dir bvh --single-root
    ema2bvh --info --json recording.pos
    ema2bvh --synthetic -o speaker.bvh               # built-in synthetic speaker, no data needed
    ema2bvh raw.pos -o out.bvh --head-correct Ch1,Ch2,Ch3 --max-gap 0.05 --filter 20

Processing (optional) runs after reading in a fixed order: --rms-max, --head-correct,
--occlusal, --max-gap, --filter, --resample (coil-axis sign continuity always).

Errors are printed on one line per file, naming the file at fault (the input
for reading errors, the output for writing errors); the other files of a batch
are still converted, the "N of M files converted" summary is printed and the
exit status is 1 if any file failed.  Outputs must be regular file paths: a
directory, device, FIFO or socket is never replaced.
"""

from __future__ import annotations

import argparse
import glob
import json
import sys
import warnings
from collections.abc import Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from .errors import EmaError, EmaFormatError, SettingsError

PROG = "ema2bvh"
#: Extensions picked up when a directory is given as input.
CORPUS_EXTENSIONS = (".ema", ".pos", ".tsv", ".amp", ".mat")
SYNTHETIC = "<synthetic speaker>"


@dataclass
class Job:
    source: str
    output: str | None


@dataclass
class Outcome:
    source: str
    output: str | None
    ok: bool
    message: str = ""
    warnings: tuple[str, ...] = ()
    info: dict | None = None


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog=PROG,
        description="Convert EMA recordings (EST_Track .ema, Carstens .pos, NDI Wave .tsv, BVH) to "
        "multi-root BVH: one ROOT per coil, absolute positions in mm and the coil axis as rotation.",
        epilog="Formats are recognised from the file content. Import into Blender with "
        "global_scale=0.001 (mm to m), or use the ema-rig extension.",
    )
    ap.add_argument("inputs", nargs="*", help="files, directories (searched recursively) or glob patterns")
    ap.add_argument("-o", "--output", help="output .bvh (single input only)")
    ap.add_argument("--out-dir", help="output directory (one .bvh per input, sub-folders mirrored)")
    ap.add_argument("--synthetic", action="store_true", help="convert the built-in synthetic speaker")
    ap.add_argument("--layout", help="EST channel layout: mngu0, mocha, artk, generic or a TOML mapping file")
    ap.add_argument("--units", help="override the position unit of the input: mm, cm, m, 0.01mm")
    ap.add_argument(
        "--rotation",
        choices=("euler", "normal", "none"),
        default="euler",
        help="coil axis as Euler rotation (default), raw axis components, or positions only",
    )
    ap.add_argument("--single-root", action="store_true", help="dummy-root layout for single-skeleton readers")
    ap.add_argument("--scale", type=float, default=1.0, help="multiply positions (default 1.0: millimetres)")
    ap.add_argument("--calibration", metavar="FILE",
                    help="AG500 .amp: per-channel x transmitter factors (12 rows x 6, or .npy)")
    ap.add_argument("--keep-empty", action="store_true",
                    help="also write coils that have no valid sample (unused sockets), as zeros")
    proc = ap.add_argument_group("processing", "applied after reading, in this order "
                                 "(ema_rig.ema_bvh.processing.process); coil names as in --info")
    proc.add_argument("--rms-max", type=float, metavar="X",
                      help="mark samples with Carstens rms above X invalid (needs an rms channel)")
    proc.add_argument("--head-correct", metavar="REF,REF,REF",
                      help="remove head motion using these reference coils (>= 3 non-collinear; 2 for 2-D data)")
    proc.add_argument("--occlusal", metavar="FRONT,LEFT,RIGHT",
                      help="rotate into occlusal-plane axes from three coils (plane z = 0, front at origin)")
    proc.add_argument("--max-gap", type=float, metavar="SECONDS",
                      help="fill interior gaps up to SECONDS by PCHIP interpolation (default: no filling)")
    proc.add_argument("--filter", type=float, metavar="HZ",
                      help="zero-phase 5th-order Butterworth low-pass at HZ, per valid run")
    proc.add_argument("--resample", type=float, metavar="HZ", help="resample to HZ (anti-aliased when downsampling)")
    ap.add_argument("--jobs", type=int, default=1, help="files converted in parallel (default 1)")
    ap.add_argument("--info", action="store_true", help="describe the inputs instead of converting")
    ap.add_argument("--json", action="store_true", help="with --info: print JSON")
    return ap


def expand_inputs(inputs: Sequence[str]) -> list[tuple[Path, Path]]:
    """(file, path relative to its input root) for files, directories and glob patterns."""
    found: list[tuple[Path, Path]] = []
    for raw in inputs:
        p = Path(raw)
        if p.is_dir():
            for sub in sorted(p.rglob("*")):
                if sub.is_file() and sub.suffix.lower() in CORPUS_EXTENSIONS:
                    found.append((sub, sub.relative_to(p)))
        elif p.exists():
            found.append((p, Path(p.name)))
        elif glob.has_magic(raw):
            matches = sorted(glob.glob(raw, recursive=True))
            found.extend((Path(m), Path(Path(m).name)) for m in matches if Path(m).is_file())
            if not matches:
                found.append((p, Path(p.name)))  # reported as missing later
        else:
            found.append((p, Path(p.name)))
    return found


def _read(source: str, layout: str | None, units: str | None, calibration: str | None = None):
    if source == SYNTHETIC:
        from .synth import synthetic_recording

        return synthetic_recording()
    from .readers import read_recording

    options = {"calibration": calibration} if calibration else {}
    if options and not source.lower().endswith(".amp"):
        raise SettingsError("--calibration applies to AG500 amplitude (.amp) files only")
    return read_recording(source, layout=layout, units=units, **options)


def _run_job(job: Job, opts: dict) -> Outcome:
    """Convert (or describe) one file; never raises (any failure becomes an Outcome)."""
    try:
        return _convert(job, opts)
    except MemoryError:
        return Outcome(job.source, job.output, False, f"{job.source}: out of memory while converting this file")
    except Exception as exc:  # a bug (errors.is_reported is False): one line naming it, and the batch goes on
        return Outcome(job.source, job.output, False, f"{job.source}: internal error "
                       f"({type(exc).__name__}: {exc}); please report it with this file")


def _convert(job: Job, opts: dict) -> Outcome:
    from .atomic import check_output_path
    from .bvh import write_bvh

    caught: list[str] = []
    try:
        if job.output is not None:
            check_output_path(job.output)  # refuse a bad output before the (slow) reading
        with warnings.catch_warnings(record=True) as wlist:
            warnings.simplefilter("always")
            rec = _read(job.source, opts["layout"], opts["units"], opts["calibration"])
            if opts["info"]:
                info = rec.summary()
                info["file"] = job.source
                return Outcome(job.source, None, True, info=info,
                               warnings=tuple(str(w.message) for w in wlist))
            if opts["processing"]:
                from .processing import process

                rec = process(rec, **opts["processing"])
            if not opts["keep_empty"]:
                rec = _drop_never_valid(rec)
            write_bvh(rec, job.output, rotation=opts["rotation"], single_root=opts["single_root"],
                      scale=opts["scale"])
            caught = [str(w.message) for w in wlist]
    except EmaFormatError as exc:
        return Outcome(job.source, job.output, False, str(exc))
    except EmaError as exc:
        return Outcome(job.source, job.output, False, f"{job.source}: {exc}")
    except OSError as exc:
        return Outcome(job.source, job.output, False, f"{exc.filename or job.source}: {exc.strerror or exc}")
    return Outcome(job.source, job.output, True, warnings=tuple(caught))


def _result(job: Job, future: Future) -> Outcome:
    """The Outcome of a job run in a worker process, also when the worker died."""
    try:
        return future.result()
    except Exception as exc:  # BrokenProcessPool (worker killed, e.g. out of memory) and the like
        return Outcome(job.source, job.output, False,
                       f"{job.source}: the conversion process failed ({type(exc).__name__}: {exc})")


def _drop_never_valid(rec):
    """Leave out coils without a single valid sample (unused sockets, empty sensors)."""
    keep = [c for c, ok in zip(rec.coils, rec.valid.any(axis=0), strict=True) if ok]
    if len(keep) == rec.n_coils or not keep:
        return rec
    dropped = [c for c in rec.coils if c not in keep]
    warnings.warn(f"left out {len(dropped)} coils without valid samples: {', '.join(dropped)} "
                  "(--keep-empty writes them)", stacklevel=2)
    return rec.select(keep)


def _plan(args: argparse.Namespace, parser: argparse.ArgumentParser) -> list[Job]:
    sources = expand_inputs(args.inputs)
    if args.synthetic:
        sources.append((Path(SYNTHETIC), Path("synthetic.bvh")))
    if not sources:
        parser.error("no input: give EMA files, a directory, a glob pattern or --synthetic")
    if args.info:
        return [Job(str(src), None) for src, _ in sources]
    if args.output and args.out_dir:
        parser.error("use either -o/--output or --out-dir, not both")
    if args.output:
        if len(sources) != 1:
            parser.error(f"-o/--output takes a single input, got {len(sources)}; use --out-dir")
        return [Job(str(sources[0][0]), args.output)]
    if not args.out_dir:
        parser.error("give -o OUT.bvh (one input) or --out-dir DIR")
    jobs, seen = [], {}
    for src, rel in sources:
        out = Path(args.out_dir) / rel.with_suffix(".bvh")
        if str(out) in seen:
            parser.error(f"{src} and {seen[str(out)]} would both write {out}")
        seen[str(out)] = src
        jobs.append(Job(str(src), str(out)))
    return jobs


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error("--jobs must be at least 1")
    jobs = _plan(args, parser)
    opts = {
        "layout": args.layout,
        "units": args.units,
        "rotation": args.rotation,
        "single_root": args.single_root,
        "scale": args.scale,
        "info": args.info,
        "keep_empty": args.keep_empty,
        "calibration": args.calibration,
        "processing": {
            "rms_max": args.rms_max,
            "head_correct": args.head_correct,
            "occlusal": args.occlusal,
            "max_gap_s": args.max_gap,
            "filter_hz": args.filter,
            "resample_hz": args.resample,
        },
    }

    from tqdm import tqdm

    outcomes: list[Outcome] = []
    bar = tqdm(total=len(jobs), unit="file", disable=len(jobs) <= 1 or args.json, file=sys.stderr)
    if args.jobs > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(max_workers=min(args.jobs, len(jobs))) as pool:
            futures = [pool.submit(_run_job, job, opts) for job in jobs]
            for job, fut in zip(jobs, futures, strict=True):
                outcomes.append(_result(job, fut))
                bar.update()
    else:
        for job in jobs:
            outcomes.append(_run_job(job, opts))
            bar.update()
    bar.close()

    failed = 0
    for out in outcomes:
        for w in out.warnings:
            print(f"{PROG}: warning: {out.source}: {w}", file=sys.stderr)
        if not out.ok:
            failed += 1
            print(f"{PROG}: error: {out.message}", file=sys.stderr)
    if args.info:
        infos = [o.info for o in outcomes if o.ok]
        if args.json:
            print(json.dumps(infos[0] if len(infos) == 1 and len(jobs) == 1 else infos, indent=2))
        else:
            for info in infos:
                _print_info(info)
    elif len(jobs) > 1:
        print(f"{PROG}: {len(jobs) - failed} of {len(jobs)} files converted", file=sys.stderr)
    return 1 if failed else 0


def _print_info(info: dict) -> None:
    print(f"{info['file']}")
    print(f"  format       {info['format']}")
    print(f"  sample rate  {info['sample_rate_hz']:g} Hz, {info['frames']} frames, {info['duration_s']:.3f} s")
    print(f"  units        {info['source_units']} in the file, mm after reading; {info['dimensions']}-D")
    print(f"  orientation  {'yes' if info['has_orientation'] else 'no'}")
    gaps = ", ".join(f"{c} {100 * f:.1f}%" for c, f in info["invalid_fraction"].items())
    print(f"  coils        {len(info['coils'])}: {gaps} invalid")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
