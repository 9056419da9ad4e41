"""MRI volume → tongue mesh: accuracy against analytic shapes at thick-slice spacings, closure, quality."""

from __future__ import annotations

import argparse
import sys

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from ema_rig.ema_bvh.errors import EmaFormatError
from ema_rig.rigging.cli.mesh import add_mesh
from ema_rig.rigging.mesh.io import load_mesh
from ema_rig.rigging.mesh.pointsets import sample_surface
from ema_rig.rigging.mesh.volume import load_volume, marching_tetrahedra, mesh_from_volume, triangle_quality

SPACINGS = [(1.0, 1.0, 1.0), (0.8, 0.8, 3.0), (0.5, 0.5, 4.0)]


def _grid(half_extent: np.ndarray, spacing: tuple[float, ...], offset: np.ndarray):
    """Voxel-centre coordinates (mm) covering ±half_extent + 4 mm; the grid is shifted by ``offset``."""
    axes = []
    for h, s, o in zip(half_extent, spacing, offset, strict=True):
        n = int(np.ceil(2 * (h + 4) / s))
        axes.append(np.arange(n) * s - n * s / 2 + o)
    return np.meshgrid(*axes, indexing="ij"), np.array([a[0] for a in axes])


def _superellipsoid(p: np.ndarray, semi: np.ndarray, power: float) -> np.ndarray:
    return np.sum(np.abs(p / semi) ** power, axis=-1) - 1.0


def _distance_upper_bound(p: np.ndarray, semi: np.ndarray, power: float) -> np.ndarray:
    """|p − q| for a point q on the analytic surface reached by gradient projection (≥ the true distance)."""
    q = p.copy()
    for _ in range(50):
        f = _superellipsoid(q, semi, power)
        g = power * np.sign(q) * np.abs(q) ** (power - 1) / semi**power
        q = q - (f / np.maximum(np.sum(g * g, axis=1), 1e-12))[:, None] * g
    assert np.abs(_superellipsoid(q, semi, power)).max() < 1e-6
    return np.linalg.norm(p - q, axis=1)


def _exact_ellipsoid_distance(p: np.ndarray, semi: np.ndarray) -> np.ndarray:
    """Exact distance to an ellipsoid: bisection on the Lagrange multiplier of the closest point."""
    p = np.abs(p)
    lo = np.full(len(p), -np.min(semi) ** 2 + 1e-12)
    hi = np.linalg.norm(p, axis=1) * np.max(semi) + 1.0
    for _ in range(200):
        t = 0.5 * (lo + hi)
        g = np.sum((semi * p / (semi**2 + t[:, None])) ** 2, axis=1) - 1
        lo, hi = np.where(g > 0, t, lo), np.where(g > 0, hi, t)
    return np.linalg.norm(p - semi**2 * p / (semi**2 + t[:, None]), axis=1)


def _mesh_shape(semi, power, spacing, offset):
    (x, y, z), origin = _grid(semi, spacing, offset)
    mask = _superellipsoid(np.stack([x, y, z], axis=-1), semi, power) <= 0
    result = mesh_from_volume(mask, spacing)
    return result, result.vertices + origin


def _surface_points(vertices, faces, n=20000):
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    return np.vstack([vertices, trimesh.sample.sample_surface(mesh, n, seed=1)[0]])


