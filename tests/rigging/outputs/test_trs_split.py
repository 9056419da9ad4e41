"""The TRS split of sheared poses: hand-computed factors, exactness, continuity through degenerate frames.

(The random round trips and the interpolation check live in tests/rigging/blender/test_export.py.)
Quaternions are (w, x, y, z); scipy's Rotation, scalar-last, is the independent reference.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ema_rig.ema_bvh.errors import SettingsError
from ema_rig.rigging.outputs.trs_split import continuous_quaternions, matrix_to_quaternion, split_shear

H = np.sqrt(0.5)


def _matrices(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of quaternions (..., 4) in (w, x, y, z) order."""
    flat = np.asarray(q).reshape(-1, 4)[:, [1, 2, 3, 0]]
    return Rotation.from_quat(flat).as_matrix().reshape(*np.shape(q)[:-1], 3, 3)


def _compose(loc, q_parent, scale, q_child) -> np.ndarray:
    """``T(loc)·R(q_parent)·S(scale)·R(q_child)`` as (..., 4, 4): what two glTF nodes hold."""
    m = np.zeros((*np.shape(loc)[:-1], 4, 4))
    m[..., :3, :3] = _matrices(q_parent) @ (scale[..., :, None] * _matrices(q_child))
    m[..., :3, 3] = loc
    m[..., 3, 3] = 1.0
    return m


def _affine(lin: np.ndarray, t=(0.0, 0.0, 0.0)) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = lin, t
    return m


def _rz(angle: float) -> np.ndarray:
    return Rotation.from_rotvec([0.0, 0.0, angle]).as_matrix()


def _same_rotation(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.allclose(np.abs(np.sum(a * b, axis=-1)), 1.0, atol=1e-12))


# --- matrix_to_quaternion --------------------------------------------------------------------------


@pytest.mark.parametrize(("rotvec", "expected"), [
    ([0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]),
    ([np.pi / 2, 0.0, 0.0], [H, H, 0.0, 0.0]),
    ([0.0, np.pi / 2, 0.0], [H, 0.0, H, 0.0]),
    ([0.0, 0.0, -np.pi / 2], [H, 0.0, 0.0, -H]),
    ([0.0, np.pi, 0.0], [0.0, 0.0, 1.0, 0.0]),  # half turn: w = 0, the x/y/z branch
    ([np.pi / np.sqrt(2), np.pi / np.sqrt(2), 0.0], [0.0, H, H, 0.0]),
])
def test_matrix_to_quaternion_hand_computed(rotvec, expected):
    q = matrix_to_quaternion(Rotation.from_rotvec(rotvec).as_matrix())
    assert _same_rotation(q, np.array(expected))
    assert np.linalg.norm(q) == pytest.approx(1.0)


def test_matrix_to_quaternion_keeps_leading_axes():
    r = Rotation.from_rotvec(np.random.default_rng(0).normal(size=(6, 3))).as_matrix().reshape(2, 3, 3, 3)
    q = matrix_to_quaternion(r)
    assert q.shape == (2, 3, 4)
    np.testing.assert_allclose(_matrices(q), r, atol=1e-12)


# --- continuous_quaternions ------------------------------------------------------------------------


