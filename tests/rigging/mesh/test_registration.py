"""Cross-modal registration: rigid/similarity ICP on the ArtiSynth meshes, palate contours, the chain."""

from __future__ import annotations

import argparse

import numpy as np
import pytest
import trimesh

from ema_rig.rigging.cli.mesh import add_mesh
from ema_rig.rigging.mesh.io import load_mesh, subdivide_to_edge
from ema_rig.rigging.mesh.palate import save_contour
from ema_rig.rigging.mesh.pointsets import densify_polyline, rotation_matrix, umeyama
from ema_rig.rigging.mesh.registration import (
    apply_matrix,
    lower_incisor_point,
    midsagittal_x,
    oral_faces,
    place_mandible,
    register_maxilla_to_palate_contour,
    register_mesh,
    register_mri_palate,
)


@pytest.fixture(scope="module")
def artisynth(request):
    shared = request.getfixturevalue("shared_data")
    return {n: load_mesh(shared / "artisynth" / f"{n}.obj", axes="artisynth")
            for n in ("badinmaxilla", "badinpalate", "badinjaw", "badintongue")}


def _random_rigid(rng: np.random.Generator, max_deg: float = 20.0, max_mm: float = 20.0) -> np.ndarray:
    axis = rng.normal(size=3)
    m = np.eye(4)
    m[:3, :3] = rotation_matrix(axis / np.linalg.norm(axis) * np.radians(rng.uniform(0.5, 1.0) * max_deg))
    d = rng.normal(size=3)
    m[:3, 3] = d / np.linalg.norm(d) * rng.uniform(0.5, 1.0) * max_mm
    return m


def _in_plane(deg: float, mm: float, direction_deg: float, x_mm: float = 0.0) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = rotation_matrix([np.radians(deg), 0.0, 0.0])
    a = np.radians(direction_deg)
    m[:3, 3] = [x_mm, mm * np.cos(a), mm * np.sin(a)]
    return m


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    r = a[:3, :3] @ b[:3, :3].T
    return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))))


def _rms_disp(a: np.ndarray, b: np.ndarray, v: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((apply_matrix(a, v) - apply_matrix(b, v)) ** 2, axis=1))))


def _oral_section(v: np.ndarray, f: np.ndarray, x0: float = 0.0, step_mm: float = 0.35) -> np.ndarray:
    """Midsagittal section of the downward-facing faces, front → back, thinned to ``step_mm``."""
    segs = trimesh.intersections.mesh_plane(trimesh.Trimesh(v, oral_faces(v, f, 0.3), process=False),
                                            [1, 0, 0], [x0, 0, 0])
    pts = np.vstack([densify_polyline(s, 0.2) for s in segs])
    pts = pts[np.argsort(pts[:, 1])]
    keep = [0]
    for i in range(1, len(pts)):
        if np.linalg.norm(pts[i] - pts[keep[-1]]) >= step_mm:
            keep.append(i)
    return pts[keep]


@pytest.mark.parametrize("name", ["badinmaxilla", "badinpalate"])
def test_random_rigid_transform_recovered(artisynth, name):
    v, f = artisynth[name]
    tv, tf = subdivide_to_edge(v, f, 1.5)  # the target is triangulated differently from the source
    for seed in range(3):
        truth = _random_rigid(np.random.default_rng(seed))
        reg = register_mesh((v, f), (apply_matrix(truth, tv), tf))
        assert _angle_deg(reg.matrix, truth) <= 0.1
        assert np.abs(apply_matrix(reg.matrix, v) - apply_matrix(truth, v)).max() <= 0.1
        assert reg.rms_mm < 0.05 and reg.scale == pytest.approx(1.0, abs=1e-9) and reg.iterations >= 1


