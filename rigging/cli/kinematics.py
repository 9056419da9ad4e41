"""``ema-rig kinematics`` and ``ema-rig landmarks``: per-frame signals and gesture landmarks as tables.

Both take recordings (files, folders searched like ``ema2bvh``, or glob patterns),
need no Blender, and show a progress bar over a corpus.  Everything is checked and
computed before anything is written, and every file is written atomically, so a
failure never leaves a half-written table.  A recording that cannot be read or
measured prints one ``ema-rig: error: …`` line; the others are still done and the
exit status is 1.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path
from typing import Any

from ...ema_bvh.errors import SettingsError
from .args import failure_message

__all__ = ["add_kinematics", "add_landmarks", "load_palate", "parse_window"]


def parse_window(text: str) -> tuple[float, float]:
    """``START,END`` in seconds, END > START."""
    parts = [p for p in re.split(r"[,;\s]+", text.strip()) if p]
    try:
        a, b = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected START,END in seconds, e.g. 1.2,1.6") from None
    if not b > a:
        raise argparse.ArgumentTypeError(f"{text!r}: END must be after START")
    return a, b


def _fractions(count: int):
    def parse(text: str) -> tuple[float, ...]:
        try:
            values = tuple(float(p) for p in text.split(","))
        except ValueError:
            values = ()
        if len(values) != count or not all(0 <= v < 1 for v in values):
            raise argparse.ArgumentTypeError(f"{text!r}: expected {count} comma-separated fractions in [0, 1)")
        return values
    return parse


def load_palate(path: str, coil: str | None = None) -> Any:
    """A :class:`Palate` from a contour CSV, a mesh (its vertices) or a palate-trace recording (``coil``)."""
    from ...ema_bvh.kinematics import Palate

    p = Path(path)
    if not p.is_file():
        raise SettingsError(f"{path}: no such palate file")
    suffix = p.suffix.lower()
    if suffix == ".csv":
        from ..mesh.palate import load_contour

        return Palate(load_contour(p), kind="contour")
    from ..mesh.io import MESH_SUFFIXES, load_mesh

    if suffix in MESH_SUFFIXES:
        vertices, _ = load_mesh(p)
        return Palate.from_mesh_vertices(vertices)
    from ...ema_bvh.readers import read_recording

    trace = read_recording(p)
    return Palate.from_trace(trace, coil or trace.coils[0])


def _inputs(args: argparse.Namespace) -> list[tuple[Path, Path]]:
    from ...ema_bvh.cli import expand_inputs

    found = sorted(expand_inputs(args.inputs), key=lambda pair: str(pair[0]))
    if not found:
        raise SettingsError("no input files found")
    return found


def _check_suffix(path: str | None, suffixes: tuple[str, ...], flag: str) -> None:
    if path is not None and Path(path).suffix.lower() not in [x.lower() for x in suffixes]:
        raise SettingsError(f"{flag} {path}: expected a {' or '.join(suffixes)} file")


def _read(path: Path, args: argparse.Namespace) -> Any:
    from ...ema_bvh.readers import read_recording

    rec = read_recording(path, layout=None if args.layout in (None, "auto") else args.layout, units=args.units)
    rec.meta.setdefault("path", str(path))
    return rec


def _each(found: list[tuple[Path, Path]], work) -> tuple[list[tuple[Path, Path, Any]], int]:
    """``work(src, rel)`` for every input under a progress bar: ([(src, rel, result)], failures).

    With one input its error propagates (one line from :func:`..main`); with
    several, each failure prints one line and the others go on.
    """
    from tqdm import tqdm

    done, failed = [], 0
    for src, rel in tqdm(found, unit="file", disable=len(found) <= 1, file=sys.stderr):
        try:
            done.append((src, rel, work(src, rel)))
        except Exception as exc:
            if len(found) == 1:
                raise
            failed += 1
            _error(failure_message(exc, src))
    return done, failed


def _error(message: str) -> None:
    """One error line (:func:`.args.failure_message`), written around an active progress bar."""
    from tqdm import tqdm

    tqdm.write(str(message), file=sys.stderr)


def _parser(subparsers: argparse._SubParsersAction, name: str, help: str, description: str
            ) -> argparse.ArgumentParser:
    """A subcommand with the options both commands share."""
    p = subparsers.add_parser(name, help=help, description=description)
    p.add_argument("inputs", nargs="+", metavar="REC", help="recordings, folders (searched recursively) or globs")
    p.add_argument("--layout", help="EST channel layout (mngu0, mocha, artk, generic) or a TOML map (default: auto)")
    p.add_argument("--units", choices=("mm", "cm", "m", "0.01mm"), help="unit of the positions in the file")
    p.add_argument("--filter", type=float, default=20.0, metavar="HZ",
                   help="low-pass the positions at HZ before differentiating (default 20; 0 = no filter)")
    p.add_argument("--palate", metavar="FILE", help="palate for COIL.palate: a contour .csv, a mesh "
                   "(.ply/.obj/.stl/.off: its vertices) or a palate-trace recording")
    p.add_argument("--palate-coil", metavar="COIL", help="the tracing coil of a palate-trace recording "
                   "(default: its first coil)")
    return p


# --------------------------------------------------------------------- kinematics
def _kinematics(args: argparse.Namespace) -> int:
    from ...ema_bvh.kinematics import compute_signals, write_signals_csv

    _check_suffix(args.csv, (".csv",), "--csv")
    found = _inputs(args)
    if (args.csv is None) == (args.out_dir is None):
        raise SettingsError("give --csv OUT.csv (one recording) or --out-dir DIR (one CSV per recording)")
    if args.csv is not None and len(found) != 1:
        raise SettingsError(f"--csv names one table but there are {len(found)} recordings: use --out-dir")
    palate = load_palate(args.palate, args.palate_coil) if args.palate else None
    def work(src: Path, rel: Path) -> str:
        out = Path(args.csv) if args.csv else Path(args.out_dir) / rel.with_suffix(".csv")
        rec = _read(src, args)
        signals = compute_signals(rec, args.signals, filter_hz=args.filter or None, palate=palate)
        write_signals_csv(out, rec, signals)
        return f"{out}: {rec.n_frames} rows, {', '.join(s.name for s in signals)}"

    done, failed = _each(found, work)
    if len(found) == 1:
        print(done[0][2])
    if len(found) > 1:
        print(f"{len(found) - failed} of {len(found)} recordings measured into {args.out_dir}", file=sys.stderr)
    return 1 if failed else 0


def add_kinematics(subparsers: argparse._SubParsersAction) -> None:
    """``ema-rig kinematics REC --signals T1.speed,UL-LL --csv OUT.csv``."""
    p = _parser(
        subparsers, "kinematics", "per-frame kinematic signals (speeds, distances, palate distance) as CSV",
        "Compute signals per sample and write them as CSV, one row per sample, units in the header "
        "(mm, mm/s, mm/s^2); invalid samples are empty cells. Signals: COIL (x, y, z), COIL.x|y|z, "
        "COIL.vx|vy|vz, COIL.speed, COIL.speed2d, COIL.ax|ay|az, COIL.accel, COIL.palate, COIL.opening, "
        "A-B (distance), A-B.2d, A-B.v.")
    p.add_argument("--signals", required=True, metavar="LIST", help="comma-separated specs, e.g. T1.speed,UL-LL")
    p.add_argument("--csv", metavar="OUT.csv", help="the table (one recording)")
    p.add_argument("--out-dir", metavar="DIR", help="one table per recording, sub-folders mirrored")
    p.set_defaults(func=_kinematics)


# --------------------------------------------------------------------- landmarks
def _label_file(src: Path, args: argparse.Namespace, n_inputs: int) -> Path:
    from ...ema_bvh.labels import LABEL_SUFFIXES, find_companion

    if args.labels is not None and n_inputs == 1:
        return Path(args.labels)
    found = find_companion(src, LABEL_SUFFIXES)
    if found is None:
        raise SettingsError(f"{src}: no label file (.lab/.TextGrid) found beside it")
    return found


def _measure(src: Path, args: argparse.Namespace, palate: Any, n_inputs: int) -> tuple[Any, list, list]:
    """(recording, [(finder, gestures) per signal]) for one input; raises on bad input."""
    from ...ema_bvh.kinematics import parse_signal, smooth
    from ...ema_bvh.labels import read_labels
    from ...ema_bvh.landmarks import GestureFinder, Thresholds, gestures_for_labels, landmark_signal

    rec = _read(src, args)
    specs = [parse_signal(s, rec.coils) for s in args.signal]  # every spec checked before any work
    labels = None
    if args.window is None:
        labels = read_labels(_label_file(src, args, n_inputs), tier=args.tier)
    th = Thresholds(*args.thresholds, *args.peak_thresholds)
    rec_s = smooth(rec, args.filter or None)
    results = []
    for spec in specs:
        track = landmark_signal(rec_s, spec, palate=palate)
        finder = GestureFinder(track, th, smooth=args.smooth or None,
                               extremum=args.extremum if track.values.shape[1] == 1 else None)
        if labels is None:
            gestures = [finder.find(w) for w in args.window]
        else:
            gestures = gestures_for_labels(finder, labels, match=args.label_match, pad_s=args.pad,
                                           offset_s=args.audio_offset)
        for g in gestures:
            g.source = str(src)
        results.append((finder, gestures))
    return rec, results


def _textgrid_path(args: argparse.Namespace, src: Path, rel: Path, n_inputs: int) -> Path | None:
    if args.textgrid is None:
        return None
    if n_inputs == 1:
        return Path(args.textgrid)
    return Path(args.textgrid) / rel.with_name(rel.stem + ".landmarks.TextGrid")


def _landmarks(args: argparse.Namespace) -> int:
    from ...ema_bvh.landmark_output import plot_gesture, write_landmarks_csv, write_landmarks_textgrid

    _check_suffix(args.csv, (".csv",), "--csv")
    _check_suffix(args.plot, (".png",), "--plot")
    found = _inputs(args)
    n = len(found)
    if args.textgrid is not None and n == 1:
        _check_suffix(args.textgrid, (".TextGrid",), "--textgrid")
    if args.window is None and args.labels is None and n == 1:
        raise SettingsError("give --window START,END or --labels FILE (with several recordings, labels are "
                         "found beside each)")
    if args.labels is not None and n > 1:
        raise SettingsError("--labels names one file: with several recordings the labels are found beside each")
    if args.labels is not None and not Path(args.labels).is_file():
        raise SettingsError(f"{args.labels}: no such label file")
    if args.plot and n > 1:
        raise SettingsError("--plot draws one token of one recording")
    palate = load_palate(args.palate, args.palate_coil) if args.palate else None

    done, failed = _each(found, lambda src, rel: _measure(src, args, palate, n))
    gestures = [g for *_, (_, results) in done for _, gs in results for g in gs]
    plot_args = None
    if args.plot:
        tokens = [(f, g) for *_, (_, results) in done for f, gs in results for g in gs]
        if not tokens:
            raise SettingsError("no token to plot")
        k = args.plot_token - 1
        if not 0 <= k < len(tokens):
            raise SettingsError(f"--plot-token {args.plot_token}: there are {len(tokens)} tokens")
        plot_args = tokens[k]
    # all measured: now write
    if args.csv:
        write_landmarks_csv(args.csv, gestures)
    for src, rel, (rec, results) in done:
        tg = _textgrid_path(args, src, rel, n)
        if tg is not None:
            write_landmarks_textgrid(tg, [g for _, gs in results for g in gs], xmin=float(rec.times[0]),
                                     xmax=float(rec.times[-1]) + 1.0 / rec.sample_rate)
    if plot_args is not None:
        plot_gesture(args.plot, *plot_args)
    ok = sum(g.found for g in gestures)
    written = [p for p in (args.csv, args.textgrid, args.plot) if p]
    print(f"{ok} of {len(gestures)} gestures found in {len(done)} recording(s)"
          + (f": {', '.join(written)}" if written else ""))
    return 1 if failed else 0


def add_landmarks(subparsers: argparse._SubParsersAction) -> None:
    """``ema-rig landmarks REC --signal T1.speed (--window S,E | --labels FILE) --csv OUT.csv``."""
    p = _parser(
        subparsers, "landmarks", "gesture landmarks (MVIEW lp_findgest: GONS … GOFFS) as CSV / TextGrid / plot",
        "Find the seven gesture landmarks of MVIEW's lp_findgest (gesture onset, peak velocity, nucleus "
        "onset, maximum constriction, nucleus offset, second peak velocity, gesture offset) from velocity "
        "thresholds, in a time window or in every matching interval of a label tier. The CSV has one row "
        "per gesture: times in s, positions in mm and speeds in mm/s at each landmark.")
    p.add_argument("--signal", action="append", required=True, metavar="SPEC",
                   help="signal to measure, e.g. T1.speed (tangential), T1.z, UL-LL (lip aperture); repeatable")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--window", type=parse_window, action="append", metavar="START,END",
                       help="time window in seconds (repeatable)")
    where.add_argument("--labels", metavar="FILE",
                       help="label file (.lab/.TextGrid); with a folder of recordings, each one's labels are "
                            "found beside it")
    p.add_argument("--tier", help="TextGrid tier by name (default: the first interval tier)")
    p.add_argument("--label-match", metavar="REGEX", help="only intervals whose label matches (re.search)")
    p.add_argument("--pad", type=float, default=0.1, metavar="S",
                   help="search each label interval padded by S seconds on both sides; the constriction must "
                        "lie inside the interval (default 0.1)")
    p.add_argument("--audio-offset", type=float, default=0.0, metavar="S",
                   help="label (audio) time minus EMA time, s (default 0)")
    p.add_argument("--thresholds", type=_fractions(4), default=(0.2, 0.15, 0.15, 0.2), metavar="G,N,N,G",
                   help="gesture onset, nucleus onset, nucleus offset, gesture offset as fractions of the "
                        "velocity range (default 0.2,0.15,0.15,0.2; MVIEW's dialog: 0.2,0.2,0.2,0.2)")
    p.add_argument("--peak-thresholds", type=_fractions(2), default=(0.2, 0.15), metavar="ON,OFF",
                   help="closing / release peaks must exceed these fractions of the window's peak velocity "
                        "(default 0.2,0.15)")
    p.add_argument("--smooth", type=float, default=0.2, metavar="F",
                   help="Butterworth cutoff (fraction of Nyquist) of the velocity used to find minima "
                        "(default 0.2; 0 = none)")
    p.add_argument("--extremum", choices=("min", "max"),
                   help="one-dimensional signals (others ignore it): the constriction is a minimum (e.g. lip aperture UL-LL closing) "
                        "or a maximum (e.g. T1.z raising) of the signal (default: any velocity minimum)")
    p.add_argument("--csv", metavar="OUT.csv", help="the landmark table")
    p.add_argument("--textgrid", metavar="OUT.TextGrid",
                   help="landmarks as Praat point tiers (with several recordings: a folder)")
    p.add_argument("--plot", metavar="OUT.png", help="position, speed and landmarks of one token (matplotlib)")
    p.add_argument("--plot-token", type=int, default=1, metavar="K", help="which token --plot draws (default 1)")
    p.set_defaults(func=_landmarks)