def test_continuous_quaternions_follows_a_turn_past_a_full_circle():
    angles = np.linspace(0.0, 4 * np.pi, 41)  # two full turns about z
    q = matrix_to_quaternion(np.array([_rz(a) for a in angles]))
    out = continuous_quaternions(q)
    assert (np.sum(out[1:] * out[:-1], axis=1) > 0).all()
    assert _same_rotation(out, q)  # only signs change
    # continuous: the quaternion of a 4π turn is back where it started, via -1 at 2π
    np.testing.assert_allclose(out[20], [-1.0, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(out[-1], out[0], atol=1e-12)


def test_continuous_quaternions_flips_each_bone_on_its_own_and_keeps_the_input():
    q = np.array([[[1.0, 0, 0, 0], [0, 1.0, 0, 0]],
                  [[-1.0, 0, 0, 0], [0, 1.0, 0, 0]],
                  [[1.0, 0, 0, 0], [0, -1.0, 0, 0]]])
    before = q.copy()
    out = continuous_quaternions(q)
    np.testing.assert_array_equal(out[:, 0], [[1, 0, 0, 0]] * 3)
    np.testing.assert_array_equal(out[:, 1], [[0, 1, 0, 0]] * 3)
    np.testing.assert_array_equal(q, before)


# --- split_shear -----------------------------------------------------------------------------------


def test_split_shear_of_a_hand_computed_shear():
    # [[1, 1.5], [0, 1]] has singular values 2 and 1/2 (σ = √(1 + k²/4) ± k/2 for k = 1.5)
    lin = np.array([[1.0, 1.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    a = _affine(lin, [3.0, -2.0, 1.0])[None, None]
    loc, qp, scale, qc = split_shear(a)
    np.testing.assert_array_equal(loc, [[[3.0, -2.0, 1.0]]])
    np.testing.assert_allclose(np.sort(scale[0, 0]), [0.5, 1.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(_compose(loc, qp, scale, qc), a, atol=1e-12)
    # the shear lives in the xy plane: both rotations turn about z only
    for q in (qp, qc):
        np.testing.assert_allclose(q[0, 0, 1:3], 0.0, atol=1e-12)


def test_split_shear_of_a_rigid_pose_is_the_rotation_and_unit_scale():
    r = Rotation.from_rotvec([0.2, -0.4, 0.9]).as_matrix()
    a = _affine(r, [1.0, 2.0, 3.0])[None, None]
    loc, qp, scale, qc = split_shear(a)
    np.testing.assert_allclose(scale, 1.0, atol=1e-12)
    # all singular values agree: the child turn is chosen to stay at the identity of frame 0
    np.testing.assert_allclose(qc[0, 0], [1.0, 0, 0, 0], atol=1e-12)
    assert _same_rotation(qp[0, 0], matrix_to_quaternion(r))
    np.testing.assert_allclose(_compose(loc, qp, scale, qc), a, atol=1e-12)


def test_split_shear_of_a_turning_rigid_bone_keeps_the_child_still():
    # every turn of the child is free when the scales all agree: it stays at frame 0's identity,
    # so the parent alone carries the turn and slerping it between keys is exact
    rotvecs = np.linspace(0.0, 1.0, 10)[:, None] * [0.2, -0.4, 0.9]
    r = Rotation.from_rotvec(rotvecs).as_matrix()
    a = np.array([_affine(m) for m in r])[:, None]
    loc, qp, scale, qc = split_shear(a)
    np.testing.assert_allclose(_compose(loc, qp, scale, qc), a, atol=1e-12)
    np.testing.assert_allclose(qc[:, 0], [[1.0, 0, 0, 0]] * 10, atol=1e-12)
    assert _same_rotation(qp[:, 0], matrix_to_quaternion(r))


def test_split_shear_of_an_axis_scale_keeps_the_axis_order():
    a = _affine(np.diag([1.0, 2.0, 3.0]))[None, None]
    _, qp, scale, qc = split_shear(a)
    np.testing.assert_allclose(scale[0, 0], [1.0, 2.0, 3.0], atol=1e-12)  # not sorted like an SVD
    np.testing.assert_allclose(qp[0, 0], [1.0, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(qc[0, 0], [1.0, 0, 0, 0], atol=1e-12)


def test_split_shear_follows_scales_that_cross():
    # x grows and y shrinks through a frame where they agree: the axes keep their scales, no swap
    f = np.arange(11.0)
    a = np.array([_affine(np.diag([1.0 + 0.1 * k, 2.0 - 0.1 * k, 1.2])) for k in f])[:, None]
    _, qp, scale, qc = split_shear(a)
    np.testing.assert_allclose(scale[:, 0], np.column_stack([1 + 0.1 * f, 2 - 0.1 * f, np.full(11, 1.2)]),
                               atol=1e-12)
    np.testing.assert_allclose(qp[:, 0], [[1.0, 0, 0, 0]] * 11, atol=1e-12)
    np.testing.assert_allclose(qc[:, 0], [[1.0, 0, 0, 0]] * 11, atol=1e-12)


def test_split_shear_keeps_the_free_in_plane_angle_where_two_scales_agree():
    # a turn about z of a pose scaled (2, 2, 1): the xy split is free; it must not wander
    angles = np.linspace(0.0, 3.0, 16)
    a = np.array([_affine(_rz(t) @ np.diag([2.0, 2.0, 1.0]) @ _rz(0.4)) for t in angles])[:, None]
    loc, qp, scale, qc = split_shear(a)
    np.testing.assert_allclose(_compose(loc, qp, scale, qc), a, atol=1e-12)
    np.testing.assert_allclose(scale[:, 0], [[2.0, 2.0, 1.0]] * 16, atol=1e-12)
    np.testing.assert_allclose(qc[:, 0], [[1.0, 0, 0, 0]] * 16, atol=1e-12)  # the child stays at frame 0's
    for f, t in enumerate(angles):  # so the whole turn (t + 0.4) is the parent's
        assert _same_rotation(qp[f, 0], matrix_to_quaternion(_rz(t + 0.4)))


def test_split_shear_is_exact_and_continuous_for_several_bones():
    rng = np.random.default_rng(4)
    n_frames = 30
    rot = Rotation.from_rotvec(np.linspace(0, 1, n_frames)[:, None] * [0.0, 2.5, 5.0]).as_matrix()
    shear = np.eye(3) + np.triu(rng.normal(scale=0.2, size=(3, 3)), 1)
    stretch = np.diag([1.0, 1.3, 0.8])
    a = np.stack([
        np.array([_affine(r @ stretch @ shear, [0.0, k, 0.0]) for k, r in enumerate(rot)]),
        np.array([_affine(stretch) for _ in rot]),  # bone 2 does not move
    ], axis=1)
    before = a.copy()
    loc, qp, scale, qc = split_shear(a)
    assert loc.shape == scale.shape == (n_frames, 2, 3) and qp.shape == qc.shape == (n_frames, 2, 4)
    np.testing.assert_allclose(_compose(loc, qp, scale, qc), a, atol=1e-12)
    np.testing.assert_array_equal(a, before)
    for q in (qp, qc):
        assert (np.sum(q[1:] * q[:-1], axis=-1) > 0).all()
    np.testing.assert_allclose(scale[1:, 0], np.broadcast_to(scale[0, 0], (n_frames - 1, 3)), atol=1e-12)
    np.testing.assert_allclose(qc[1:, 0], np.broadcast_to(qc[0, 0], (n_frames - 1, 4)), atol=1e-12)
    np.testing.assert_allclose(scale[:, 1], [[1.0, 1.3, 0.8]] * n_frames, atol=1e-12)


@pytest.mark.parametrize("lin", [np.diag([1.0, 1.0, 0.0]), np.diag([-1.0, 1.0, 1.0])], ids=["flat", "mirrored"])
def test_split_shear_refuses_poses_without_a_trs_form(lin):
    a = np.stack([np.eye(4), _affine(lin)])[:, None]
    with pytest.raises(SettingsError, match=r"^a bone pose is mirrored or flat \(determinant <= 0\): it cannot"):
        split_shear(a)
