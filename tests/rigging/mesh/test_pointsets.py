"""Point sets for registration: geometry parsing, polyline densifying, surface samples, Rodrigues, Umeyama."""

from __future__ import annotations

import numpy as np
import pytest

from ema_rig.ema_bvh.errors import SettingsError
from ema_rig.rigging.mesh.pointsets import (
    apply_matrix,
    as_geometry,
    densify_polyline,
    rotation_matrix,
    sample_surface,
    umeyama,
)

#: A unit square in z = 0 as two triangles, normals +z.
SQUARE_V = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
SQUARE_F = np.array([[0, 1, 2], [0, 2, 3]])


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


# --- apply_matrix ----------------------------------------------------------------------------------


def test_apply_matrix_rotates_then_translates():
    m = np.eye(4)
    m[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # 90° about z
    m[:3, 3] = [10, 20, 30]
    got = apply_matrix(m, [[1, 0, 0], [0, 2, 0]])
    np.testing.assert_allclose(got, [[10, 21, 30], [8, 20, 30]])


# --- as_geometry -----------------------------------------------------------------------------------


def test_as_geometry_reads_points_pairs_and_mesh_like_objects():
    v, f = as_geometry(SQUARE_V.tolist())
    assert f is None and v.dtype == np.float64 and v.shape == (4, 3)

    v, f = as_geometry((SQUARE_V, SQUARE_F))
    np.testing.assert_array_equal(f, SQUARE_F)
    assert f.dtype == np.int64

    class Mesh:
        vertices, faces = SQUARE_V, SQUARE_F

    v, f = as_geometry(Mesh())
    np.testing.assert_array_equal(v, SQUARE_V)
    np.testing.assert_array_equal(f, SQUARE_F)


def test_as_geometry_drops_non_finite_points_but_not_mesh_vertices():
    pts = np.vstack([SQUARE_V, [[np.nan, 0, 0]]])
    v, _ = as_geometry(pts)
    np.testing.assert_array_equal(v, SQUARE_V)
    with pytest.raises(SettingsError, match=r"^target has non-finite coordinates$"):
        as_geometry((pts, SQUARE_F), "target")
    with pytest.raises(SettingsError, match="non-finite"):  # fewer than 3 finite points left
        as_geometry([[0, 0, 0], [1, 1, 1], [np.inf, 0, 0]])


@pytest.mark.parametrize("bad", [np.zeros((2, 3)), np.zeros((5, 2)), np.zeros(9)])
def test_as_geometry_refuses_too_few_or_wrong_shaped_points(bad):
    with pytest.raises(SettingsError, match=r"^source must be a mesh or at least 3 points \(N, 3\), got shape"):
        as_geometry(bad, "source")


@pytest.mark.parametrize("faces", [np.array([[0, 1, 4]]), np.array([[-1, 1, 2]]), np.zeros((0, 3), int)])
def test_as_geometry_refuses_faces_outside_the_vertices(faces):
    class Mesh:
        vertices = SQUARE_V

    Mesh.faces = faces
    with pytest.raises(SettingsError, match=r"maxilla faces must be \(T, 3\) indices into its 4 vertices"):
        as_geometry(Mesh(), "maxilla")


# --- densify_polyline ------------------------------------------------------------------------------


def test_densify_polyline_hand_computed():
    got = densify_polyline(np.array([[0.0, 0, 0], [1, 0, 0], [1, 0.4, 0]]), 0.5)
    # 1 mm → 2 steps of 0.5; 0.4 mm → 1 step; the last point kept
    np.testing.assert_allclose(got, [[0, 0, 0], [0.5, 0, 0], [1, 0, 0], [1, 0.4, 0]])


def test_densify_polyline_keeps_vertices_and_bounds_the_step():
    rng = np.random.default_rng(3)
    p = np.cumsum(rng.normal(scale=2.0, size=(12, 3)), axis=0)
    got = densify_polyline(p, 0.3)
    steps = np.linalg.norm(np.diff(got, axis=0), axis=1)
    assert steps.max() <= 0.3 + 1e-12
    # every original vertex is still there, in order
    at = [int(np.argmin(np.linalg.norm(got - q, axis=1))) for q in p]
    np.testing.assert_allclose(got[at], p)
    assert at == sorted(at)


@pytest.mark.parametrize("n", [0, 1])
def test_densify_polyline_of_fewer_than_two_points_is_a_copy(n):
    p = np.ones((n, 3))
    got = densify_polyline(p)
    np.testing.assert_array_equal(got, p)
    assert got is not p


def test_densify_polyline_keeps_repeated_points():
    got = densify_polyline(np.array([[0.0, 0, 0], [0, 0, 0], [0, 0, 1]]), 0.5)
    np.testing.assert_allclose(got, [[0, 0, 0], [0, 0, 0], [0, 0, 0.5], [0, 0, 1]])


# --- sample_surface --------------------------------------------------------------------------------


def test_sample_surface_density_position_and_normals():
    pts, normals = sample_surface(SQUARE_V, SQUARE_F, 0.25)
    # the 4 used vertices plus area / spacing² = 16 face samples
    assert pts.shape == normals.shape == (4 + 16, 3)
    np.testing.assert_array_equal(pts[:4], SQUARE_V)
    assert np.all((pts[:, :2] >= 0) & (pts[:, :2] <= 1)) and np.all(pts[:, 2] == 0)
    np.testing.assert_allclose(normals, np.tile([0.0, 0, 1], (len(pts), 1)))


def test_sample_surface_is_deterministic_and_leaves_out_unused_vertices():
    v = np.vstack([SQUARE_V, [[5.0, 5, 5]]])  # vertex 4 is in no face
    a = sample_surface(v, SQUARE_F, 0.2)
    b = sample_surface(v, SQUARE_F, 0.2)
    np.testing.assert_array_equal(a[0], b[0])
    assert not np.any(np.all(a[0] == [5.0, 5, 5], axis=1))


def test_sample_surface_vertex_normals_are_area_weighted_unit_vectors():
    # a roof of four equal faces, ridge at x = 0: normals (-1, 0, 1)/√2 on the left, (1, 0, 1)/√2 on the right
    v = np.array([[-1.0, 0, 0], [0, 0, 1], [1, 0, 0], [-1, 1, 0], [0, 1, 1], [1, 1, 0]])
    f = np.array([[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4]])
    pts, normals = sample_surface(v, f, 10.0)  # coarse: vertices only
    assert len(pts) == 6
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0)
    # ridge vertex 1 is in one left and two right faces: (-1 + 2, 0, 1 + 2) normalised
    np.testing.assert_allclose(normals[1], np.array([1, 0, 3]) / np.sqrt(10), atol=1e-12)
    np.testing.assert_allclose(normals[0], [-1 / np.sqrt(2), 0, 1 / np.sqrt(2)], atol=1e-12)


