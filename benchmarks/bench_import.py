"""Time BVH → Blender: Blender's ``import_anim.bvh`` (ARMATURE) against ``read_bvh`` + ``add_recording``.

Run: ``python benchmarks/bench_import.py [--coils 10] [--frames 20000]``.  Both
paths run in one process on the same file, each on a fresh empty scene; ours
includes parsing the text; ``--repeat`` runs of each, interleaved, min and
median reported, with the ratio run by run.  Target: ours at least 20× faster.  Memory of ours
(``--memory`` skips Blender's importer): the Python-side peak by tracemalloc and
the growth of the peak RSS of a fresh process that only imports (``resource.getrusage``
against its RSS just before; this also counts Blender's own key storage), each against the size of the keyed data (every
keyframe's co and two handles, 3 × 2 float32).  Target: peak <= 4× the keyed
data at 200,000 frames.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from ema_rig.ema_bvh import Recording


def synthetic(n_coils: int, n_frames: int, rate: float = 200.0) -> Recording:
    """A recording of the requested size: the synthetic speaker when it fits, else smooth noise."""
    try:
        from ema_rig.ema_bvh.synth import synthetic_recording

        rec = synthetic_recording(duration_s=n_frames / rate, sample_rate=rate)
        if rec.n_coils >= n_coils and rec.n_frames == n_frames:
            return rec.select(rec.coils[:n_coils])
    except ImportError:
        pass
    rng = np.random.default_rng(0)
    t = np.arange(n_frames) / rate
    phase = rng.uniform(0, 2 * np.pi, (1, n_coils, 3))
    pos = 20 * np.sin(2 * np.pi * 3 * t[:, None, None] + phase)
    axes = np.stack([np.sin(t)[:, None] * np.ones(n_coils), np.zeros((n_frames, n_coils)),
                     np.cos(t)[:, None] * np.ones(n_coils)], axis=-1)
    return Recording(coils=[f"C{i}" for i in range(n_coils)], times=t, positions=pos, orientations=axes,
                     valid=np.ones((n_frames, n_coils), bool), sample_rate=rate, source="synthetic")


def write_bvh_file(rec: Recording, path: Path) -> None:
    from ema_rig.ema_bvh.bvh import write_bvh

    write_bvh(rec, path)


def keyed_bytes(collection) -> int:
    """Bytes of keyed data under ``collection``: per keyframe co, handle_left, handle_right (2 float32 each)."""
    from ema_rig.rigging.blender.anim import object_fcurves

    n = 0
    for ob in collection.objects:
        bag = object_fcurves(ob)
        n += sum(len(fc.keyframe_points) for fc in bag.fcurves) if bag is not None else 0
    return n * 3 * 2 * 4


def keys_only(n_coils: int, frames: np.ndarray, values: np.ndarray) -> None:
    """Only Blender's part of add_recording: one empty, channelbag and 3 + 3 F-curves per coil, keyed from
    ready arrays with the same calls (``new_channels``, ``write_fcurves``); nothing parsed or computed."""
    import bpy

    from ema_rig.rigging.blender.anim import new_channels, write_fcurves

    action = bpy.data.actions.new("keys only")
    for c in range(n_coils):
        ob = bpy.data.objects.new(f"c{c}", None)
        bpy.context.scene.collection.objects.link(ob)
        ob.rotation_mode = "QUATERNION"
        bag = new_channels(ob, action, f"c{c}")
        write_fcurves(bag, "location", frames, values, group=f"c{c}")
        write_fcurves(bag, "rotation_quaternion", frames, values, group=f"c{c}")


def _rss_now() -> int:
    """The process's resident set size now, bytes (Linux ``/proc/self/statm``)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize()


def memory_child(path: Path, n_frames: int) -> None:
    """In a fresh process: the peak RSS of read_bvh + add_recording above the RSS just before it.

    The baseline is the RSS at the start (Blender loaded, empty scene), not a high-water mark, and nothing
    else ran in the process before: the growth of ``ru_maxrss`` is the import's own peak.
    """
    import bpy

    from ema_rig.ema_bvh.bvh import read_bvh
    from ema_rig.rigging.blender.coils import add_recording

    bpy.ops.wm.read_homefile(use_empty=True)
    base = _rss_now()
    high0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    t0 = time.perf_counter()
    coll = add_recording(read_bvh(path), name="bench")
    secs = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    keyed = keyed_bytes(coll)
    after = _rss_now() - base
    exact = "" if peak > high0 else " (not above the start-up high-water mark: an upper bound)"
    print(f"{n_frames} frames, fresh process: read_bvh + add_recording {secs:.2f} s; keyed data "
          f"{keyed / 2**20:.1f} MiB; peak RSS growth {(peak - base) / 2**20:.1f} MiB "
          f"({(peak - base) / keyed:.2f}x; target <= 4x){exact}; RSS after it {after / 2**20:.1f} MiB "
          f"({after / keyed:.2f}x)")