def test_uniform_scale_and_point_clouds(artisynth):
    v, f = artisynth["badinmaxilla"]
    truth = _random_rigid(np.random.default_rng(7))
    truth[:3, :3] *= 1.08  # MRI calibration off by 8 %
    reg = register_mesh((v, f), (apply_matrix(truth, v), f), scale=True)
    assert reg.scale == pytest.approx(1.08, abs=1e-4)
    assert np.abs(apply_matrix(reg.matrix, v) - apply_matrix(truth, v)).max() <= 0.1
    # plain points both sides: point-to-point Umeyama steps
    pts = v[::3]
    reg = register_mesh(pts, apply_matrix(truth, pts), scale=True)
    assert np.abs(reg.apply(pts) - apply_matrix(truth, pts)).max() <= 0.05
    np.testing.assert_allclose(reg.inverse().matrix @ reg.matrix, np.eye(4), atol=1e-9)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noisy_palate_contour_places_the_maxilla(artisynth, seed):
    v, f = artisynth["badinmaxilla"]
    section = _oral_section(v, f)
    rng = np.random.default_rng(seed)
    truth = _in_plane(rng.choice([-20.0, 20.0]), 20.0, rng.uniform(0, 360), x_mm=2.5)  # maxilla → EMA
    contour = apply_matrix(truth, section)
    contour[:, 1:] += rng.normal(0.0, 0.5, (len(contour), 2))
    reg = register_maxilla_to_palate_contour((v, f), contour, midline_x=0.0)
    assert _rms_disp(reg.matrix, truth, v) <= 0.5
    assert reg.rms_mm < 0.8 and reg.inlier_fraction >= 0.85


