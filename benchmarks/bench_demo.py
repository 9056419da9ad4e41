"""Time the README's main job, ``ema-rig demo``, against starting Blender itself, in one run.

Run: ``python benchmarks/bench_demo.py [--duration 3] [--repeat 3]``.

Each repeat runs, as separate processes, ``ema-rig demo -o <tmp> --duration D``
(the whole job: synthetic speaker, rig, evaluation, video, glTF, web page) and
the reference ``python -c "import bpy; bpy.ops.wm.read_homefile(use_empty=True)"``
(the start-up every Blender job pays).  Prints min and median seconds of each and
the ratio demo / start-up, so the figure means the same on a slow or busy machine.
(The test suite checks only that the demo works; it never times it.)
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _seconds(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=3.0, help="seconds of synthetic speech (demo default: 3)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    cli = Path(sys.executable).with_name("ema-rig")
    reference = [sys.executable, "-c", "import bpy; bpy.ops.wm.read_homefile(use_empty=True)"]
    demo, start = [], []
    for _ in range(args.repeat):
        with tempfile.TemporaryDirectory(prefix="ema-demo-") as tmp:
            demo.append(_seconds([str(cli), "demo", "-o", tmp, "--duration", str(args.duration)]))
        start.append(_seconds(reference))
    print(f"| {'process':<44} | {'min s':>7} | {'median s':>8} |")
    print(f"|{'-' * 46}|{'-' * 9}|{'-' * 10}|")
    print(f"| {f'ema-rig demo --duration {args.duration:g}':<44} | {min(demo):>7.2f} | {statistics.median(demo):>8.2f} |")
    print(f"| {'import bpy + empty file (reference)':<44} | {min(start):>7.2f} | {statistics.median(start):>8.2f} |")
    ratios = [d / s for d, s in zip(demo, start, strict=True)]
    print(f"demo / start-up: median {statistics.median(ratios):.1f}x (min {min(ratios):.1f}x, max {max(ratios):.1f}x)")


if __name__ == "__main__":
    main()
