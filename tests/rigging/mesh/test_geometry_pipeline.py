"""The geometry chain end to end, as a user runs it: dense dental scan + segmented MRI mask + EMA recording
→ ``ema-rig mesh prepare | palate | register-maxilla | from-volume`` → ``ema-rig build`` → ``ema-rig evaluate``.

The synthetic speaker has a known palate, so the scan is its maxilla, subdivided
to scanner density and moved into a scanner frame by a known rigid transform.
"""

from __future__ import annotations

import json

import numpy as np

from ema_rig.ema_bvh import Recording
from ema_rig.ema_bvh.est_write import write_est
from ema_rig.ema_bvh.synth import synthetic_speaker
from ema_rig.rigging.geometry.procedural import procedural_maxilla
from ema_rig.rigging.mesh.prep import load_mesh


def _rot(axis: int, deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    i, j = [k for k in range(3) if k != axis]
    r = np.eye(3)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


def _superellipsoid_mask(shape, spacing, center, radii, power=3.0) -> np.ndarray:
    grid = np.meshgrid(*[np.arange(n) * h for n, h in zip(shape, spacing, strict=True)], indexing="ij")
    return sum(np.abs((g - c) / r) ** power for g, c, r in zip(grid, center, radii, strict=True)) <= 1.0


def test_scan_mri_and_recording_to_an_evaluated_rig(bpy, tmp_path, capsys):
    import trimesh

    from ema_rig.rigging import cli

    rec, truth = synthetic_speaker(duration_s=2.0, head_motion=False)  # head frame = EMA frame, incisor at 0
    write_est(rec, tmp_path / "rec.ema")
    # a palate-trace sweep: one coil drawn along the palate midline, front to back and back again
    arc = np.r_[0, np.cumsum(np.linalg.norm(np.diff(truth.palate, axis=0), axis=1))]
    s = np.linspace(0, arc[-1], 400)
    s = np.r_[s, s[::-1]]
    sweep = np.column_stack([np.interp(s, arc, truth.palate[:, k]) for k in range(3)])
    sweep = sweep[sweep[:, 1] <= 44.0]  # the hard palate, as far back as the scan reaches
    sweep[:, 0] += np.random.default_rng(2).normal(0, 0.3, len(sweep))  # the hand is not quite midsagittal
    n = len(sweep)
    trace = Recording(coils=("PT",), times=np.arange(n) / 200.0, positions=sweep[:, None],
                      orientations=np.tile([0.0, 0.0, 1.0], (n, 1, 1)), valid=np.ones((n, 1), bool),
                      sample_rate=200.0, source="palate trace")
    write_est(trace, tmp_path / "trace.ema")
    # the dental scan: the speaker's maxilla at scanner density, in canonical axes (as `--axes` gives) but
    # tilted 15° in the midsagittal plane and 25 mm away, its midline at x = 4 mm
    v, f = procedural_maxilla(np.zeros(3), truth.palate)
    dense_v, dense_f = trimesh.remesh.subdivide_to_size(v, f, max_edge=1.0)
    rot, shift = _rot(0, 15.0), np.array([4.0, -12.0, 20.0])
    trimesh.Trimesh(dense_v @ rot.T + shift, dense_f, process=False).export(tmp_path / "scan.ply")
    assert len(dense_v) > 20_000
    incisor_scan = rot @ np.zeros(3) + shift  # the incisal point, as picked on the scan
    # the MRI: a tongue-like mask with 3 mm slices, in the scanner's own voxel frame
    mask = _superellipsoid_mask((90, 70, 20), (0.8, 0.8, 3.0), (36.0, 28.0, 30.0), (30.0, 20.0, 14.0))
    np.save(tmp_path / "tongue_mask.npy", mask)

    run = cli.main
    assert run(["mesh", "prepare", str(tmp_path / "scan.ply"), str(tmp_path / "maxilla.ply"),
                "--target-vertices", "4000", "--units", "mm"]) == 0
    assert run(["mesh", "palate", str(tmp_path / "rec.ema"), str(tmp_path / "palate.csv"),
                "--trace", str(tmp_path / "trace.ema")]) == 0
    assert run(["mesh", "register-maxilla", str(tmp_path / "maxilla.ply"), str(tmp_path / "palate.csv"),
                "-o", str(tmp_path / "placed.ply"), "--matrix", str(tmp_path / "m.txt"),
                "--incisor", ",".join(f"{x:.4f}" for x in incisor_scan), "0,0,0"]) == 0
    assert run(["mesh", "from-volume", str(tmp_path / "tongue_mask.npy"), str(tmp_path / "tongue.ply"),
                "--spacing", "0.8,0.8,3"]) == 0
    print(capsys.readouterr().out)

    # the registered maxilla lands where the speaker's maxilla is (the trace has 0.3 mm lateral scatter)
    placed, _ = load_mesh(tmp_path / "placed.ply", units="mm")
    m = np.loadtxt(tmp_path / "m.txt")
    back = (dense_v @ rot.T + shift) @ m[:3, :3].T + m[:3, 3]
    err = np.linalg.norm(back - dense_v, axis=1)
    print(f"\nmaxilla scan → EMA: mean {err.mean():.2f} mm, max {err.max():.2f} mm over {len(dense_v)} vertices")
    assert err.mean() < 0.5 and err.max() < 1.0
    assert 3000 <= len(placed) <= 5000
    tongue, _ = load_mesh(tmp_path / "tongue.ply", units="mm")
    assert len(tongue) > 500
    # without the trace, 2 s of speech give a tongue hull that lies 2.5-6 mm below a flat stretch of the
    # palate: such a fit either lands or says it is suspect
    assert run(["mesh", "palate", str(tmp_path / "rec.ema"), str(tmp_path / "hull.csv")]) == 0
    assert run(["mesh", "register-maxilla", str(tmp_path / "maxilla.ply"), str(tmp_path / "hull.csv"),
                "--matrix", str(tmp_path / "hull.txt"), "--incisor", ",".join(f"{x:.4f}" for x in incisor_scan),
                "0,0,0"]) == 0
    m = np.loadtxt(tmp_path / "hull.txt")
    hull_err = np.linalg.norm((dense_v @ rot.T + shift) @ m[:3, :3].T + m[:3, 3] - dense_v, axis=1).mean()
    assert hull_err < 3.0 or "warning: the fit turned the maxilla" in capsys.readouterr().err

    # the rig takes both meshes as they are; evaluate reports coil following and penetration
    blend = tmp_path / "rig.blend"
    assert run(["build", str(tmp_path / "rec.ema"), "-o", str(blend), "--tongue", str(tmp_path / "tongue.ply"),
                "--tongue-units", "mm", "--maxilla", str(tmp_path / "placed.ply"), "--maxilla-units", "mm", "--maxilla-frame", "recording"]) == 0
    assert run(["evaluate", str(blend), "--json", str(tmp_path / "eval.json"), "--samples", "200"]) == 0
    out = capsys.readouterr().out
    result = json.loads((tmp_path / "eval.json").read_text())
    print(out)
    assert result["mean_r"] >= 0.95
    pen = result["palate_penetration"]
    # the same rig without the collision, for comparison
    assert run(["build", str(tmp_path / "rec.ema"), "-o", str(tmp_path / "free.blend"), "--no-collision",
                "--tongue", str(tmp_path / "tongue.ply"), "--tongue-units", "mm",
                "--maxilla", str(tmp_path / "placed.ply"), "--maxilla-units", "mm", "--maxilla-frame", "recording"]) == 0
    assert run(["evaluate", str(tmp_path / "free.blend"), "--json", str(tmp_path / "free.json"),
                "--samples", "200"]) == 0
    free = json.loads((tmp_path / "free.json").read_text())
    before = free["palate_penetration"]
    print(f"MRI blob tongue in the registered maxilla: without collision {before}, with {pen}")
    assert before["collision"] is False and pen["collision"] is True
    assert before["samples_share"] > 0.3 and before["max_depth_mm"] > 1.0  # the blob tongue is too tall
    assert pen["samples_share"] <= 0.01 and pen["max_depth_mm"] <= 0.5
    assert result["mean_r"] >= free["mean_r"] - 0.01

    from ema_rig.rigging.blender.coils import recording_collections
    from ema_rig.rigging.blender.rig import find_rig

    bpy.ops.wm.open_mainfile(filepath=str(blend))
    rig = find_rig(recording_collections()[0])
    co = np.array([rig.maxilla.matrix_world @ x.co for x in rig.maxilla.data.vertices]) / rig.scale
    np.testing.assert_allclose(co, placed, atol=1e-3)  # the registered maxilla, unchanged
    assert rig.spec.maxilla_frame == "recording" and rig.spec.mandible_frame == "tongue"
    assert len(rig.tongue.data.vertices) >= len(tongue)  # the MRI tongue (subdivided where its edges are long)

