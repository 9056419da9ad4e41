"""The geometry chain end to end, as a user runs it: dense dental scan + segmented MRI mask + EMA recording
→ ``ema-rig mesh prepare | palate | register-maxilla | from-volume`` → ``ema-rig build`` → ``ema-rig evaluate``.

The synthetic speaker has a known palate, so the scan is its maxilla, subdivided
to scanner density and moved into a scanner frame by a known rigid transform.
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from ema_rig.ema_bvh import Recording
from ema_rig.ema_bvh.est_write import write_est
from ema_rig.ema_bvh.synth import synthetic_speaker
from ema_rig.rigging import cli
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


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """What a user brings: a recording, a palate trace, a dense dental scan in its scanner frame, an MRI mask."""
    try:  # bpy before trimesh: trimesh may load an older Embree library, after which bpy cannot load its own
        import bpy  # noqa: F401
    except ImportError:
        pass
    import trimesh

    d = tmp_path_factory.mktemp("pipeline")
    rec, truth = synthetic_speaker(duration_s=2.0, head_motion=False)  # head frame = EMA frame, incisor at 0
    write_est(rec, d / "rec.ema")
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
    write_est(trace, d / "trace.ema")
    # the dental scan: the speaker's maxilla at scanner density, in canonical axes (as `--axes` gives) but
    # tilted 15° in the midsagittal plane and 25 mm away, its midline at x = 4 mm
    v, f = procedural_maxilla(np.zeros(3), truth.palate)
    dense_v, dense_f = trimesh.remesh.subdivide_to_size(v, f, max_edge=1.0)
    rot, shift = _rot(0, 15.0), np.array([4.0, -12.0, 20.0])
    trimesh.Trimesh(dense_v @ rot.T + shift, dense_f, process=False).export(d / "scan.ply")
    # the MRI: a tongue-like mask with 3 mm slices, in the scanner's own voxel frame
    mask = _superellipsoid_mask((90, 70, 20), (0.8, 0.8, 3.0), (36.0, 28.0, 30.0), (30.0, 20.0, 14.0))
    np.save(d / "tongue_mask.npy", mask)
    incisor = ",".join(f"{x:.4f}" for x in rot @ np.zeros(3) + shift)  # the incisal point, picked on the scan
    return SimpleNamespace(dir=d, dense_v=dense_v, scan_to_speaker=(rot, shift), incisor=incisor)


@pytest.fixture(scope="module")
def meshes(inputs):
    """``ema-rig mesh prepare | palate | register-maxilla | from-volume`` on the inputs."""
    d = inputs.dir
    assert cli.main(["mesh", "prepare", str(d / "scan.ply"), str(d / "maxilla.ply"),
                     "--target-vertices", "4000", "--units", "mm"]) == 0
    assert cli.main(["mesh", "palate", str(d / "rec.ema"), str(d / "palate.csv"), "--trace", str(d / "trace.ema")]) == 0
    assert cli.main(["mesh", "register-maxilla", str(d / "maxilla.ply"), str(d / "palate.csv"),
                     "-o", str(d / "placed.ply"), "--matrix", str(d / "m.txt"), "--incisor", inputs.incisor,
                     "0,0,0"]) == 0
    assert cli.main(["mesh", "from-volume", str(d / "tongue_mask.npy"), str(d / "tongue.ply"),
                     "--spacing", "0.8,0.8,3"]) == 0
    return inputs


def _scan_error(inputs, matrix_file: Path) -> np.ndarray:
    """Distance (mm) of every scan vertex, moved by the fitted matrix, from where the speaker's maxilla is."""
    rot, shift = inputs.scan_to_speaker
    m = np.loadtxt(matrix_file)
    return np.linalg.norm((inputs.dense_v @ rot.T + shift) @ m[:3, :3].T + m[:3, 3] - inputs.dense_v, axis=1)


