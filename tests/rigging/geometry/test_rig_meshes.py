"""Mesh loading (units, axes, errors), tongue placement under the coils, procedural meshes."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from ema_rig.ema_bvh.errors import EmaFormatError
from ema_rig.rigging.geometry.axes import AXES_PRESETS, axes_matrix, detect_units
from ema_rig.rigging.geometry.placement import fit_tongue_placement, place_tongue_mesh, upper_profile
from ema_rig.rigging.geometry.procedural import (
    LOWER_EDGE_ABOVE_COIL_MM,
    procedural_mandible,
    procedural_maxilla,
    procedural_tongue,
)
from ema_rig.rigging.geometry.sweep import signed_volume, tube, uv_sphere
from ema_rig.rigging.geometry.tongue_curve import midline_points
from ema_rig.rigging.mesh.io import load_mesh, subdivide_to_edge

T1, T2, T3 = np.array([0.3, 10.7, -5.3]), np.array([0.3, 27.9, 3.0]), np.array([0.3, 45.7, 2.0])


def _closed(verts, faces) -> trimesh.Trimesh:
    mesh = trimesh.Trimesh(verts, faces, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert signed_volume(verts, faces) > 0
    return mesh


# ----------------------------------------------------------------------------- loading
@pytest.mark.parametrize(("name", "faces"), [("badintongue.obj", 736), ("badinjaw.obj", 2774),
                                             ("badinpalate.obj", 2366), ("badinmaxilla.obj", 5808)])
def test_artisynth_meshes_metres_to_mm(shared_data, name, faces):
    v, f = load_mesh(shared_data / "artisynth" / name, axes="artisynth")
    assert f.shape == (faces, 3) and v.dtype == np.float64 and f.dtype == np.int64
    extent = np.ptp(v, axis=0)
    assert 40 < extent.max() < 150  # mm, not m
    assert abs(v[:, 0].min() + v[:, 0].max()) < 5  # lateral axis (file y) became canonical x, symmetric


def test_artisynth_tongue_orientation(shared_data):
    v, f = load_mesh(shared_data / "artisynth" / "badintongue.obj", axes="artisynth")
    assert len(v) == 370 and _closed(v, f)
    np.testing.assert_allclose(np.ptp(v, axis=0), [65.0, 74.1, 59.4], atol=0.2)
    # the narrow tip lies at the front (small canonical y)
    front = v[v[:, 1] < v[:, 1].min() + 12]
    back = v[v[:, 1] > v[:, 1].max() - 12]
    assert np.ptp(front[:, 0]) < np.ptp(back[:, 0])


def test_artimate_tongue_ply_merged(shared_data):
    v, f = load_mesh(shared_data / "artimate" / "Tongue.ply", axes="artimate")
    assert v.shape == (915, 3) and f.shape == (1826, 3)
    _closed(v, f)
    assert detect_units(v) == ("mm", 1.0)
    np.testing.assert_allclose(np.ptp(v, axis=0), [48.9, 59.5, 45.5], atol=0.1)


def test_units_and_explicit_scale(shared_data):
    path = shared_data / "artisynth" / "badintongue.obj"
    auto, _ = load_mesh(path)
    metres, _ = load_mesh(path, units="m")
    np.testing.assert_allclose(auto, metres)
    raw, _ = load_mesh(path, units=1.0)
    np.testing.assert_allclose(raw * 1000.0, metres)
    assert detect_units(np.array([[0, 0, 0], [6.5, 4.5, 2.6]])) == ("cm", 10.0)
    assert detect_units(np.array([[0, 0, 0], [0.07, 0.06, 0.05]])) == ("m", 1000.0)
    with pytest.raises(EmaFormatError, match="units"):
        load_mesh(path, units="furlong")


def test_axes_presets_are_rotations():
    for name, m in AXES_PRESETS.items():
        assert np.linalg.det(m) == pytest.approx(1.0), name
    # artimate: +x front, +y left, z up
    np.testing.assert_allclose(axes_matrix("artimate") @ [1, 0, 0], [0, -1, 0])
    np.testing.assert_allclose(axes_matrix("artimate") @ [0, 1, 0], [1, 0, 0])
    # artisynth: x back
    np.testing.assert_allclose(axes_matrix("artisynth") @ [1, 0, 0], [0, 1, 0])
    with pytest.raises(ValueError, match="unknown axes"):
        axes_matrix("sideways")
    with pytest.raises(ValueError, match="singular"):
        axes_matrix(np.zeros((3, 3)))


def test_mirroring_matrix_flips_faces(tmp_path):
    v, f = uv_sphere(10.0, 12)
    path = tmp_path / "s.stl"
    trimesh.Trimesh(v, f, process=False).export(path)
    mirrored, mf = load_mesh(path, axes=np.diag([-1.0, 1.0, 1.0]))
    assert signed_volume(mirrored, mf) > 0


@pytest.mark.parametrize("suffix", [".ply", ".obj", ".off", ".glb", ".stl"])
def test_round_trip_formats(tmp_path, suffix):
    v, f = uv_sphere(25.0, 16)
    path = tmp_path / f"ball{suffix}"
    trimesh.Trimesh(v, f, process=False).export(path)
    lv, lf = load_mesh(path, units="mm")
    assert len(lv) == len(v) and len(lf) == len(f)
    _closed(lv, lf)


def test_load_errors_name_the_file(tmp_path):
    with pytest.raises(EmaFormatError, match="no such mesh file") as err:
        load_mesh(tmp_path / "missing.ply")
    assert err.value.path.endswith("missing.ply")
    bad = tmp_path / "junk.ply"
    bad.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99999999\n")
    with pytest.raises(EmaFormatError, match=r"junk\.ply"):
        load_mesh(bad)
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing\n")
    with pytest.raises(EmaFormatError, match="no triangles"):
        load_mesh(empty)
    other = tmp_path / "mesh.xyz2"
    other.write_text("1 2 3\n")
    with pytest.raises(EmaFormatError, match="unsupported"):
        load_mesh(other)
    with pytest.raises(ValueError):  # EmaFormatError is a ValueError
        load_mesh(tmp_path)


def test_subdivide_keeps_shape_and_closure(shared_data):
    v, f = load_mesh(shared_data / "artisynth" / "badintongue.obj", axes="artisynth")
    dv, df = subdivide_to_edge(v, f, 2.0)
    mesh = _closed(dv, df)
    assert mesh.edges_unique_length.max() <= 2.0 + 1e-9
    assert mesh.volume == pytest.approx(trimesh.Trimesh(v, f).volume, rel=1e-9)


# ----------------------------------------------------------------------------- placement
def test_upper_profile_of_a_box():
    box = trimesh.creation.box([20, 40, 10])
    z = upper_profile(box.vertices, box.faces, np.array([-10.0, 0.0, 19.0, 30.0]), 0.0)
    np.testing.assert_allclose(z[:3], 5.0)
    assert np.isnan(z[3])


@pytest.mark.parametrize("coil_set", ["synthetic", "pitched"])
def test_artisynth_tongue_placed_under_coils(shared_data, coil_set):
    v, f = load_mesh(shared_data / "artisynth" / "badintongue.obj", axes="artisynth")
    v, f = subdivide_to_edge(v, f, 2.0)
    coils = np.array([T1, T2, T3])
    if coil_set == "pitched":  # a head pitched by 30 deg and shifted, as in raw AG501 data
        a = np.radians(30)
        rot = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
        coils = coils @ rot.T + [-36.0, -20.0, -60.0]
    q = midline_points(*coils)
    placement = fit_tongue_placement(v, q, f)
    placed = placement.apply(v)
    np.testing.assert_allclose(placed, place_tongue_mesh(v, q, f))
    dist, _ = cKDTree(placed).query(coils)
    assert dist.max() < 3.0
    # the tip: the vertex furthest forward along the tongue's own tip direction
    forward = (coils[0] - coils[2]) / np.linalg.norm(coils[0] - coils[2])
    tip = placed[np.argmax(placed @ forward)]
    assert np.linalg.norm(tip - coils[0]) < 12.0
    # the coils sit on top: straight above them (along the pitched up axis) there is no mesh
    up = np.array([0.0, -np.sin(placement.pitch_rad), np.cos(placement.pitch_rad)])
    for c in coils:
        above = placed[(np.linalg.norm(np.cross(placed - c, up), axis=1) < 1.5) & ((placed - c) @ up > 2.0)]
        assert len(above) == 0
    assert np.ptp(placed[:, 0]) == pytest.approx(np.ptp(v[:, 0]))  # default: size kept


def test_placement_scale_options(shared_data):
    v, f = load_mesh(shared_data / "artimate" / "Tongue.ply", axes="artimate")
    q = midline_points(T1, T2, T3)
    y_only = fit_tongue_placement(v, q, f, scale="y")
    assert y_only.scale[0] == 1.0 and y_only.scale[2] == 1.0 and y_only.scale[1] != 1.0
    uniform = fit_tongue_placement(v, q, f, scale="uniform")
    assert np.allclose(uniform.scale, uniform.scale[0])
    no_bend = fit_tongue_placement(v, q, f, conform=False)
    assert len(no_bend.bend_y) == 0 and len(no_bend.residual_mm) == 3
    with pytest.raises(ValueError, match="scale"):
        fit_tongue_placement(v, q, f, scale="huge")


# ----------------------------------------------------------------------------- procedural
def test_procedural_tongue_runs_through_midline():
    q = midline_points(T1, T2, T3)
    verts, faces = procedural_tongue(q, target_vertices=4000)
    mesh = _closed(verts, faces)
    assert 2000 <= len(verts) <= 10000
    assert mesh.body_count == 1
    for c in (T1, T2, T3):  # the top surface runs through the coils
        assert upper_profile(verts, faces, np.array([c[1]]), c[0])[0] == pytest.approx(c[2], abs=0.1)
    assert cKDTree(verts).query(q)[0].max() < 1.0
    # coils are on the upper surface: nothing of the tongue lies straight above them
    for c in (T1, T2, T3):
        above = verts[(np.hypot(verts[:, 0] - c[0], verts[:, 1] - c[1]) < 1.5) & (verts[:, 2] > c[2] + 1.0)]
        assert len(above) == 0
    width = np.ptp(verts[:, 0])
    assert 40 < width <= 45.5
    # smooth: neighbouring face normals differ by little
    assert np.degrees(mesh.face_adjacency_angles).max() < 50


def test_procedural_tongue_sizes_and_errors():
    q = midline_points(T1, T2, T3)
    small, _ = procedural_tongue(q, width_mm=30, target_vertices=2000)
    assert 1500 < len(small) < 2600 and np.ptp(small[:, 0]) <= 30.5
    with pytest.raises(ValueError):
        procedural_tongue(q[:1])
    with pytest.raises(ValueError):
        procedural_tongue(q, width_mm=-1)


def test_procedural_mandible_and_maxilla():
    hinge, incisor = np.array([0.0, 80.0, 20.0]), np.array([0.0, 2.0, -12.0])
    mv, mf = procedural_mandible(hinge, incisor)
    mesh = _closed(mv, mf)
    # body, two condyle heads, alveolar ridge and 14 crowns, each closed
    assert 3000 < len(mv) < 12000 and mesh.body_count == 18
    assert all(part.is_watertight and part.volume > 0 for part in mesh.split(only_watertight=False))
    body = _closed(*procedural_mandible(hinge, incisor, teeth=False))
    assert body.body_count == 1 and 90 < np.ptp(body.vertices[:, 0]) < 115  # condyle to condyle
    assert 95 < np.ptp(mv[:, 0]) < 125  # with the condyle heads
    for side in (1, -1):  # the rami end in condyles on the hinge axis
        ramus = mv[side * mv[:, 0] > 40]
        top = ramus[np.argmax(ramus[:, 2])]
        assert np.linalg.norm(top[1:] - hinge[1:]) < 12
    chin = body.vertices[np.abs(body.vertices[:, 0]) < 5, 2].max()
    assert chin == pytest.approx(incisor[2], abs=4)  # chin top at the incisor coil
    # the lower incisal edge above the coil, the crowns 50-60 mm wide across the molars
    front = mv[(np.abs(mv[:, 0]) < 4) & (mv[:, 1] < incisor[1] + 8)]
    assert front[:, 2].max() == pytest.approx(incisor[2] + LOWER_EDGE_ABOVE_COIL_MM, abs=0.6)
    xv, xf = procedural_maxilla(np.zeros(3), palate_mm=np.array([[0, 0, 0], [0, 25, 16.5], [0, 65, 8.0]]),
                                teeth=True, velum=True)
    xmesh = trimesh.Trimesh(xv, xf, process=False)
    # toothed arch on the ridge, vault, velum
    assert xmesh.is_watertight and xmesh.body_count == 3 and 2000 < len(xv) < 9000
    assert xv[:, 2].max() > 12  # the vault
    incisal = xv[(np.abs(xv[:, 0]) < 3) & (xv[:, 1] < 8)]
    assert incisal[:, 2].min() == pytest.approx(0.0, abs=0.5) and incisal[:, 1].min() == pytest.approx(0.0, abs=1.5)
    velum = xv[xv[:, 1] > 47]  # behind the hard palate: the velum, hanging down and back
    assert len(velum) and velum[:, 1].max() > 60 and velum[:, 2].min() < 8
    bare = trimesh.Trimesh(*procedural_maxilla(np.zeros(3)), process=False)
    assert bare.body_count == 2 and bare.is_watertight


def test_tube_and_sphere():
    path = np.column_stack([np.zeros(20), np.linspace(0, 50, 20), np.zeros(20)])
    tv, tf = tube(path, np.tile([1.0, 0, 0], (20, 1)), 3.0, 6.0, n_around=12)
    _closed(tv, tf)
    assert np.ptp(tv[:, 0]) == pytest.approx(6.0, abs=0.01) and np.ptp(tv[:, 2]) == pytest.approx(12.0, abs=0.01)
    sv, sf = uv_sphere(1.5, 12)
    _closed(sv, sf)
    assert len(sv) == 12 * 5 + 2
    np.testing.assert_allclose(np.linalg.norm(sv, axis=1), 1.5)
    fine = _closed(*uv_sphere(1.5, 48))
    assert fine.volume == pytest.approx(4 / 3 * np.pi * 1.5**3, rel=0.01)
