"""The registration core: trimmed ICP recovers known transforms; its starts, options and refusals."""

from __future__ import annotations

import numpy as np
import pytest

from ema_rig.ema_bvh.errors import SettingsError
from ema_rig.rigging.mesh.icp import Registration, register_mesh
from ema_rig.rigging.mesh.pointsets import apply_matrix, rotation_matrix

ROTATION = rotation_matrix([0.3, -0.5, 0.8])  # 57° about a skew axis
SHIFT = np.array([5.0, -7.0, 12.0])


def _pose(r: np.ndarray, t: np.ndarray, s: float = 1.0) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = s * r, t
    return m


def _cloud(n: int = 300, seed: int = 0) -> np.ndarray:
    """An anisotropic Gaussian cloud (mm): distinct PCA axes, no symmetry a fit could land on."""
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 3)) * [20.0, 8.0, 3.0]


def _heightfield() -> tuple[np.ndarray, np.ndarray]:
    """An open, asymmetric curved sheet (vertices mm, triangles), 21 × 17 vertices 1 mm apart."""
    x, y = np.meshgrid(np.arange(-10.0, 11.0), np.arange(-8.0, 9.0), indexing="ij")
    z = 0.08 * x**2 + 0.05 * x * y + 2.0 * np.sin(y / 3.0)
    v = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    nx, ny = x.shape
    i = np.arange(nx - 1)[:, None] * ny + np.arange(ny - 1)[None, :]
    i = i.ravel()
    f = np.vstack([np.column_stack([i, i + ny, i + 1]), np.column_stack([i + 1, i + ny, i + ny + 1])])
    return v, f


def test_recovers_a_rigid_transform_of_a_point_set_from_the_global_start():
    src = _cloud()
    reg = register_mesh(src, src @ ROTATION.T + SHIFT)
    np.testing.assert_allclose(reg.matrix, _pose(ROTATION, SHIFT), atol=1e-9)
    assert reg.rms_mm < 1e-9 and reg.scale == pytest.approx(1.0)
    angle = np.degrees(np.linalg.norm([0.3, -0.5, 0.8]))
    assert reg.rotation_deg == pytest.approx(angle)
    assert reg.iterations >= 1
    # trim 0.1 keeps the best 90 % of the pairs
    assert reg.inlier_fraction == pytest.approx(0.9)
    np.testing.assert_allclose(reg.apply(src), src @ ROTATION.T + SHIFT, atol=1e-9)


def test_trim_and_reject_ignore_source_points_with_no_counterpart():
    src = _cloud()
    rng = np.random.default_rng(5)
    outliers = rng.uniform(-60, 60, size=(20, 3)) + np.array([0.0, 0, 80])  # far from the cloud: nothing to match
    reg = register_mesh(np.vstack([src, outliers]), src @ ROTATION.T + SHIFT, trim=0.1)
    np.testing.assert_allclose(reg.matrix, _pose(ROTATION, SHIFT), atol=1e-6)
    assert reg.rms_mm < 1e-6
    assert reg.inlier_fraction <= 300 / 320


def test_no_trimming_keeps_every_pair_of_an_exact_match():
    src = _cloud()
    reg = register_mesh(src, src + SHIFT, trim=0.0, reject=None)
    assert reg.inlier_fraction == 1.0
    np.testing.assert_allclose(reg.matrix, _pose(np.eye(3), SHIFT), atol=1e-9)


def test_point_to_plane_onto_a_mesh_recovers_a_small_motion():
    v, f = _heightfield()
    r, t = rotation_matrix([0.05, -0.04, 0.08]), np.array([0.6, -0.4, 0.5])
    src = (v[::2] - t) @ r  # the inverse motion: registering src back onto the mesh must give (r, t)
    reg = register_mesh(src, (v, f), init="identity", trim=0.0, sample_mm=0.5)
    np.testing.assert_allclose(reg.matrix, _pose(r, t), atol=1e-4)
    assert reg.rms_mm < 1e-4


def test_a_mesh_source_onto_points_is_solved_the_other_way_and_inverted():
    v, f = _heightfield()
    r, t = rotation_matrix([0.05, -0.04, 0.08]), np.array([0.6, -0.4, 0.5])
    pts = v[::2] @ r.T + t
    forward = register_mesh((v, f), pts, init="identity", trim=0.0)
    np.testing.assert_allclose(forward.matrix, _pose(r, t), atol=1e-4)
    backward = register_mesh(pts, (v, f), init="identity", trim=0.0)
    np.testing.assert_allclose(forward.matrix @ backward.matrix, np.eye(4), atol=1e-4)


def test_scale_recovers_a_uniform_scale():
    src = _cloud()
    reg = register_mesh(src, 1.2 * src @ ROTATION.T + SHIFT, scale=True)
    assert reg.scale == pytest.approx(1.2, abs=1e-6)
    np.testing.assert_allclose(reg.matrix, _pose(ROTATION, SHIFT, 1.2), atol=1e-5)
    assert reg.rotation_deg == pytest.approx(np.degrees(np.linalg.norm([0.3, -0.5, 0.8])), abs=1e-4)


def test_rigid_registration_does_not_scale():
    src = _cloud()
    reg = register_mesh(src, 1.2 * src @ ROTATION.T + SHIFT)
    assert reg.scale == pytest.approx(1.0)
    np.testing.assert_allclose(reg.matrix[:3, :3] @ reg.matrix[:3, :3].T, np.eye(3), atol=1e-9)
    assert reg.rms_mm > 0.1  # what a rigid fit cannot explain


