"""Time the pure mesh geometry: decimating a 1M-vertex scan, meshing an MRI volume, ICP onto a palate contour.

Run: ``python benchmarks/bench_geometry.py [--data /work/shared/data]``.  Prints one
table row per task (time in seconds and the accuracy measured).  The scan is the
ArtiSynth maxilla upsampled to ~1M vertices with 0.02 mm normal noise (a noisy
ellipsoid without the shared data); the volume a tongue-like superellipsoid in
256×256×64 voxels of 0.5×0.5×2 mm; the maxilla ~7,000 vertices.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from ema_rig.rigging.mesh.io import load_mesh, subdivide_to_edge
from ema_rig.rigging.mesh.pointsets import apply_matrix, densify_polyline, rotation_matrix
from ema_rig.rigging.mesh.prep import decimate, prepare_mesh
from ema_rig.rigging.mesh.registration import oral_faces, register_maxilla_to_palate_contour, register_mesh
from ema_rig.rigging.mesh.volume import mesh_from_volume


def _vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    tri = v[f]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    vn = np.zeros_like(v)
    for k in range(3):
        np.add.at(vn, f[:, k], fn)
    return vn / np.maximum(np.linalg.norm(vn, axis=1), 1e-12)[:, None]


def scan_mesh(data: Path | None, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, str]:
    maxilla = None if data is None else data / "artisynth" / "badinmaxilla.obj"
    if maxilla is not None and maxilla.is_file():
        v, f = subdivide_to_edge(*load_mesh(maxilla, axes="artisynth"), 0.2)
        name = "ArtiSynth maxilla, upsampled"
    else:
        import trimesh

        s = trimesh.creation.icosphere(subdivisions=8)
        v, f = np.asarray(s.vertices) * [30.0, 22.5, 20.0], np.asarray(s.faces)
        name = "ellipsoid 60x45x40"
    v = v + _vertex_normals(v, f) * rng.normal(0.0, 0.02, (len(v), 1))
    return v, f, name


def bench_decimation(data: Path | None, rng: np.random.Generator) -> list[tuple[str, str]]:
    t0 = time.perf_counter()
    v, f, name = scan_mesh(data, rng)
    t_make = time.perf_counter() - t0
    target = len(v) // 100
    result = prepare_mesh((v, f), target, hausdorff_samples=len(v))
    r = result.report
    return [(f"decimate {name} {len(v):,} → {r['vertices']:,} v (target {target:,}, 1 %)",
             f"{r['time_prepare_s']:.1f} s (clean {r['time_clean_s']:.1f}, decimate {r['time_decimate_s']:.1f}); Hausdorff max {r['hausdorff_max_mm']:.3f} mm, "
             f"mean {r['hausdorff_mean_mm']:.4f} mm (measuring {r['time_s'] - r['time_prepare_s']:.1f} s; "
             f"building the scan {t_make:.1f} s)")]


def bench_volume() -> list[tuple[str, str]]:
    spacing = (0.5, 0.5, 2.0)
    axes = [(np.arange(n) - n / 2) * s for n, s in zip((256, 256, 64), spacing, strict=True)]
    x, y, z = np.meshgrid(*axes, indexing="ij")
    semi = np.array([24.0, 30.0, 18.0])
    mask = (np.abs(x / semi[0]) ** 3 + np.abs(y / semi[1]) ** 3 + np.abs(z / semi[2]) ** 3) <= 1
    rows = []
    for edge in (2.0, 1.0):
        t0 = time.perf_counter()
        result = mesh_from_volume(mask, spacing, target_edge_mm=edge)
        t = time.perf_counter() - t0
        r = result.report
        rows.append((f"isosurface + remesh 256x256x64 (0.5x0.5x2 mm), edge {edge:g} mm",
                     f"{t:.2f} s (extract {r['time_extract_s']:.2f} s); {r['vertices']:,} v, watertight "
                     f"{r['watertight']}, min angle {r['min_angle_deg']:.1f}°, aspect max {r['aspect_max']:.2f}"))
    return rows


def bench_icp(data: Path | None, rng: np.random.Generator) -> list[tuple[str, str]]:
    maxilla = None if data is None else data / "artisynth" / "badinmaxilla.obj"
    if maxilla is None or not maxilla.is_file():
        return [("ICP maxilla → contour", "skipped (no shared data)")]
    import trimesh

    v0, f0 = load_mesh(maxilla, axes="artisynth")
    v, f = decimate(*subdivide_to_edge(v0, f0, 1.5), 7000)
    segs = trimesh.intersections.mesh_plane(trimesh.Trimesh(v, oral_faces(v, f, 0.3), process=False),
                                            [1, 0, 0], [0, 0, 0])
    section = np.vstack([densify_polyline(s, 0.5) for s in segs])
    section = section[np.argsort(section[:, 1])][::2]
    truth = np.eye(4)
    truth[:3, :3] = rotation_matrix([np.radians(20.0), 0.0, 0.0])
    truth[:3, 3] = [2.0, 14.0, -14.0]
    contour = apply_matrix(truth, section)
    contour[:, 1:] += rng.normal(0.0, 0.5, (len(contour), 2))
    t0 = time.perf_counter()
    reg = register_maxilla_to_palate_contour((v, f), contour, midline_x=0.0)
    t = time.perf_counter() - t0
    disp = np.sqrt(np.mean(np.sum((reg.apply(v) - apply_matrix(truth, v)) ** 2, axis=1)))
    rows = [(f"ICP maxilla ({len(v):,} v) → palate contour ({len(contour)} pts, 0.5 mm noise, 20°/20 mm)",
             f"{t:.2f} s; residual {reg.rms_mm:.3f} mm, vertex RMS error {disp:.3f} mm, {reg.iterations} it")]
    moved = apply_matrix(truth, v)
    t0 = time.perf_counter()
    reg = register_mesh((v, f), (moved, f))
    t = time.perf_counter() - t0
    err = np.abs(reg.apply(v) - moved).max()
    rows.append((f"ICP maxilla → maxilla ({len(v):,} v, 6 DOF, global start)",
                 f"{t:.2f} s; residual {reg.rms_mm:.4f} mm, max vertex error {err:.4f} mm"))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("/work/shared/data"), help="shared test data folder")
    args = parser.parse_args()
    data = args.data if args.data.is_dir() else None
    rng = np.random.default_rng(0)
    rows = [*bench_decimation(data, rng), *bench_volume(), *bench_icp(data, rng)]
    width = max(len(name) for name, _ in rows)
    print(f"{'task':<{width}}  result")
    print("-" * (width + 60))
    for name, result in rows:
        print(f"{name:<{width}}  {result}")


if __name__ == "__main__":
    main()