@pytest.mark.parametrize("spacing", SPACINGS, ids=lambda s: "x".join(f"{v:g}" for v in s))
def test_ellipsoid_60x45x40_within_half_a_voxel(spacing):
    semi = np.array([30.0, 22.5, 20.0])
    bound = 0.5 * max(spacing)
    for offset in (np.array([0.3, 0.1, 0.7]), np.array([-0.45, 0.2, -1.3])):
        result, verts = _mesh_shape(semi, 2.0, spacing, offset)
        rep = result.report
        assert rep["watertight"] and rep["winding_consistent"]
        d = _exact_ellipsoid_distance(_surface_points(verts, result.faces), semi)
        if max(spacing) > min(spacing):  # thick slices: every surface point within half a slice
            assert d.max() <= bound, (d.max(), bound)
        else:  # isotropic: half a voxel is the binary mask's own limit at the flat poles
            assert np.percentile(d, 99) <= bound and d.max() <= 1.2 * bound, (d.max(), bound)
        # two-sided: the analytic surface is covered (distance to dense samples overestimates)
        u, v = np.random.default_rng(0).uniform([0, 0], [2 * np.pi, np.pi], (4000, 2)).T
        analytic = semi * np.column_stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)])
        dense, _ = sample_surface(verts, result.faces, 0.3)
        assert cKDTree(dense).query(analytic)[0].max() <= bound + 0.2
        true_volume = 4 / 3 * np.pi * semi.prod()
        assert abs(rep["volume_mm3"] / true_volume - 1) < 0.03
        assert rep["min_angle_deg"] > 15.0 and rep["aspect_max"] < 3.0
        assert 1500 < rep["vertices"] < 2600  # 2 mm edges on a ~7,400 mm² surface


@pytest.mark.parametrize("spacing", SPACINGS[1:], ids=lambda s: "x".join(f"{v:g}" for v in s))
def test_tongue_like_superellipsoid(spacing):
    semi, power = np.array([24.0, 30.0, 18.0]), 3.0  # boxy sides and flat top, like a tongue body
    result, verts = _mesh_shape(semi, power, spacing, np.array([0.2, -0.3, 0.9]))
    d = _distance_upper_bound(_surface_points(verts, result.faces), semi, power)
    assert d.max() <= 0.5 * max(spacing), d.max()
    assert result.report["watertight"] and result.report["min_angle_deg"] > 15.0


def test_label_volume_and_continuous_volume():
    (x, y, z), _ = _grid(np.array([12.0, 12.0, 12.0]), (1.0, 1.0, 2.0), np.zeros(3))
    r = np.sqrt(x**2 + y**2 + z**2)
    labels = np.where(r < 10, 2, np.where(np.abs(x - 0) < 30, 1, 0)).astype(np.int16)
    labels[r < 4] = 3  # another structure inside label 2: its hole is filled
    tongue = mesh_from_volume(labels, (1.0, 1.0, 2.0), label=2)
    assert tongue.report["watertight"]
    radius = np.linalg.norm(tongue.vertices - tongue.vertices.mean(axis=0), axis=1)
    assert abs(np.median(radius) - 10.0) < 0.5 and radius.max() < 10.0 + 1.0  # within half a slice
    assert trimesh.Trimesh(tongue.vertices, tongue.faces, process=False).euler_number == 2  # one shell
    with pytest.raises(ValueError, match="label"):
        mesh_from_volume(labels, (1.0, 1.0, 2.0))
    with pytest.raises(ValueError, match="does not occur"):
        mesh_from_volume(labels, (1.0, 1.0, 2.0), label=7)
    # a probability map meshed at level 0.5: the 0.5 crossing of a logistic edge at r = 8 mm
    prob = 1 / (1 + np.exp((r - 8.0) / 0.7))
    blob = mesh_from_volume(prob, (1.0, 1.0, 2.0), level=0.5, smooth_iterations=0, target_edge_mm=1.0)
    radius = np.linalg.norm(blob.vertices - blob.vertices.mean(axis=0), axis=1)
    assert blob.report["mode"] == "level" and abs(np.median(radius) - 8.0) < 0.3


