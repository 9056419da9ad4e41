"""Time the Blender rig: building it, and playing it back with ``scene.frame_set``.

Run: ``python benchmarks/bench_rig.py [--tongue 10000] [--jaw 7000] [--frames 2000] [--blend model.blend]``.

(b) build: ``build_rig`` on a 10 s synthetic recording with a 10k-vertex tongue
and 7k-vertex mandible and maxilla (procedural meshes at those sizes, given as
arrays; with ``--blend``, artimate's Tongue/Mandible/Maxilla objects instead).
Target ≤ 1 s.  (c) playback: ``frame_set`` over 2,000 frames of the full rig
(best of 3 runs; the median time of the tongue's armature modifier beside it).
Target ≥ 400 frames/s.  Both are measured without and with the tongue–palate
collision Shrinkwraps (on by default).
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def _sized(build, target: int, lo: int = 20, hi: int = 1000) -> tuple[np.ndarray, np.ndarray]:
    """The mesh ``build(n_path)`` whose vertex count is closest to ``target`` (bisection on n_path)."""
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if len(build(mid)[0]) < target:
            lo = mid
        else:
            hi = mid
    return min((build(lo), build(hi)), key=lambda m: abs(len(m[0]) - target))


def procedural_meshes(rec, spec, n_tongue: int, n_jaw: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Procedural tongue, mandible and maxilla of about the requested vertex counts (mm)."""
    from ema_rig.rigging.geometry.procedural import procedural_mandible, procedural_maxilla, procedural_tongue
    from ema_rig.rigging.plan.rig_plan import plan_rig

    plan = plan_rig(rec, spec)
    tongue = procedural_tongue(plan.through_mm, target_vertices=n_tongue)
    mandible = _sized(lambda n: procedural_mandible(plan.hinge.center_mm, plan.lower_incisor_mm, n_path=n,
                                                    n_around=24), n_jaw)
    maxilla = _sized(lambda n: procedural_maxilla(plan.upper_incisor_mm, n_path=n, n_around=24), n_jaw)
    return {"tongue": tongue, "mandible": mandible, "maxilla": maxilla}


def blend_meshes(bpy, path: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """artimate's Tongue/Mandible/Maxilla (cm, +x front) as {part: (vertices mm, triangles)}, canonical axes."""
    from ema_rig.rigging.blender.parts import blend_file_meshes

    got = blend_file_meshes(path, ["Tongue", "Mandible", "Maxilla"], scale_mm=10.0, axes="artimate")
    return {name.lower(): mesh for name, mesh in got.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tongue", type=int, default=10000, help="procedural tongue vertices")
    ap.add_argument("--jaw", type=int, default=7000, help="procedural mandible/maxilla vertices")
    ap.add_argument("--frames", type=int, default=2000, help="frames to play back")
    ap.add_argument("--blend", help="artimate model.blend: use its meshes instead of procedural ones")
    args = ap.parse_args()

    import bpy

    from ema_rig.ema_bvh.synth import synthetic_speaker
    from ema_rig.rigging.blender.coils import add_recording
    from ema_rig.rigging.blender.rig import build_rig
    from ema_rig.rigging.plan.spec import RigSpec

    bpy.ops.wm.read_homefile(use_empty=True)
    rec = synthetic_speaker(duration_s=max(10.0, args.frames / 24 + 1))[0]
    coll = add_recording(rec)
    scene = bpy.context.scene
    scene.frame_end = max(scene.frame_end, args.frames)
    rows = []
    for collision in (False, True):
        spec = RigSpec.from_recording(rec, collision=collision)
        meshes = blend_meshes(bpy, args.blend) if args.blend else procedural_meshes(rec, spec, args.tongue, args.jaw)
        times = []
        for _ in range(4):  # the first build also imports trimesh/scipy parts
            t0 = time.perf_counter()
            rig = build_rig(coll, spec, meshes=meshes)
            times.append(time.perf_counter() - t0)
        counts = {k: len(getattr(rig, k).data.vertices) for k in ("tongue", "mandible", "maxilla")}
        best, mod_ms = np.inf, []
        for run in range(3):
            t0 = time.perf_counter()
            for f in range(1, args.frames + 1):
                scene.frame_set(f)
                if run == 0 and f % 10 == 0:
                    dg = bpy.context.evaluated_depsgraph_get()
                    mods = rig.tongue.evaluated_get(dg).modifiers
                    mod_ms.append([mods[0].execution_time * 1000, sum(m.execution_time for m in mods[1:]) * 1000])
            best = min(best, time.perf_counter() - t0)
        rows.append((collision, times, args.frames / best, np.median(mod_ms, axis=0)))

    source = "model.blend" if args.blend else "procedural"
    print(f"meshes ({source}): tongue {counts['tongue']}, mandible {counts['mandible']}, "
          f"maxilla {counts['maxilla']} vertices; {len(rig.armature.data.bones)} bones, {len(rig.curves)} curves")
    print(f"| {'measure':<44} | {'no collision':>12} | {'collision':>12} | {'target':>8} |")
    print(f"|{'-' * 46}|{'-' * 14}|{'-' * 14}|{'-' * 10}|")

    def line(label: str, values: list[str], target: str = "") -> None:
        print(f"| {label:<44} | {values[0]:>12} | {values[1]:>12} | {target:>8} |")

    line("(b) build_rig, first call (s)", [f"{r[1][0]:.3f}" for r in rows])
    line("(b) build_rig, median of next 3 (s)", [f"{np.median(r[1][1:]):.3f}" for r in rows], "<= 1")
    line(f"(c) playback, {args.frames} frames (frames/s)", [f"{r[2]:.0f}" for r in rows], ">= 400")
    line("  tongue armature modifier (ms/frame)", [f"{r[3][0]:.3f}" for r in rows])
    line("  collision Shrinkwraps (ms/frame)", ["-", f"{rows[1][3][1]:.3f}"])


if __name__ == "__main__":
    main()
