"""Time the Blender rig: building it, and playing it back with ``scene.frame_set``.

Run: ``python benchmarks/bench_rig.py [--tongue 10000] [--jaw 7000] [--frames 2000] [--blend model.blend]``;
``--defaults``: instead, the rigs users get by default (built-in anatomy, collision on) of the built-in
speaker, AG501 0021 and MOCHA fsew0_001, each beside itself without the collision.

(b) build: ``build_rig`` on a 10 s synthetic recording with a 10k-vertex tongue
and 7k-vertex mandible and maxilla (procedural meshes at those sizes, given as
arrays; with ``--blend``, artimate's Tongue/Mandible/Maxilla objects instead).
Target ≤ 1 s.  (c) playback: ``frame_set``
over 2,000 frames of the full rig, target ≥ 400 frames/s, without and with the
tongue–palate collision (on by default: the Geometry Nodes stage of
:mod:`ema_rig.rigging.blender.collision_nodes`), beside the Shrinkwrap stack it replaced
and a bare armature (the rig's bones, keyed, no constraints, deforming a copy
of the tongue: the floor).  The variants play in turn, ``--runs`` times, so the
ratios (frame time over the bare armature's, over the no-collision rig's, in the
same run) share the machine's load: min and median of the runs are printed.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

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


def bare_armature(bpy, rig, n_frames: int):
    """A scene with just the rig's bones (no constraints, keyed rotations) deforming a copy of its tongue.

    The floor of playback: skinning the tongue and stepping the frame, with no hooks, curves or Spline IK.
    """
    scene = bpy.data.scenes.new("bare armature")
    arm = rig.armature.copy()
    arm.data = rig.armature.data.copy()
    arm.animation_data_clear()
    scene.collection.objects.link(arm)
    for pb in arm.pose.bones:
        for con in list(pb.constraints):
            pb.constraints.remove(con)
        pb.rotation_mode = "QUATERNION"
    tongue = rig.tongue.copy()
    for mod in list(tongue.modifiers):
        if mod.type != "ARMATURE":
            tongue.modifiers.remove(mod)
    tongue.modifiers[0].object = arm
    scene.collection.objects.link(tongue)
    from ema_rig.rigging.blender.anim import new_channels, write_fcurves

    bag = new_channels(arm, bpy.data.actions.new("bare armature"))
    frames = np.arange(1, n_frames + 1, dtype=np.float64)
    for k, pb in enumerate(arm.pose.bones):  # keyed as the rig's own curves are (linear, bulk writes)
        angle = 0.2 * np.sin(frames / 7.0 + k)
        quat = np.column_stack([np.cos(angle / 2), np.sin(angle / 2), np.zeros_like(frames), np.zeros_like(frames)])
        write_fcurves(bag, f'pose.bones["{pb.name}"].rotation_quaternion', frames, quat)
    scene.frame_start, scene.frame_end = 1, n_frames
    return scene


def play(scene, n_frames: int) -> float:
    """Seconds for ``frame_set`` over frames 1..n_frames."""
    t0 = time.perf_counter()
    for f in range(1, n_frames + 1):
        scene.frame_set(f)
    return time.perf_counter() - t0


DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
MIN_PLAYED = 2000  # frames played per run of a default rig at least


def default_rigs(bpy, runs: int) -> None:
    """Playback of the rigs users get by default (built-in anatomy, collision on), beside the same rig without it.

    The built-in speaker, and AG501 0021 and MOCHA fsew0_001 when ``../shared/data`` is there; every whole
    scene frame of the recording (again and again up to :data:`MIN_PLAYED` frames), the two states in turn,
    ``runs`` times.
    """
    from ema_rig.ema_bvh import read_recording
    from ema_rig.ema_bvh.synth import synthetic_speaker
    from ema_rig.rigging.blender.collision import find_collision
    from ema_rig.rigging.blender.rig import build_rig
    from ema_rig.rigging.geometry.roles import ROLE_PRESETS
    from ema_rig.rigging.plan.spec import RigSpec

    cases = {"built-in speaker": lambda: (synthetic_speaker(duration_s=20.0)[0], {})}
    if DATA.is_dir():
        cases["AG501 0021"] = lambda: (read_recording(DATA / "ag501/0021.pos"), {"roles": ROLE_PRESETS["ag501-reidy"]})
        cases["MOCHA fsew0_001"] = lambda: (read_recording(DATA / "mocha/fsew0_001_reconstructed_binary.ema",
                                                           layout="mocha"), {})
    print(f"\ndefault rigs (built-in anatomy), every whole frame, {runs} runs of each state in turn:")
    print(f"| {'rig':<18} | {'tongue':>7} | {'played':>6} | {'off: frames/s':>13} | {'on: frames/s':>12} |"
          f" {'on / off (min / median)':>23} |")
    print(f"|{'-' * 20}|{'-' * 9}|{'-' * 8}|{'-' * 15}|{'-' * 14}|{'-' * 25}|")
    for name, make in cases.items():
        bpy.ops.wm.read_homefile(use_empty=True)
        rec, roles = make()
        rig = build_rig(rec, RigSpec.from_recording(rec, **roles))
        scene = bpy.context.scene
        n = int(scene.frame_end)  # play() steps from frame 1, where the recording starts
        laps = -(-MIN_PLAYED // n)  # a short recording is played several times over, so a run is long enough to time
        mod = find_collision(rig)[0]
        secs: dict[bool, list[float]] = {False: [], True: []}
        for _ in range(runs):
            for on in (False, True):
                mod.show_viewport = on
                secs[on].append(sum(play(scene, n) for _ in range(laps)))
        ratio = np.array(secs[True]) / np.array(secs[False])
        played = n * laps
        print(f"| {name:<18} | {len(rig.tongue.data.vertices):>7} | {played:>6} | {played / min(secs[False]):>13.0f} |"
              f" {played / min(secs[True]):>12.0f} | {ratio.min():>10.2f} / {np.median(ratio):>10.2f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tongue", type=int, default=10000, help="procedural tongue vertices")
    ap.add_argument("--jaw", type=int, default=7000, help="procedural mandible/maxilla vertices")
    ap.add_argument("--frames", type=int, default=2000, help="frames to play back")
    ap.add_argument("--blend", help="artimate model.blend: use its meshes instead of procedural ones")
    ap.add_argument("--runs", type=int, default=5, help="playback runs of every variant, in turn")
    ap.add_argument("--defaults", action="store_true",
                    help="only the default rigs (built-in anatomy, collision on and off) of the built-in speaker, "
                         "AG501 and MOCHA")
    args = ap.parse_args()

    import bpy

    if args.defaults:
        default_rigs(bpy, args.runs)
        return

    from ema_rig.ema_bvh.synth import synthetic_speaker
    from ema_rig.rigging.blender.coils import add_recording
    from ema_rig.rigging.blender.collision import add_collision, find_collision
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
        rows.append(times)
    counts = {k: len(getattr(rig, k).data.vertices) for k in ("tongue", "mandible", "maxilla")}
    t0 = time.perf_counter()
    add_collision(rig, method="shrinkwrap")
    add_collision(rig)
    collision_s = time.perf_counter() - t0

    # playback: the variants one after another in each run, so that the ratios share the machine's load
    bare = bare_armature(bpy, rig, args.frames)
    mod_ms: dict[str, list] = {}

    def state(name: str) -> None:
        if name == "shrinkwrap":
            add_collision(rig, method="shrinkwrap")
        elif name in ("collision", "no collision"):
            if rig.tongue.get("ema_collision_method") != "project":
                add_collision(rig)
            for m in find_collision(rig):
                m.show_viewport = name == "collision"

    variants = ["bare armature", "no collision", "collision", "shrinkwrap"]
    secs: dict[str, list[float]] = {v: [] for v in variants}
    for run in range(args.runs):
        for name in variants:
            state(name)
            sc = bare if name == "bare armature" else scene
            secs[name].append(play(sc, args.frames))
            if run == 0 and name != "bare armature":
                ms = []
                for f in range(1, args.frames + 1, 10):
                    scene.frame_set(f)
                    mods = rig.tongue.evaluated_get(bpy.context.evaluated_depsgraph_get()).modifiers
                    ms.append([mods[0].execution_time * 1000,
                               sum(m.execution_time for m in mods[1:] if m.show_viewport) * 1000])
                mod_ms[name] = np.median(ms, axis=0)
    state("collision")

    source = "model.blend" if args.blend else "procedural"
    print(f"meshes ({source}): tongue {counts['tongue']}, mandible {counts['mandible']}, "
          f"maxilla {counts['maxilla']} vertices; {len(rig.armature.data.bones)} bones, {len(rig.curves)} curves")
    print(f"| {'measure':<44} | {'no collision':>12} | {'collision':>12} | {'target':>8} |")
    print(f"|{'-' * 46}|{'-' * 14}|{'-' * 14}|{'-' * 10}|")

    def line(label: str, values: list[str], target: str = "") -> None:
        print(f"| {label:<44} | {values[0]:>12} | {values[1]:>12} | {target:>8} |")

    line("(b) build_rig, first call (s)", [f"{r[0]:.3f}" for r in rows])
    line("(b) build_rig, median of next 3 (s)", [f"{np.median(r[1:]):.3f}" for r in rows], "<= 1")
    line(f"(c) playback, {args.frames} frames (frames/s, best run)",
         [f"{args.frames / min(secs[v]):.0f}" for v in ("no collision", "collision")], ">= 400")
    line("  tongue armature modifier (ms/frame)", [f"{mod_ms[v][0]:.3f}" for v in ("no collision", "collision")])
    line("  collision modifiers (ms/frame)", ["-", f"{mod_ms['collision'][1]:.3f}"])
    print(f"\nadd_collision (Shrinkwrap stack, then the nodes' safe balls and tree): {collision_s:.3f} s")
    print(f"\nplayback, {args.frames} frames, {args.runs} runs of every variant in turn "
          "(frame time / the reference's in the same run: min / median):")
    print(f"| {'variant':<30} | {'frames/s best':>13} | {'/ bare armature':>16} | {'/ no collision':>15} |")
    print(f"|{'-' * 32}|{'-' * 15}|{'-' * 18}|{'-' * 17}|")
    for name in variants:
        a = np.array(secs[name])
        r_bare = a / np.array(secs["bare armature"])
        r_none = a / np.array(secs["no collision"])
        label = {"collision": "collision (nodes, default)", "shrinkwrap": "collision (2 Shrinkwraps, old)"}.get(name, name)
        print(f"| {label:<30} | {args.frames / a.min():>13.0f} | {r_bare.min():>7.2f} / {np.median(r_bare):>6.2f} |"
              f" {r_none.min():>6.2f} / {np.median(r_none):>6.2f} |")
    print("\nmedian modifier times (ms/frame, armature / collision): "
          + ", ".join(f"{k} {v[0]:.3f} / {v[1]:.3f}" for k, v in mod_ms.items()))


if __name__ == "__main__":
    main()