def memory(path: Path, n_frames: int, read_bvh, add_recording) -> None:
    """Peak memory of read_bvh + add_recording against the keyed data's size (printed): Python's peak by
    tracemalloc here, and the process's peak RSS in a fresh process (:func:`memory_child`)."""
    import bpy

    subprocess.run([sys.executable, __file__, "--memory-child", str(path), "--frames", str(n_frames)], check=True)
    bpy.ops.wm.read_homefile(use_empty=True)
    tracemalloc.start()
    t0 = time.perf_counter()
    coll = add_recording(read_bvh(path), name="bench")
    secs = time.perf_counter() - t0
    traced = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    keyed = keyed_bytes(coll)
    print(f"{n_frames} frames: read_bvh + add_recording {secs:.2f} s (under tracemalloc); Python peak "
          f"{traced / 2**20:.1f} MiB ({traced / keyed:.2f}x the keyed data)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--coils", type=int, default=10)
    parser.add_argument("--frames", type=int, default=20000)
    parser.add_argument("--memory", action="store_true", help="only ours, with tracemalloc and RSS")
    parser.add_argument("--memory-child", type=Path, help=argparse.SUPPRESS)  # the fresh process of --memory
    parser.add_argument("--repeat", type=int, default=3, help="runs of each path (min and median reported)")
    args = parser.parse_args()
    if args.memory_child:
        memory_child(args.memory_child, args.frames)
        return

    import bpy

    from ema_rig.ema_bvh.bvh import read_bvh
    from ema_rig.rigging.blender.coils import add_recording

    rec = synthetic(args.coils, args.frames)
    with tempfile.TemporaryDirectory(prefix="ema-bench-") as tmp:
        path = Path(tmp) / "bench.bvh"
        write_bvh_file(rec, path)
        size_mb = path.stat().st_size / 1e6

        if args.memory:
            memory(path, args.frames, read_bvh, add_recording)
            return
        blender, parse, add, ours, floor = [], [], [], [], []
        key_frames = np.arange(1, args.frames + 1, dtype=np.float64)
        key_values = np.zeros((args.frames, 3))
        for _ in range(args.repeat):  # interleaved, so both see the same load of a shared machine
            bpy.ops.wm.read_homefile(use_empty=True)
            t0 = time.perf_counter()
            bpy.ops.import_anim.bvh(filepath=str(path), target="ARMATURE", global_scale=0.001,
                                    use_fps_scale=False, update_scene_fps=False)
            blender.append(time.perf_counter() - t0)

            bpy.ops.wm.read_homefile(use_empty=True)
            t0 = time.perf_counter()
            parsed = read_bvh(path)
            t1 = time.perf_counter()
            add_recording(parsed, name="bench")
            t2 = time.perf_counter()
            bpy.context.scene.frame_set(1 + args.frames // 2)
            del parsed
            parse.append(t1 - t0)
            add.append(t2 - t1)
            ours.append(t2 - t0)

            bpy.ops.wm.read_homefile(use_empty=True)
            t0 = time.perf_counter()
            keys_only(args.coils, key_frames, key_values)
            floor.append(time.perf_counter() - t0)

    def row(label: str, secs: list[float]) -> str:
        return f"{label:44s} {min(secs):8.3f} {statistics.median(secs):8.3f}"

    print(f"BVH: {args.coils} coils x {args.frames} frames, {size_mb:.1f} MB; {args.repeat} runs")
    print(f"{'path':44s} {'min s':>8s} {'median s':>8s}")
    print(row("import_anim.bvh (ARMATURE, use_fps_scale off)", blender))
    print(row("read_bvh (parse)", parse))
    print(row("add_recording (F-curves via foreach_set)", add))
    print(row("read_bvh + add_recording", ours))
    print(row("  Blender's key writes alone (the floor)", floor))
    ratios = [b / o for b, o in zip(blender, ours, strict=True)]
    print(f"ratio import_anim.bvh / ours, run by run: min {min(ratios):.1f}x, median "
          f"{statistics.median(ratios):.1f}x (target >= 20x); of the minima {min(blender) / min(ours):.1f}x; "
          f"vs add_recording alone {min(blender) / min(add):.1f}x; vs Blender's key writes alone (no parsing, no "
          f"arrays computed) median {statistics.median([b / f for b, f in zip(blender, floor, strict=True)]):.1f}x")


if __name__ == "__main__":
    main()
