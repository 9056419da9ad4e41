"""Format speed on a long recording: reading every format beside np.fromfile, BVH write, BVH read vs bvhio.

    python benchmarks/bench_formats.py [--minutes 60] [--text-minutes 5] [--bvhio-frames 20000] [--rounds 5]

Default: a 1-hour, 10-coil, 200 Hz synthetic recording (720,000 frames).
Targets (issue 2): EST binary read >= 500 MB/s, BVH write <= 15 s on a 2-core
machine, read_bvh >= 10x faster than bvhio on the single-root file.  bvhio is
timed on the first ``--bvhio-frames`` frames (on the full hour it needs about
95 s and 2.4 GB), and ours on the same file, so the ratio is like for like.
Reading (issue 16): MB/s of ``read_recording`` for EST, Carstens .pos, Carstens
text and NDI .tsv (text formats: the first ``--text-minutes``), each beside
``np.fromfile`` of the same bytes and, for EST, ``read_est_track`` (target:
read_recording within 1.5x of it): ``--rounds`` rounds in which the calls take
turns, the fastest round and the median (ratios: of the fastest rounds, and the
median of the per-round ratios).  Synthesis is given against filling an array
of the same shape with np.random.  Every ratio is measured in the same run.
Prints a table; asserts nothing.
"""

from __future__ import annotations

import argparse
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from ema_rig.ema_bvh import read_bvh, read_est_track, read_recording, write_bvh, write_est, write_pos
from ema_rig.ema_bvh.carstens_write import recording_to_raw
from ema_rig.ema_bvh.synth import synthetic_recording


def measure(fn, *args, repeat: int = 1, **kwargs):
    """(result, best seconds of ``repeat`` runs, peak traced MB of one more run under tracemalloc).

    The times are taken without tracemalloc, which about doubles the time of array-heavy code.
    """
    tracemalloc.start()
    result = fn(*args, **kwargs)
    peak = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn(*args, **kwargs)
        best = min(best, time.perf_counter() - t0)
    return result, best, peak


def write_text_table(rec, path: Path) -> None:
    """A Carstens text table (header row, 7 tab-separated columns per channel, 2 decimals)."""
    raw = recording_to_raw(rec).reshape(rec.n_frames, -1)
    names = [f"Ch{c + 1}_{f}" for c in range(rec.n_coils) for f in ("X", "Y", "Z", "phi", "theta", "RMS", "Extra")]
    np.savetxt(path, np.nan_to_num(raw), fmt="%.2f", delimiter="\t", header="\t".join(names), comments="")


def write_ndi(rec, path: Path) -> None:
    """An NDI Wave-style TSV (9 columns per sensor; quaternion 1 0 0 0, empty fields for invalid samples)."""
    header = ["AudioTime[s]", "MeasId", "WavId"]
    for k in range(rec.n_coils):
        header += [f"Sensor {k + 1} Id", f"Sensor {k + 1} Status", "X[mm]", "Y[mm]", "Z[mm]", "Q0", "Qx", "Qy", "Qz"]
    cols = [rec.times, np.arange(rec.n_frames) + 1.0, rec.times * 22050]
    for c in range(rec.n_coils):
        cols += [np.full(rec.n_frames, float(c)), np.full(rec.n_frames, 55.0), *rec.positions[:, c].T,
                 np.ones(rec.n_frames), *np.zeros((3, rec.n_frames))]
    np.savetxt(path, np.stack(cols, axis=1), fmt="%.6f", delimiter="\t", header="\t".join(header), comments="")


def alternated(fns: dict, rounds: int) -> dict[str, np.ndarray]:
    """Seconds of each call per round, the calls taking turns within every round (so that a busy machine
    slows them alike and their ratios hold)."""
    seconds = {name: [] for name in fns}
    for _ in range(rounds):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            seconds[name].append(time.perf_counter() - t0)
    return {name: np.array(s) for name, s in seconds.items()}


def ratio_note(mine: np.ndarray, ref: np.ndarray) -> str:
    """``mine / ref`` as the ratio of the fastest rounds and the median of the per-round ratios."""
    return f"{mine.min() / ref.min():.2f}x (median {np.median(mine / ref):.2f}x)"


def _est_floor(path: Path, shape: tuple[int, ...]) -> None:
    """What any EST read into a Recording does at least: read_est_track, then write two float64 arrays of
    ``shape`` (positions and axes; no scaling, normalising or checking)."""
    read_est_track(path)
    for _ in range(2):
        np.empty(shape).fill(1.0)


