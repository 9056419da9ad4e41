"""Mesh preparation: cleaning, decimation to a vertex budget, Hausdorff report, saving, CLI."""

from __future__ import annotations

import argparse

import numpy as np
import pytest
import trimesh

from ema_rig.ema_bvh.errors import EmaFormatError
from ema_rig.rigging.cli.mesh import add_mesh
from ema_rig.rigging.mesh.io import load_mesh
from ema_rig.rigging.mesh.prep import clean_mesh, decimate, hausdorff, prepare_mesh, save_mesh


def _sphere(radius=20.0, subdivisions=4, centre=(0.0, 0.0, 0.0)):
    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(s.vertices) + centre, np.asarray(s.faces)


@pytest.mark.parametrize(("name", "target", "max_error_mm"), [("badinmaxilla.obj", 1000, 0.6),
                                                             ("badinjaw.obj", 500, 1.5)])
def test_artisynth_decimated_to_budget(shared_data, name, target, max_error_mm):
    src = shared_data / "artisynth" / name
    result = prepare_mesh(src, target, axes="artisynth", hausdorff_samples=50_000)
    rep = result.report
    v0, f0 = load_mesh(src, axes="artisynth")
    assert rep["input_vertices"] == len(v0) and rep["input_faces"] == len(f0)
    assert abs(len(result.vertices) - target) <= 0.03 * target
    assert rep["vertices"] == len(result.vertices) and rep["faces"] == len(result.faces)
    assert rep["watertight"] == rep["watertight_input"]  # the closed jaw stays closed, the open maxilla open
    assert 0 < rep["hausdorff_mean_mm"] < rep["hausdorff_max_mm"] < max_error_mm
    assert rep["hausdorff_max_mm"] == max(rep["hausdorff_input_to_output_max_mm"],
                                          rep["hausdorff_output_to_input_max_mm"])
    # canonical mm kept: same bounding box within the reported error
    np.testing.assert_allclose(result.vertices.min(axis=0), v0.min(axis=0), atol=max_error_mm)
    assert rep["time_s"] > 0


def test_artimate_triangle_soup(shared_data):
    result = prepare_mesh(shared_data / "artimate" / "Tongue.ply", 400, axes="artimate", hausdorff_samples=20_000)
    assert result.report["input_vertices"] == 915  # 5,478 soup corners merged on load
    assert abs(result.report["vertices"] - 400) <= 12 and result.report["watertight"]
    assert trimesh.Trimesh(result.vertices, result.faces, process=False).is_winding_consistent


def test_cleaning_drops_specks_duplicates_and_degenerates():
    v, f = _sphere()
    speck_v, speck_f = _sphere(radius=0.5, subdivisions=1, centre=(60.0, 0.0, 0.0))
    vertices = np.vstack([v, speck_v, v[:5], [[99.0, 99.0, 99.0]]])  # duplicates and an unused vertex
    faces = np.vstack([f, speck_f + len(v), [[0, 0, 1]], f[:3] + 0])  # a degenerate and repeated faces
    faces[:10] = np.where(faces[:10] < 5, faces[:10] + len(v) + len(speck_v), faces[:10])  # use the copies
    cv, cf, info = clean_mesh(vertices, faces)
    assert info == {"parts": 2, "parts_removed": 1, "faces_removed_with_parts": len(speck_f)}
    assert len(cv) == len(v) and len(cf) == len(f)
    assert trimesh.Trimesh(cv, cf, process=False).is_watertight
    both = prepare_mesh((vertices, faces), min_part_fraction=0.0, hausdorff_samples=5000)
    assert both.report["parts_removed"] == 0 and len(both.vertices) == len(v) + len(speck_v)
    # the trimesh input path and units
    metres = prepare_mesh(trimesh.Trimesh(v / 1000.0, f), units="m", hausdorff_samples=5000)
    np.testing.assert_allclose(np.ptp(metres.vertices, axis=0), np.ptp(v, axis=0), rtol=1e-9)


def test_decimate_hits_the_target_and_keeps_shape():
    v, f = _sphere(subdivisions=5)  # 10,242 vertices
    for target in (3000, 500, 64):
        dv, df = decimate(v, f, target)
        assert abs(len(dv) - target) <= max(2, 0.02 * target)
        mesh = trimesh.Trimesh(dv, df, process=False)
        assert mesh.is_watertight and mesh.volume > 0
        radius = np.linalg.norm(dv, axis=1)
        assert np.all(np.abs(radius - 20.0) < (0.1 if target >= 500 else 1.0))
    with pytest.raises(ValueError, match="at least 4"):
        decimate(v, f, 2)


def test_hausdorff_of_a_known_offset():
    v, f = _sphere(subdivisions=3)
    h = hausdorff(v, f, v + np.array([0.0, 0.0, 0.7]), f, samples=20_000)
    assert 0.6 < h["max_mm"] <= 0.72 and 0.2 < h["mean_mm"] < 0.7
    same = hausdorff(v, f, v, f, samples=5000)
    assert same["max_mm"] < 1e-6


@pytest.mark.parametrize("suffix", [".ply", ".obj", ".stl", ".off"])
def test_save_mesh_round_trip(tmp_path, suffix):
    v, f = _sphere(subdivisions=2, centre=(5.0, 40.0, -3.0))
    out = save_mesh(tmp_path / f"m{suffix}", v, f, units="m", axes="artisynth")
    back, bf = load_mesh(out, units="m", axes="artisynth")
    assert len(bf) == len(f)
    np.testing.assert_allclose(np.sort(back, axis=0), np.sort(v, axis=0), atol=1e-3)
    assert trimesh.Trimesh(back, bf, process=False).volume > 0  # orientation kept
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"m{suffix}"]  # no temporary left behind
    with pytest.raises(ValueError, match="use one of"):
        save_mesh(tmp_path / "m.xyz", v, f)


def test_bad_inputs():
    with pytest.raises(EmaFormatError, match="no such mesh"):
        prepare_mesh("/nonexistent/maxilla.ply")
    with pytest.raises(ValueError, match="vertices"):
        prepare_mesh((np.zeros((4, 2)), np.zeros((1, 3), int)))
    with pytest.raises(ValueError, match="out of range"):
        prepare_mesh((np.zeros((3, 3)), np.array([[0, 1, 5]])))


def test_cli_prepare(tmp_path, capsys, shared_data):
    parser = argparse.ArgumentParser()
    add_mesh(parser.add_subparsers(dest="command"))
    out = tmp_path / "maxilla.ply"
    args = parser.parse_args(["mesh", "prepare", str(shared_data / "artisynth" / "badinmaxilla.obj"), str(out),
                              "--target-vertices", "800", "--axes", "artisynth"])
    assert args.func(args) == 0
    text = capsys.readouterr().out
    report = dict(line.split(": ", 1) for line in text.strip().splitlines())
    assert report["input_vertices"] == "2985" and abs(int(report["vertices"]) - 800) <= 24
    assert float(report["hausdorff_max_mm"]) < 1.0
    v, _ = load_mesh(out, units="mm")
    assert len(v) == int(report["vertices"])
