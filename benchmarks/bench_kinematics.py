"""Speed and gesture landmarks over long recordings, against a plain ``np.gradient`` of the same data.

    python benchmarks/bench_kinematics.py [--hours 1] [--rate 200] [--window 0.5]

Workload: the synthetic speaker (10 coils), ``--hours`` at ``--rate`` Hz (1 h at
200 Hz = 720,000 frames).  Measured in the same run, best of 3 (wall time, and the
process CPU time, which other jobs on a shared machine do not inflate):

* ``np.gradient``: ``np.gradient(positions, times, axis=0)`` of all coils — the
  reference every other figure is divided by;
* ``speed``: :func:`ema_rig.ema_bvh.kinematics.speed` of all coils (central
  differences within valid runs, then the norm);
* ``speed, 20 Hz low-pass``: ``compute_signals`` of every coil's ``.speed`` with the
  default zero-phase Butterworth on the positions first;
* ``landmarks``: a :class:`GestureFinder` per coil speed (velocity, smoothed
  velocity, minima) and :meth:`GestureFinder.find` in consecutive ``--window`` s
  windows over the whole recording, for all 10 coils.

Prints a table; asserts nothing.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from ema_rig.ema_bvh.kinematics import compute_signals, smooth, speed
from ema_rig.ema_bvh.landmarks import GestureFinder, landmark_signal
from ema_rig.ema_bvh.synth import synthetic_recording


def best_of(fn, runs: int = 3):
    wall = cpu = np.inf
    out = None
    for _ in range(runs):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        wall, cpu = min(wall, time.perf_counter() - t0), min(cpu, time.process_time() - c0)
    return wall, cpu, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--rate", type=float, default=200.0)
    ap.add_argument("--window", type=float, default=0.5, help="landmark window length, s")
    args = ap.parse_args()

    t0 = time.perf_counter()
    rec = synthetic_recording(duration_s=args.hours * 3600.0, sample_rate=args.rate)
    print(f"workload: {rec.n_coils} coils x {rec.n_frames} frames ({args.hours:g} h at {args.rate:g} Hz), "
          f"made in {time.perf_counter() - t0:.1f} s")

    rows = []
    ref_wall, ref_cpu, _ = best_of(lambda: np.gradient(rec.positions, rec.times, axis=0))
    rows.append(("np.gradient (reference)", ref_wall, ref_cpu, ""))
    wall, cpu, _ = best_of(lambda: speed(rec))
    rows.append(("speed (central differences in valid runs)", wall, cpu, ""))
    specs = [f"{c}.speed" for c in rec.coils]
    wall, cpu, _ = best_of(lambda: compute_signals(rec, specs, filter_hz=20.0))
    rows.append(("speed, 20 Hz low-pass first", wall, cpu, ""))

    windows = [(a, a + args.window) for a in np.arange(rec.times[0], rec.times[-1] - args.window, args.window)]
    smoothed = smooth(rec, 20.0)

    def landmarks():
        found = 0
        for c in rec.coils:
            finder = GestureFinder(landmark_signal(smoothed, f"{c}.speed"))
            found += sum(finder.find(w).found for w in windows)
        return found

    wall, cpu, found = best_of(landmarks, runs=1)
    n = len(windows) * rec.n_coils
    rows.append((f"landmarks: {n} windows of {args.window:g} s", wall, cpu,
                 f"{found} gestures found, {1e6 * wall / n:.0f} us/window"))

    print(f"{'step':<44} {'wall s':>8} {'cpu s':>8} {'x np.gradient':>14}  note")
    for name, wall, cpu, note in rows:
        print(f"{name:<44} {wall:8.3f} {cpu:8.3f} {wall / ref_wall:14.2f}  {note}")


if __name__ == "__main__":
    main()
