"""Format speed on a long recording: EST read, BVH write, BVH read vs bvhio, peak memory.

    python benchmarks/bench_formats.py [--minutes 60] [--bvhio-frames 20000]

Default: a 1-hour, 10-coil, 200 Hz synthetic recording (720,000 frames).
Targets (issue 2): EST binary read >= 500 MB/s, BVH write <= 15 s on a 2-core
machine, read_bvh >= 10x faster than bvhio on the single-root file.  bvhio is
timed on the first ``--bvhio-frames`` frames (on the full hour it needs about
95 s and 2.4 GB), and ours on the same file, so the ratio is like for like.
Prints a table; asserts nothing.
"""

from __future__ import annotations

import argparse
import tempfile
import time
import tracemalloc
from pathlib import Path

from ema_rig.ema_bvh import read_bvh, read_est_track, write_bvh, write_est
from ema_rig.ema_bvh.synth import synthetic_recording


def measure(fn, *args, repeat: int = 1, **kwargs):
    """(result, best seconds, peak traced MB of the first run)."""
    tracemalloc.start()
    t0 = time.perf_counter()
    result = fn(*args, **kwargs)
    best = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()
    for _ in range(repeat - 1):
        t0 = time.perf_counter()
        fn(*args, **kwargs)
        best = min(best, time.perf_counter() - t0)
    return result, best, peak


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--bvhio-frames", type=int, default=20000)
    args = ap.parse_args()

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rec, t, peak = measure(synthetic_recording, duration_s=args.minutes * 60, sample_rate=200.0)
        rows.append(("synthesise", f"{rec.n_frames} frames x {rec.n_coils} coils", t, peak, ""))

        est = tmp / "long.ema"
        _, t, peak = measure(write_est, rec, est)
        mb = est.stat().st_size / 1e6
        rows.append(("write_est (binary)", f"{mb:.0f} MB", t, peak, ""))
        _, t, peak = measure(read_est_track, est, repeat=3)
        rows.append(("read_est_track (binary)", f"{mb:.0f} MB", t, peak, f"{mb / t:.0f} MB/s (target >= 500)"))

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