def test_partial_outlier_contour_converges(artisynth):
    """Far start (20°, 20 mm), 20 % random outliers; part of the contour only.

    Without a landmark the front half converges; a shorter piece of the smooth
    vault can slide along it with an equally good fit, so the middle 40 % is
    pinned by the upper-incisor coil as a landmark.
    """
    v, f = artisynth["badinmaxilla"]
    section = _oral_section(v, f)
    midline = v[np.abs(v[:, 0]) < 2]
    incisal = midline[np.argmin(midline[:, 2])]
    for seed in range(3):
        rng = np.random.default_rng(10 + seed)
        truth = _in_plane(rng.choice([-20.0, 20.0]), 20.0, rng.uniform(0, 360))
        full = apply_matrix(truth, section) + rng.normal(0.0, 0.5, section.shape) * [0, 1, 1]
        lo, hi = full.min(axis=0) - 10, full.max(axis=0) + 10
        for share, landmarks in ((0.5, None), (0.4, "incisor")):
            k = int(share * len(section))
            n_out = round(0.25 * k)  # 20 % of the contour points are outliers
            outliers = rng.uniform(lo, hi, (n_out, 3))
            outliers[:, 0] = full[0, 0]
            part = full[:k] if landmarks is None else full[(len(full) - k) // 2:][:k]
            contour = np.vstack([part, outliers])[rng.permutation(k + n_out)]
            lm = None
            if landmarks:
                lm = (incisal[None], apply_matrix(truth, incisal[None]) + rng.normal(0.0, 0.5, 3) * [0, 1, 1])
            reg = register_maxilla_to_palate_contour((v, f), contour, midline_x=0.0, landmarks=lm)
            assert _rms_disp(reg.matrix, truth, v) <= 1.5, (seed, share)


def test_mesh_onto_contour_is_the_inverse_problem(artisynth):
    v, f = artisynth["badinmaxilla"]
    section = _oral_section(v, f)
    truth = _random_rigid(np.random.default_rng(4), 5.0, 5.0)
    # three parallel sections: one planar curve alone lets the mesh roll and slide (see planar=True)
    section = np.vstack([section, _oral_section(v, f, -12.0, 1.0), _oral_section(v, f, 12.0, 1.0)])
    contour = apply_matrix(truth, section)
    forward = register_mesh((v, f), contour, init=np.eye(4))  # mesh source, points target: inverted inside
    backward = register_mesh(contour, (v, f), init=np.eye(4))
    np.testing.assert_allclose(forward.matrix, np.linalg.inv(backward.matrix), atol=1e-9)
    assert _rms_disp(forward.matrix, truth, section) < 0.05


def test_mri_palate_carries_the_tongue(artisynth):
    pv, pf = artisynth["badinpalate"]
    tv, _ = artisynth["badintongue"]
    rng = np.random.default_rng(5)
    # the "MRI palate": the hard-palate part, re-triangulated, noisy, in an MRI frame
    mesh = trimesh.Trimesh(*subdivide_to_edge(pv, pf, 1.5), process=False)
    hard = mesh.triangles_center[:, 2] > 100.0
    mesh.update_faces(hard)
    mesh.remove_unreferenced_vertices()
    mri_to_model = _random_rigid(rng)
    mri_vertices = apply_matrix(np.linalg.inv(mri_to_model), mesh.vertices + rng.normal(0, 0.2, mesh.vertices.shape))
    reg = register_mri_palate((mri_vertices, mesh.faces), (pv, pf))
    mri_tongue = apply_matrix(np.linalg.inv(mri_to_model), tv)
    carried = reg.apply(mri_tongue)
    assert np.sqrt(np.mean(np.sum((carried - tv) ** 2, axis=1))) < 0.5
    assert reg.rms_mm < 0.4


def test_place_mandible(artisynth):
    jv, jf = artisynth["badinjaw"]
    site = lower_incisor_point(jv)
    assert abs(site[0]) < 4 and site[1] < jv[:, 1].min() + 1e-9 + 5 and site[2] > np.median(jv[:, 2])
    maxilla_to_ema = _random_rigid(np.random.default_rng(2))
    placed_site = apply_matrix(maxilla_to_ema, site[None])[0]
    normal = maxilla_to_ema[:3, :3] @ [0.0, 0.0, 1.0]
    lateral = maxilla_to_ema[:3, :3] @ [1.0, 0.0, 0.0]
    coil = placed_site + 1.5 * lateral + 3.0 * normal  # coil off-site sideways and 3 mm off the plane
    full = place_mandible((jv, jf), coil, maxilla_matrix=maxilla_to_ema)
    np.testing.assert_allclose(apply_matrix(full, site[None])[0], coil, atol=1e-9)
    np.testing.assert_allclose(full[:3, :3], maxilla_to_ema[:3, :3])
    in_plane = place_mandible(jv, coil, maxilla_matrix=maxilla_to_ema, coil_site=site, occlusal_normal=normal)
    np.testing.assert_allclose(apply_matrix(in_plane, site[None])[0], placed_site + 1.5 * lateral, atol=1e-9)


def test_helpers_and_errors(artisynth):
    v, f = artisynth["badinmaxilla"]
    shifted = v + np.array([3.2, 0.0, 0.0])
    assert midsagittal_x(shifted, f) == pytest.approx(3.2, abs=0.05)
    r, s, t = umeyama(v, v @ rotation_matrix([0.1, 0.2, 0.3]).T * 2.0 + 1.0, scale=True)
    np.testing.assert_allclose(r, rotation_matrix([0.1, 0.2, 0.3]), atol=1e-9)
    assert s == pytest.approx(2.0) and np.allclose(t, 1.0)
    dense = densify_polyline(np.array([[0.0, 0, 0], [0, 2.0, 0], [0, 2.0, 1.0]]), 0.5)
    assert len(dense) == 7 and np.linalg.norm(np.diff(dense, axis=0), axis=1).max() <= 0.5
    with pytest.raises(ValueError, match="trim"):
        register_mesh(v, v, trim=0.95)
    with pytest.raises(ValueError, match="init"):
        register_mesh(v, v, init="pca-only")
    with pytest.raises(ValueError, match="landmarks"):
        register_mesh(v, v, landmarks=(v[:3], v[:2]))
    with pytest.raises(ValueError, match="mesh"):
        register_maxilla_to_palate_contour(v, v[:10])


def test_cli_register_maxilla(artisynth, shared_data, tmp_path, capsys):
    v, f = artisynth["badinmaxilla"]
    truth = _in_plane(15.0, 12.0, 40.0)
    save_contour(tmp_path / "palate.csv", apply_matrix(truth, _oral_section(v, f)))
    parser = argparse.ArgumentParser()
    add_mesh(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["mesh", "register-maxilla", str(shared_data / "artisynth" / "badinmaxilla.obj"),
                              str(tmp_path / "palate.csv"), "--axes", "artisynth", "--midline-x", "0",
                              "--matrix", str(tmp_path / "m.txt"), "-o", str(tmp_path / "placed.ply")])
    assert args.func(args) == 0
    assert "rms_mm:" in capsys.readouterr().out
    matrix = np.loadtxt(tmp_path / "m.txt")
    assert _rms_disp(matrix, truth, v) < 0.05
    placed, _ = load_mesh(tmp_path / "placed.ply", units="mm")
    assert len(placed) == len(v)


def test_turn_warning_flags_large_turns():
    from ema_rig.rigging.mesh.registration import LARGE_TURN_DEG, Registration, turn_warning

    def reg(deg):
        return Registration(_in_plane(deg, 5.0, 30.0), 0.3, 1.0, 10, 0.9)

    assert turn_warning(reg(LARGE_TURN_DEG - 1)) is None
    text = turn_warning(reg(71.0))
    assert text is not None and "71°" in text and "palate trace" in text