def test_islands_dropped_and_empty_rejected():
    (x, y, z), _ = _grid(np.array([15.0, 15.0, 15.0]), (1.0, 1.0, 1.0), np.zeros(3))
    mask = (x**2 + y**2 + z**2) < 100
    mask[1:3, 1:3, 1:3] = True  # a speck of segmentation noise in a corner
    result = mesh_from_volume(mask, (1.0, 1.0, 1.0))
    assert result.vertices.min(axis=0).min() > 3.0  # only the sphere (centred at ~15 mm) is left
    kept = mesh_from_volume(mask, (1.0, 1.0, 1.0), largest_only=False, target_edge_mm=None)
    assert trimesh.Trimesh(kept.vertices, kept.faces, process=False).euler_number == 4  # two shells
    with pytest.raises(ValueError, match="no voxel"):
        mesh_from_volume(np.zeros((5, 5, 5), bool), (1, 1, 1))
    with pytest.raises(ValueError, match="spacing"):
        mesh_from_volume(mask, (1.0, 0.0, 1.0))


def test_marching_tetrahedra_closed_and_outward():
    (x, y, z), _ = _grid(np.array([5.0, 5.0, 5.0]), (1.0, 1.0, 1.0), np.zeros(3))
    field = 4.0 - np.sqrt(x**2 + y**2 + z**2)
    v, f = marching_tetrahedra(field, 0.0, (1.0, 1.0, 2.0))
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    assert np.ptp(v[:, 2]) > 1.9 * np.ptp(v[:, 0])  # spacing scales z
    assert marching_tetrahedra(np.zeros((3, 3, 3)), 0.5)[0].shape == (0, 3)


def test_triangle_quality_of_an_equilateral_triangle():
    q = triangle_quality(np.array([[0, 0, 0], [1, 0, 0], [0.5, np.sqrt(3) / 2, 0]]), np.array([[0, 1, 2]]))
    assert q["min_angle_deg"] == pytest.approx(60.0) and q["aspect_max"] == pytest.approx(1.0)


def test_load_volume_npy_and_nifti_errors(tmp_path, monkeypatch):
    vol = np.zeros((4, 5, 6), np.uint8)
    np.save(tmp_path / "m.npy", vol)
    with pytest.raises(EmaFormatError, match="spacing"):
        load_volume(tmp_path / "m.npy")
    loaded = load_volume(tmp_path / "m.npy", (0.5, 0.5, 3))
    assert loaded.data.shape == (4, 5, 6) and loaded.spacing_mm == (0.5, 0.5, 3.0) and loaded.affine is None
    (tmp_path / "bad.npy").write_bytes(b"\x93NUMPY garbage")
    with pytest.raises(EmaFormatError, match=r"bad\.npy"):
        load_volume(tmp_path / "bad.npy", (1, 1, 1))
    (tmp_path / "t.nii.gz").write_bytes(b"\x1f\x8b not really")
    monkeypatch.setitem(sys.modules, "nibabel", None)  # as if nibabel were not installed
    with pytest.raises(EmaFormatError, match="install nibabel to read NIfTI"):
        load_volume(tmp_path / "t.nii.gz")
    with pytest.raises(EmaFormatError, match="unsupported"):
        (tmp_path / "v.raw").write_bytes(b"x")
        load_volume(tmp_path / "v.raw", (1, 1, 1))


def test_cli_from_volume(tmp_path, capsys):
    (x, y, z), _ = _grid(np.array([10.0, 10.0, 10.0]), (1.0, 1.0, 2.0), np.zeros(3))
    np.save(tmp_path / "tongue.npy", ((x / 9) ** 2 + (y / 7) ** 2 + (z / 6) ** 2 <= 1).astype(np.uint8))
    parser = argparse.ArgumentParser()
    add_mesh(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["mesh", "from-volume", str(tmp_path / "tongue.npy"), str(tmp_path / "t.ply"),
                              "--spacing", "1,1,2", "--edge", "1.5"])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "watertight: True" in out
    v, f = load_mesh(tmp_path / "t.ply", units="mm")
    assert trimesh.Trimesh(v, f, process=False).is_watertight
    np.testing.assert_allclose(np.ptp(v, axis=0), [18, 14, 12], atol=1.5)