def reading_rows(rec, text_rec, tmp: Path, est: Path, rounds: int) -> tuple[list[tuple], dict[str, np.ndarray]]:
    """read_recording MB/s per format beside np.fromfile (and read_est_track for EST), min and median of
    ``rounds`` alternated rounds; and the EST file's seconds per call and round."""
    rows = []
    files = [("EST binary", est)]
    pos = tmp / "long.pos"
    write_pos(rec, pos, version="ag50x")
    files.append(("Carstens AG50x .pos", pos))
    txt = tmp / "long.txt"
    write_text_table(text_rec, txt)
    files.append(("Carstens text", txt))
    tsv = tmp / "long.tsv"
    write_ndi(text_rec, tsv)
    files.append(("NDI .tsv", tsv))
    for name, path in files:
        mb = path.stat().st_size / 1e6
        _, _, peak = measure(read_recording, path, repeat=0)
        fns = {"read_recording": lambda p=path: read_recording(p),
               "np.fromfile": lambda p=path: np.fromfile(p, dtype=np.uint8)}
        if path == est:
            fns["read_est_track"] = lambda p=path: read_est_track(p)
            fns["floor"] = lambda p=path, shape=rec.positions.shape: _est_floor(p, shape)
        s = alternated(fns, rounds)
        mine = s["read_recording"]
        note = (f"{mb / mine.min():.0f} MB/s (median {mb / np.median(mine):.0f}); np.fromfile "
                f"{mb / s['np.fromfile'].min():.0f} MB/s: {ratio_note(mine, s['np.fromfile'])}")
        if path == est:
            note += (f"; read_est_track {mb / s['read_est_track'].min():.0f} MB/s: read_recording "
                     f"{ratio_note(mine, s['read_est_track'])} (target <= 1.5x); the floor (read_est_track, then "
                     f"allocating and writing the positions and axes as float64): "
                     f"{ratio_note(s['floor'], s['read_est_track'])}")
        rows.append((f"read_recording {name}", f"{mb:.0f} MB", mine.min(), peak, note))
        if path == est:
            est_seconds = s
    return rows, est_seconds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--text-minutes", type=float, default=5.0)
    ap.add_argument("--bvhio-frames", type=int, default=20000)
    ap.add_argument("--rounds", type=int, default=5, help="alternated rounds of the reading comparison")
    args = ap.parse_args()

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rec, t, peak = measure(synthetic_recording, duration_s=args.minutes * 60, sample_rate=200.0)
        _, t_rand, _ = measure(np.random.default_rng(0).standard_normal, rec.positions.shape)
        rows.append(("synthesise", f"{rec.n_frames} frames x {rec.n_coils} coils", t, peak,
                     f"{t / t_rand:.0f}x np.random filling the positions' shape"))

        est = tmp / "long.ema"
        _, t, peak = measure(write_est, rec, est)
        mb = est.stat().st_size / 1e6
        rows.append(("write_est (binary)", f"{mb:.0f} MB", t, peak, ""))
        _, _, peak = measure(read_est_track, est, repeat=0)
        text_rec = rec.frames(slice(0, int(args.text_minutes * 60 * rec.sample_rate)))
        reading, s = reading_rows(rec, text_rec, tmp, est, args.rounds)
        t, ref = s["read_est_track"].min(), s["np.fromfile"].min()  # the alternated rounds' times, as below
        rows.append(("read_est_track (binary)", f"{mb:.0f} MB", t, peak,
                     f"{mb / t:.0f} MB/s (target >= 500); np.fromfile {mb / ref:.0f} MB/s ({t / ref:.1f}x)"))
        rows += reading

        multi = tmp / "long.bvh"
        _, t, peak = measure(write_bvh, rec, multi)
        rows.append(("write_bvh multi-root", f"{multi.stat().st_size / 1e6:.0f} MB", t, peak, "target <= 15 s"))
        single = tmp / "long_single.bvh"
        _, t, peak = measure(write_bvh, rec, single, single_root=True)
        rows.append(("write_bvh single-root", f"{single.stat().st_size / 1e6:.0f} MB", t, peak, ""))
        _, t, peak = measure(read_bvh, single)
        rows.append(("read_bvh single-root", f"{rec.n_frames} frames", t, peak, ""))

        short = rec.frames(slice(0, args.bvhio_frames))
        short_path = tmp / "short_single.bvh"
        write_bvh(short, short_path, single_root=True)
        _, ours, peak = measure(read_bvh, short_path, repeat=3)
        rows.append(("read_bvh single-root", f"{short.n_frames} frames", ours, peak, ""))
        try:
            import bvhio
        except ImportError:
            rows.append(("bvhio.readAsBvh", "not installed", float("nan"), float("nan"), ""))
        else:
            t0 = time.perf_counter()
            bvhio.readAsBvh(str(short_path))
            theirs = time.perf_counter() - t0
            rows.append(("bvhio.readAsBvh single-root", f"{short.n_frames} frames", theirs, float("nan"),
                         f"read_bvh is {theirs / ours:.1f}x faster (target >= 10x)"))

    print(f"\n{'step':30s} {'size':>24s} {'seconds':>9s} {'peak MB':>9s}  note")
    for name, size, secs, peak, note in rows:
        print(f"{name:30s} {size:>24s} {secs:9.2f} {peak:9.0f}  {note}")


if __name__ == "__main__":
    main()
