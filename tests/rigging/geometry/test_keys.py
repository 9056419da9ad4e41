"""Pure keyframe arithmetic behind the coil empties (no bpy needed)."""

from __future__ import annotations

import numpy as np
import pytest

from ema_rig.ema_bvh.axes import quaternion_to_matrix
from ema_rig.rigging.geometry import keys


def test_scene_frames_play_in_real_time():
    t = 2.5 + np.arange(401) / 200.0  # 2 s at 200 Hz, starting at 2.5 s
    frames = keys.scene_frames(t, fps=24, fps_base=1.0, frame_start=1)
    assert frames[0] == 1
    np.testing.assert_allclose(np.diff(frames), 24 / 200)
    assert frames[-1] == pytest.approx(1 + 2.0 * 24)
    ntsc = keys.scene_frames(t, fps=30, fps_base=1.001, frame_start=10)
    assert ntsc[-1] == pytest.approx(10 + 2.0 * 30 / 1.001)
    with pytest.raises(ValueError):
        keys.scene_frames(t, fps=0)


def test_hold_invalid_holds_last_valid_and_fills_leading_gap():
    values = np.arange(6 * 3 * 1, dtype=float).reshape(6, 3, 1)
    valid = np.ones((6, 3), bool)
    valid[:2, 0] = False  # leading gap
    valid[3:5, 1] = False  # gap in the middle
    valid[:, 2] = False  # never valid
    values[~valid] = np.nan
    held = keys.hold_invalid(values, valid)
    assert np.isfinite(held).all()
    np.testing.assert_array_equal(held[:, 0, 0], [6, 6, 6, 9, 12, 15])  # frames 0, 1 take frame 2
    np.testing.assert_array_equal(held[:, 1, 0], [1, 4, 7, 7, 7, 16])  # frames 3, 4 hold frame 2
    np.testing.assert_array_equal(held[:, 2, 0], 0)
    np.testing.assert_array_equal(keys.never_valid(valid), [False, False, True])


def _rotate_z(q: np.ndarray) -> np.ndarray:
    return quaternion_to_matrix(q)[..., :, 2]


def test_swing_quaternion_turns_z_onto_axis_without_twist():
    rng = np.random.default_rng(3)
    n = rng.normal(size=(500, 4, 3))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    q = keys.swing_quaternions(n)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(_rotate_z(q), n, atol=1e-9)
    np.testing.assert_allclose(q[..., 3], 0.0, atol=1e-12)  # rotation axis ⟂ z: no twist about z


def test_swing_quaternion_opposite_axis_and_sign_continuity():
    # An axis sweeping through -Z: the raw swing flips sign there; keys must stay continuous.
    angle = np.linspace(0.5, 2 * np.pi - 0.5, 301)
    n = np.stack([np.sin(angle), np.zeros_like(angle), np.cos(angle)], axis=-1)
    q = keys.swing_quaternions(n)
    np.testing.assert_allclose(_rotate_z(q), n, atol=1e-9)
    assert (np.einsum("fi,fi->f", q[1:], q[:-1]) >= 0).all()
    half = keys.swing_quaternions(np.array([[0.0, 0.0, -1.0]]))
    np.testing.assert_allclose(_rotate_z(half), [[0, 0, -1]], atol=1e-12)


def test_key_coordinates_and_change_points():
    co = keys.key_coordinates(np.array([1.0, 1.5, 2.0]), np.array([0.1, 0.2, 0.3]))
    assert co.dtype == np.float32
    np.testing.assert_allclose(co, [1.0, 0.1, 1.5, 0.2, 2.0, 0.3], rtol=1e-6)
    np.testing.assert_array_equal(keys.change_points(np.array([1, 1, 0, 0, 1])), [0, 2, 4])
    np.testing.assert_array_equal(keys.change_points(np.array([True] * 4)), [0])
    assert keys.change_points(np.array([])).size == 0


def test_recording_metadata_describes_rate_gaps_and_roles():
    from ema_rig.ema_bvh import Recording

    valid = np.ones((10, 2), bool)
    valid[:, 1] = False
    valid[3, 0] = False
    rec = Recording(coils=("T1", "REF"), times=0.5 + np.arange(10) / 100.0, positions=np.zeros((10, 2, 3)),
                    orientations=None, valid=valid, sample_rate=100.0, source="est", meta={"path": "/d/u1.ema"})
    meta = keys.recording_metadata(rec, "u1", {"T1": "tongue_tip"}, 0.001)
    assert meta["file"] == "/d/u1.ema" and meta["source"] == "est"
    assert meta["sample_rate_hz"] == 100.0 and meta["n_frames"] == 10 and meta["time_start_s"] == 0.5
    assert meta["duration_s"] == pytest.approx(0.1)
    assert meta["roles"] == {"T1": "tongue_tip", "REF": ""}
    assert meta["invalid_fraction"] == pytest.approx(11 / 20)
    assert meta["invalid_fraction_per_coil"] == pytest.approx({"T1": 0.1, "REF": 1.0})
    assert meta["never_valid"] == ["REF"] and meta["has_orientation"] is False


def test_the_written_out_cross_product_is_np_cross_to_the_bit():
    """The swing's a × n, written out for speed, gives what np.cross gives, for +Z and for a tilted rest axis."""
    rng = np.random.default_rng(3)
    n = rng.normal(size=(500, 4, 3))
    n[5, 3] = np.nan
    n[7, 2] = (0.0, 0.0, -1.0)  # opposite to the rest axis
    n[9, 1] = 0.0  # no direction
    for rest in ((0.0, 0.0, 1.0), (0.3, -0.2, 0.9)):
        a = np.asarray(rest) / np.linalg.norm(rest)
        with np.errstate(invalid="ignore", divide="ignore"):
            unit = n / np.linalg.norm(n, axis=-1, keepdims=True)
        q = np.empty((*n.shape[:-1], 4))
        q[..., 0] = 1.0 + unit @ a
        q[..., 1:] = np.cross(a, unit)
        norm = np.linalg.norm(q, axis=-1)
        ok = norm > 1e-9
        got = keys.swing_quaternions(n.reshape(1, -1, 3), rest=rest).reshape(q.shape)  # one frame: no sign flips
        expected = q[ok] / norm[ok][:, None]
        np.testing.assert_array_equal(got[ok], expected)




def test_swing_quaternions_in_blocks_of_three_frames(monkeypatch):
    """Worked out block by block, the signs carried across: bit for bit what one block gives."""
    rng = np.random.default_rng(11)
    axes = rng.normal(size=(50, 4, 3))
    axes[10:20] *= -1  # sign flips across block edges
    axes[5, 1] = (0.0, 0.0, -1.0)  # opposite to the rest axis
    axes[7, 2] = np.nan
    monkeypatch.setattr(keys, "_BLOCK_FRAMES", 1 << 40)
    whole = keys.swing_quaternions(axes)
    monkeypatch.setattr(keys, "_BLOCK_FRAMES", 3)
    assert keys.swing_quaternions(axes).tobytes() == whole.tobytes()
