"""Tongue–maxilla collision: penetration before/after, coil following and playback speed per method.

Run: ``python benchmarks/bench_collision.py [--case all|ag501,mocha,synthetic,ag501-artimate-ply,mocha-model-blend,mocha-procedural] [--methods project,nearest]
[--fps]``.  Needs ../shared/data for the real cases.

For each case the rig is built without collision ("before"), measured over
every recording sample (share of samples with any tongue vertex inside the
maxilla, deepest vertex, min per-axis Pearson r of coil vs the coil's nearest
tongue vertex), then each method is added and measured again.  ``--fps``
times ``frame_set`` on the 10k-vertex procedural rig with and without the
collision modifier (best of 3 runs of 2,000 frames; the rig issue asks ≥ 400).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

SYN_DROP_MM = 4.0  # the synthetic speaker's maxilla is lowered this much, so the tongue presses into it
DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"


def coil_following(rig, samples: int = 300) -> float:
    """Min over tongue coils and axes of r(coil, its followed tongue vertex), by the rig evaluation."""
    from ema_rig.rigging.blender.evaluate import evaluate_rig

    coils = evaluate_rig(rig, frames=samples, jaw=False, penetration=False)["coils"]
    return min(r for c in coils.values() for r in c["r"] if r is not None)


def build_case(bpy, case: str, collision: bool = False):
    """(rig, note) for one of the measured cases, with or without collision."""
    from ema_rig.ema_bvh import read_recording
    from ema_rig.ema_bvh.synth import synthetic_speaker
    from ema_rig.rigging.blender.rig import build_rig
    from ema_rig.rigging.geometry.procedural import procedural_maxilla
    from ema_rig.rigging.geometry.roles import ROLE_PRESETS
    from ema_rig.rigging.plan.spec import RigSpec

    bpy.ops.wm.read_homefile(use_empty=True)
    meshes = None
    art = {f"{p}_mesh": str(DATA / "artisynth" / f"badin{q}.obj") for p, q in
           (("tongue", "tongue"), ("maxilla", "maxilla"), ("mandible", "jaw"))}
    art.update({f"{p}_axes": "artisynth" for p in ("tongue", "maxilla", "mandible")})
    if case == "ag501":
        rec = read_recording(DATA / "ag501/0021.pos").time_slice(5.0, 10.0)
        spec = RigSpec.from_recording(rec, roles=ROLE_PRESETS["ag501-reidy"], collision=collision, **art)
    elif case == "mocha":
        rec = read_recording(DATA / "mocha/fsew0_001_reconstructed_binary.ema", layout="mocha")
        spec = RigSpec.from_recording(rec, collision=collision, **art)
    elif case == "ag501-artimate-ply":
        rec = read_recording(DATA / "ag501/0021.pos").time_slice(5.0, 10.0)
        spec = RigSpec.from_recording(rec, roles=ROLE_PRESETS["ag501-reidy"], collision=collision,
                                      tongue_mesh=str(DATA / "artimate/Tongue.ply"), tongue_axes="artimate")
    elif case == "mocha-model-blend":
        from bench_rig import blend_meshes

        rec = read_recording(DATA / "mocha/fsew0_001_reconstructed_binary.ema", layout="mocha")
        spec = RigSpec.from_recording(rec, collision=collision)
        meshes = blend_meshes(bpy, str(DATA / "artimate/model.blend"))
    elif case == "mocha-procedural":
        rec = read_recording(DATA / "mocha/fsew0_001_reconstructed_binary.ema", layout="mocha")
        spec = RigSpec.from_recording(rec, collision=collision)
    elif case == "synthetic":
        rec, truth = synthetic_speaker(duration_s=3.0, head_motion=False)
        spec = RigSpec.from_recording(rec, collision=collision)
        # the head frame is the world frame (no head motion), its origin the upper incisor
        meshes = {"maxilla": procedural_maxilla(np.zeros(3) - [0.0, 0.0, SYN_DROP_MM],
                                                truth.palate - [0.0, 0.0, SYN_DROP_MM])}
    else:
        raise ValueError(case)
    return build_rig(rec, spec, meshes=meshes)


def measure(bpy, rig, frames=None) -> dict:
    from ema_rig.rigging.blender.penetration import measure_penetration

    t0 = time.perf_counter()
    m = measure_penetration(rig, frames)
    m["seconds"] = time.perf_counter() - t0
    m["r"] = coil_following(rig)
    return m


def run_case(bpy, case: str, methods: list[str]) -> None:
    from ema_rig.rigging.blender.collision import COLLISION_GROUP, add_collision

    rig = build_case(bpy, case, collision=False)
    before = measure(bpy, rig)
    n = len(rig.tongue.data.vertices)
    print(f"\n{case}: tongue {n} vertices, maxilla {len(rig.maxilla.data.vertices)} vertices, "
          f"{before['frames'].size} samples, measured in {before['seconds']:.1f} s")
    print(f"| {'method':<10} | {'frames inside':>13} | {'max depth mm':>12} | {'min r':>7} | {'dr':>7} |"
          f" {'group':>11} |")
    print(f"| {'before':<10} | {before['frames_with_penetration_share']:>12.1%} | {before['max_depth_mm']:>12.2f} |"
          f" {before['r']:>7.4f} | {'':>7} | {'':>11} |")
    for method in methods:
        add_collision(rig, method=method)
        after = measure(bpy, rig)
        group = len(rig.tongue.data.vertices) and sum(
            1 for v in rig.tongue.data.vertices if any(g.group == rig.tongue.vertex_groups[COLLISION_GROUP].index
                                                       for g in v.groups))
        print(f"| {method:<10} | {after['frames_with_penetration_share']:>12.1%} | {after['max_depth_mm']:>12.2f} |"
              f" {after['r']:>7.4f} | {after['r'] - before['r']:>+7.4f} | {group:>11} |", flush=True)


def fps(bpy, methods: list[str], n_frames: int = 2000) -> None:
    """Playback speed of the 10k-vertex procedural rig without / with each collision method."""
    from bench_rig import procedural_meshes

    from ema_rig.ema_bvh.synth import synthetic_speaker
    from ema_rig.rigging.blender.collision import add_collision, remove_collision
    from ema_rig.rigging.blender.rig import build_rig
    from ema_rig.rigging.plan.spec import RigSpec

    bpy.ops.wm.read_homefile(use_empty=True)
    rec = synthetic_speaker(duration_s=n_frames / 24 + 1)[0]
    spec = RigSpec.from_recording(rec, collision=False)
    rig = build_rig(rec, spec, meshes=procedural_meshes(rec, spec, 10000, 7000))
    scene = bpy.context.scene

    def play() -> float:
        best = np.inf
        for _ in range(3):
            t0 = time.perf_counter()
            for f in range(1, n_frames + 1):
                scene.frame_set(f)
            best = min(best, time.perf_counter() - t0)
        return n_frames / best

    print(f"\nplayback, {len(rig.tongue.data.vertices)}-vertex tongue, {n_frames} frames (frames/s):")
    print(f"  no collision: {play():.0f}")
    for method in methods:
        add_collision(rig, method=method)
        print(f"  {method}: {play():.0f}")
        remove_collision(rig)
    print(f"  no collision again: {play():.0f}")


def search(bpy, repeats: int = 5) -> None:
    """The exact depth of every tongue vertex, by Blender's BVH tree (what the extension runs) and by scipy.

    The build-time step of the collision (which vertices are near and inside the
    maxilla at the bind pose) and every frame of the penetration measurement
    make this query; inside Blender it runs on ``mathutils.bvhtree`` (a stock
    Blender has no scipy), outside it can use the scipy KD-tree search.
    """
    from ema_rig.rigging.blender.parts import mesh_triangles
    from ema_rig.rigging.blender.penetration import bvh_nearest
    from ema_rig.rigging.mesh.collision import MeshDistance

    print("\nexact depth of every tongue vertex (bind pose), median of", repeats, "runs:")
    print(f"| {'case':<10} | {'points':>7} | {'BVHTree s':>10} | {'scipy s':>10} | {'BVHTree / scipy':>15} | same |")
    for case in ("ag501", "synthetic"):
        rig = build_case(bpy, case, collision=False)
        s = rig.scale
        tv, _ = mesh_triangles(rig.tongue.data)
        m = np.array(rig.maxilla.matrix_world.inverted() @ rig.tongue.matrix_world)
        p = (tv @ m[:3, :3].T + m[:3, 3]) / s
        xv, xf = mesh_triangles(rig.maxilla.data)
        times = {"bvh": [], "scipy": []}
        depth = {}
        for _ in range(repeats):
            for kind in ("bvh", "scipy"):
                md = MeshDistance(xv / s, xf, max_distance_mm=15.0)  # fresh: tree building counts too
                t0 = time.perf_counter()
                depth[kind] = md.depth(p, bvh_nearest(md) if kind == "bvh" else None)
                times[kind].append(time.perf_counter() - t0)
        a, b = np.median(times["bvh"]), np.median(times["scipy"])
        same = np.allclose(depth["bvh"], depth["scipy"], atol=1e-4)
        print(f"| {case:<10} | {len(p):>7} | {a:>10.3f} | {b:>10.3f} | {a / b:>15.2f} | {same} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="all")
    ap.add_argument("--methods", default="project,shrinkwrap,normal,target,nearest")
    ap.add_argument("--fps", action="store_true", help="also time playback")
    ap.add_argument("--search", action="store_true", help="only compare the BVHTree and scipy depth searches")
    args = ap.parse_args()
    import bpy

    if args.search:
        search(bpy)
        return
    methods = args.methods.split(",")
    cases = (["ag501", "mocha", "synthetic", "ag501-artimate-ply", "mocha-model-blend", "mocha-procedural"]
             if args.case == "all" else args.case.split(","))
    for case in cases:
        run_case(bpy, case, methods)
    if args.fps:
        fps(bpy, methods)


if __name__ == "__main__":
    main()