def test_the_scan_is_decimated_and_registered_onto_the_palate(meshes):
    """The registered maxilla lands where the speaker's maxilla is (the trace has 0.3 mm lateral scatter)."""
    assert len(meshes.dense_v) > 20_000
    placed, _ = load_mesh(meshes.dir / "placed.ply", units="mm")
    err = _scan_error(meshes, meshes.dir / "m.txt")
    print(f"\nmaxilla scan → EMA: mean {err.mean():.2f} mm, max {err.max():.2f} mm over {len(meshes.dense_v)} vertices")
    assert err.mean() < 0.5 and err.max() < 1.0
    assert 3000 <= len(placed) <= 5000


def test_the_mri_mask_becomes_a_tongue_mesh(meshes):
    tongue, _ = load_mesh(meshes.dir / "tongue.ply", units="mm")
    assert len(tongue) > 500


def test_a_fit_to_the_tongue_hull_lands_or_says_it_is_suspect(meshes, capsys):
    """Without the trace, 2 s of speech give a tongue hull 2.5–6 mm below a flat stretch of the palate."""
    d = meshes.dir
    assert cli.main(["mesh", "palate", str(d / "rec.ema"), str(d / "hull.csv")]) == 0
    assert cli.main(["mesh", "register-maxilla", str(d / "maxilla.ply"), str(d / "hull.csv"),
                     "--matrix", str(d / "hull.txt"), "--incisor", meshes.incisor, "0,0,0"]) == 0
    hull_err = _scan_error(meshes, d / "hull.txt").mean()
    assert hull_err < 3.0 or "warning: the fit turned the maxilla" in capsys.readouterr().err


def _build_and_evaluate(d: Path, name: str, *flags: str) -> dict:
    args = ["build", str(d / "rec.ema"), "-o", str(d / f"{name}.blend"), "--tongue", str(d / "tongue.ply"),
            "--tongue-units", "mm", "--maxilla", str(d / "placed.ply"), "--maxilla-units", "mm",
            "--maxilla-frame", "recording", *flags]
    assert cli.main(args) == 0
    assert cli.main(["evaluate", str(d / f"{name}.blend"), "--json", str(d / f"{name}.json"), "--samples", "200"]) == 0
    return json.loads((d / f"{name}.json").read_text())


@pytest.fixture(scope="module")
def evaluated(meshes):
    """The rig built on both meshes, with and without the collision, each evaluated (``ema-rig evaluate``)."""
    pytest.importorskip("bpy")
    return meshes, _build_and_evaluate(meshes.dir, "rig"), _build_and_evaluate(meshes.dir, "free", "--no-collision")


def test_the_rig_follows_the_coils_and_keeps_the_tongue_out_of_the_maxilla(evaluated):
    _, result, free = evaluated
    pen, before = result["palate_penetration"], free["palate_penetration"]
    print(f"MRI blob tongue in the registered maxilla: without collision {before}, with {pen}")
    assert result["mean_r"] >= 0.95
    assert before["collision"] is False and pen["collision"] is True
    assert before["samples_share"] > 0.3 and before["max_depth_mm"] > 1.0  # the blob tongue is too tall
    assert pen["samples_share"] <= 0.01 and pen["max_depth_mm"] <= 0.5
    assert result["mean_r"] >= free["mean_r"] - 0.01


def test_the_saved_rig_keeps_the_registered_maxilla_and_the_mri_tongue(bpy, evaluated):
    from ema_rig.rigging.blender.coils import recording_collections
    from ema_rig.rigging.blender.rig import find_rig

    d = evaluated[0].dir
    placed, _ = load_mesh(d / "placed.ply", units="mm")
    tongue, _ = load_mesh(d / "tongue.ply", units="mm")
    bpy.ops.wm.open_mainfile(filepath=str(d / "rig.blend"))
    rig = find_rig(recording_collections()[0])
    co = np.array([rig.maxilla.matrix_world @ x.co for x in rig.maxilla.data.vertices]) / rig.scale
    np.testing.assert_allclose(co, placed, atol=1e-3)  # the registered maxilla, unchanged
    assert rig.spec.maxilla_frame == "recording" and rig.spec.mandible_frame == "tongue"
    assert len(rig.tongue.data.vertices) >= len(tongue)  # the MRI tongue (subdivided where its edges are long)