def test_planar_moves_only_in_the_midsagittal_plane():
    src = _cloud()
    r = rotation_matrix([np.radians(50.0), 0.0, 0.0])
    t = np.array([0.0, 4.0, -3.0])
    reg = register_mesh(src, src @ r.T + t, planar=True)
    np.testing.assert_allclose(reg.matrix, _pose(r, t), atol=1e-6)
    # an off-plane truth: x stays fixed, so the fit cannot follow the x shift or a z rotation
    reg = register_mesh(src, src @ ROTATION.T + SHIFT, planar=True)
    np.testing.assert_array_equal(reg.matrix[0], [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(reg.matrix[:3, 0], [1.0, 0.0, 0.0])


def test_planar_keeps_the_x_offset_of_an_explicit_start():
    src = _cloud()
    start = _pose(np.eye(3), [2.5, 0.0, 0.0])
    shift = np.array([2.5, 1.0, -1.0])
    reg = register_mesh(src, src + shift, planar=True, init=start)
    np.testing.assert_allclose(reg.matrix, _pose(np.eye(3), shift), atol=1e-9)


def test_three_landmarks_choose_between_symmetric_fits():
    # a box's corners, edge and face midpoints: a 180° turn about z maps the set onto itself, so
    # both the identity and the turn fit exactly and only the landmarks tell which is meant
    g = np.array(np.meshgrid([-1.0, 0, 1], [-1.0, 0, 1], [-1.0, 0, 1], indexing="ij")).reshape(3, -1).T
    src = g * [20.0, 10.0, 5.0]
    turn = rotation_matrix([0.0, 0.0, np.pi])
    dst = src @ turn.T
    picked = [0, 5, 13]
    for meant in (turn, np.eye(3)):
        reg = register_mesh(src, dst, landmarks=(src[picked], src[picked] @ meant.T), landmark_weight=0.0,
                            trim=0.0)
        np.testing.assert_allclose(reg.matrix, _pose(meant, np.zeros(3)), atol=1e-9)
        assert reg.rms_mm < 1e-9


def test_one_landmark_fixes_the_start_translation():
    src = _cloud()
    dst = src + np.array([100.0, 0.0, 0.0])  # the start's translation is the landmark pair's
    reg = register_mesh(src, dst, landmarks=(src[:1], dst[:1]))
    np.testing.assert_allclose(reg.matrix, _pose(np.eye(3), [100.0, 0.0, 0.0]), atol=1e-9)


def test_target_polyline_is_densified_before_matching():
    s = np.linspace(0.0, 1.0, 9)
    curve = np.column_stack([40 * s, 10 * np.sin(3 * s), 5 * s**2])  # vertices ~5 mm apart
    fine = np.linspace(0.0, 1.0, 200)
    on_segments = np.vstack([np.interp(fine, s, curve[:, k]) for k in range(3)]).T
    loose = register_mesh(on_segments, curve, init="identity", trim=0.0, reject=None, max_iter=1)
    dense = register_mesh(on_segments, curve, init="identity", trim=0.0, reject=None, max_iter=1,
                          target_polyline=True, sample_mm=0.1)
    assert dense.rms_mm < 0.1 < 1.0 < loose.rms_mm


def test_the_same_seed_gives_the_same_result():
    src = _cloud(120)
    a = register_mesh(src, src @ ROTATION.T + SHIFT, seed=3)
    b = register_mesh(src, src @ ROTATION.T + SHIFT, seed=3)
    np.testing.assert_array_equal(a.matrix, b.matrix)


def test_inverse_maps_back_and_inverts_the_scale():
    reg = Registration(_pose(ROTATION, SHIFT, 2.0), rms_mm=0.1, scale=2.0, iterations=3, inlier_fraction=0.9)
    inv = reg.inverse()
    assert inv.scale == 0.5 and (inv.rms_mm, inv.iterations, inv.inlier_fraction) == (0.1, 3, 0.9)
    p = _cloud(10)
    np.testing.assert_allclose(inv.apply(reg.apply(p)), p, atol=1e-12)
    assert inv.rotation_deg == pytest.approx(reg.rotation_deg)
    np.testing.assert_allclose(apply_matrix(reg.matrix, p), reg.apply(p))


def test_coincident_points_register_by_translation_alone():
    src = np.ones((10, 3))
    shift = np.array([1.0, 2.0, 3.0])
    reg = register_mesh(src, src + shift)
    np.testing.assert_allclose(reg.matrix, _pose(np.eye(3), shift), atol=1e-12)
    assert reg.rms_mm == 0.0


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"trim": 0.9}, r"^trim must be in \[0, 0\.9\), got 0\.9$"),
    ({"trim": -0.1}, r"^trim must be in \[0, 0\.9\), got -0\.1$"),
    ({"init": "pca"}, r"^init must be 'auto', 'identity' or a 4x4 matrix, got 'pca'$"),
    ({"init": np.eye(3)}, r"^init matrix must be 4x4, got \(3, 3\)$"),
    ({"landmarks": (np.zeros((2, 3)), np.zeros((3, 3)))}, "^landmarks must be two equal-length lists"),
    ({"landmarks": (np.zeros((0, 3)), np.zeros((0, 3)))}, "^landmarks must be two equal-length lists"),
    ({"landmark_weight": 1.0}, r"^landmark_weight must be in \[0, 1\), got 1\.0$"),
])
def test_unusable_settings_are_refused(kwargs, message):
    src = _cloud(20)
    with pytest.raises(SettingsError, match=message):
        register_mesh(src, src, **kwargs)


@pytest.mark.parametrize("side", ["source", "target"])
def test_too_few_points_are_refused_naming_the_side(side):
    good, bad = _cloud(20), np.zeros((2, 3))
    args = (bad, good) if side == "source" else (good, bad)
    with pytest.raises(SettingsError, match=rf"^{side} must be a mesh or at least 3 points"):
        register_mesh(*args)