def test_sample_surface_of_a_flat_mesh_gives_its_vertices():
    v = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])  # collinear: zero area
    pts, normals = sample_surface(v, np.array([[0, 1, 2]]), 0.1)
    np.testing.assert_array_equal(pts, v)
    assert np.all(np.isfinite(normals))


# --- rotation_matrix -------------------------------------------------------------------------------


def test_rotation_matrix_hand_computed_and_zero():
    np.testing.assert_allclose(rotation_matrix([0, 0, np.pi / 2]), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    np.testing.assert_array_equal(rotation_matrix(np.zeros(3)), np.eye(3))


def test_rotation_matrix_is_proper_and_keeps_its_axis():
    w = np.array([0.3, -1.2, 0.7])
    r = rotation_matrix(w)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-14)
    assert np.linalg.det(r) == pytest.approx(1.0)
    np.testing.assert_allclose(r @ w, w, atol=1e-14)
    angle = np.degrees(np.arccos((np.trace(r) - 1) / 2))
    assert angle == pytest.approx(np.degrees(np.linalg.norm(w)))


# --- umeyama ---------------------------------------------------------------------------------------


def test_umeyama_recovers_a_similarity_exactly():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(30, 3))
    r0, s0, t0 = _random_rotation(rng), 1.7, np.array([3.0, -2, 5])
    dst = s0 * src @ r0.T + t0
    r, s, t = umeyama(src, dst, scale=True)
    np.testing.assert_allclose(r, r0, atol=1e-12)
    assert s == pytest.approx(s0)
    np.testing.assert_allclose(t, t0, atol=1e-12)
    r, s, t = umeyama(src, dst)  # rigid: the scale stays 1
    assert s == 1.0
    np.testing.assert_allclose(r, r0, atol=1e-12)


def test_umeyama_never_returns_a_reflection():
    src = np.array([[1.0, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 0]])
    mirrored = src * [1, 1, -1]
    r, _, _ = umeyama(src, mirrored)
    assert np.linalg.det(r) == pytest.approx(1.0)


def test_umeyama_weights_ignore_zero_weight_outliers():
    rng = np.random.default_rng(2)
    src = rng.normal(size=(20, 3))
    r0 = _random_rotation(rng)
    dst = src @ r0.T + 1.0
    dst[:3] += 50.0  # outliers
    w = np.ones(20)
    w[:3] = 0.0
    r, _, t = umeyama(src, dst, weights=w)
    np.testing.assert_allclose(r, r0, atol=1e-12)
    np.testing.assert_allclose(t, [1.0, 1, 1], atol=1e-12)


def test_umeyama_works_in_two_dimensions():
    a = np.radians(40.0)
    r0 = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    src = np.array([[0.0, 0], [2, 0], [0, 1], [1, 3]])
    r, s, t = umeyama(src, 0.5 * src @ r0.T + [4, -1], scale=True)
    np.testing.assert_allclose(r, r0, atol=1e-12)
    assert s == pytest.approx(0.5)
    np.testing.assert_allclose(t, [4, -1], atol=1e-12)


def test_umeyama_of_coincident_points_keeps_scale_one():
    src = np.ones((4, 3))
    r, s, t = umeyama(src, src + 2.0, scale=True)
    assert s == 1.0
    np.testing.assert_allclose(r @ src[0] + t, src[0] + 2.0)


def test_a_pair_with_float_faces_is_refused_with_what_was_expected():
    from ema_rig.ema_bvh.errors import SettingsError
    from ema_rig.rigging.mesh.pointsets import as_geometry

    with pytest.raises(SettingsError, match="integer faces"):
        as_geometry((np.zeros((4, 3)), np.zeros((2, 3))), "maxilla")
