"""Head correction and occlusal alignment: rigid motion removed from positions and coil axes."""

from __future__ import annotations

import numpy as np
import pytest

from ema_rig.ema_bvh import read_recording
from ema_rig.ema_bvh.headcorr import align_occlusal, apply_transform, head_correct, occlusal_frame, rigid_fit
from ema_rig.ema_bvh.recording import Recording
from ema_rig.ema_bvh.synth import synthetic_speaker

SYNTH_REFS = ["ref", "nose", "head_left", "head_right"]


def _rotations(rotvec: np.ndarray) -> np.ndarray:
    """Rotation vectors (F, 3) rad → matrices (F, 3, 3) (Rodrigues)."""
    angle = np.linalg.norm(rotvec, axis=1)
    k = rotvec / np.where(angle > 0, angle, 1.0)[:, None]
    cross = np.zeros((len(angle), 3, 3))
    cross[:, 0, 1], cross[:, 0, 2], cross[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    cross -= cross.transpose(0, 2, 1)
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * cross + (1 - c) * cross @ cross


def _smooth(rng: np.random.Generator, t: np.ndarray, n: int, peak: float) -> np.ndarray:
    """(F, n) smooth random signals (three sines of 0.05-1 Hz), each |value| ≤ peak."""
    f, ph, a = rng.uniform(0.05, 1.0, (3, n)), rng.uniform(0, 2 * np.pi, (3, n)), rng.uniform(0.3, 1, (3, n))
    a *= peak / a.sum(axis=0)
    return sum(a[k] * np.sin(2 * np.pi * f[k] * t[:, None] + ph[k]) for k in range(3))


def _head_motion(t: np.ndarray, seed: int = 1, max_deg: float = 10.0, max_mm: float = 10.0):
    rng = np.random.default_rng(seed)
    rv = _smooth(rng, t, 3, 1.0)
    rv *= np.radians(max_deg) / np.linalg.norm(rv, axis=1).max()
    trans = _smooth(rng, t, 3, 1.0)
    trans *= max_mm / np.linalg.norm(trans, axis=1).max()
    return _rotations(rv), trans


def _move(rec: Recording, rot: np.ndarray, trans: np.ndarray) -> Recording:
    ori = None if rec.orientations is None else np.einsum("fij,fcj->fci", rot, rec.orientations)
    return rec.replace(positions=np.einsum("fij,fcj->fci", rot, rec.positions) + trans[:, None], orientations=ori)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.einsum("...i,...i", a, b)))


def _rigid_residual(moving: np.ndarray, fixed: np.ndarray) -> float:
    """Largest distance (mm) left after the one best rigid transform of ``moving`` onto ``fixed`` (N, 3)."""
    rot, t = rigid_fit(moving[None], fixed, np.ones((1, len(fixed))))
    return float(np.abs(moving @ rot[0].T + t[0] - fixed).max())


@pytest.fixture(scope="module")
def ag501(shared_data):
    """0021.pos, active sockets, plus a virtual reference V rigidly attached to the HL/HR pair.

    The sweep has only two head sensors (HL, HR); normpos already made them still, so a
    point 60 mm above their midpoint moves with the head and completes a non-collinear set.
    """
    rec = read_recording(shared_data / "ag501" / "0021.pos").select([f"Ch{i}" for i in range(1, 9)])
    virtual = 0.5 * (rec.position("Ch1") + rec.position("Ch2")) + (0.0, 0.0, 60.0)
    n = rec.n_frames
    meta = dict(rec.meta)
    meta["extra"] = {k: np.concatenate([v, np.zeros((n, 1))], axis=1) for k, v in rec.extra.items()}
    return rec.replace(
        coils=(*rec.coils, "V"), positions=np.concatenate([rec.positions, virtual[:, None]], axis=1),
        orientations=np.concatenate([rec.orientations, np.tile([0.0, 0.0, 1.0], (n, 1, 1))], axis=1),
        valid=np.concatenate([rec.valid, np.ones((n, 1), bool)], axis=1), meta=meta)


def test_real_sweep_motion_is_removed(ag501):
    rot, trans = _head_motion(ag501.times)
    moved = _move(ag501, rot, trans)
    refs = ["Ch1", "Ch2", "V"]
    assert moved.positions[:, :2].std(axis=0).max() > 2.0  # the motion is really there

    target = {c: np.median(ag501.position(c), axis=0) for c in refs}
    want, got = head_correct(ag501, refs, target=target), head_correct(moved, refs, target=target)
    assert np.abs(got.positions - want.positions).max() <= 0.01
    assert _angle_deg(got.orientations, want.orientations).max() <= 0.01
    # default target: the same head frame up to one fixed rigid transform
    auto_want, auto_got = head_correct(ag501, refs), head_correct(moved, refs)
    assert _rigid_residual(auto_got.positions.reshape(-1, 3), auto_want.positions.reshape(-1, 3)) <= 0.01
    # the head sensors are still after correction, and the data match the (normpos'ed) original
    assert auto_got.positions[:, :2].std(axis=0).max() <= 0.1
    assert np.abs(got.positions - ag501.positions).max() <= 0.1
    step = auto_got.meta["processing"][-1]
    assert step["step"] == "head_correct" and step["invalid_frames"] == 0
    assert step["residual_rms_mm"]["median"] < 0.05
    assert "phi" not in auto_got.extra and "rms" in auto_got.extra  # stale angles dropped, rms kept


def test_synthetic_speaker_recovers_head_frame():
    rec, gt = synthetic_speaker(duration_s=4.0, head_rotation_max_deg=10.0, head_translation_max_mm=10.0)
    assert np.abs(rec.positions - gt.positions_head).max() > 5.0
    target = {c: gt.positions_head[0, rec.index(c)] for c in SYNTH_REFS}
    exact = head_correct(rec, SYNTH_REFS, target=target)
    assert np.abs(exact.positions - gt.positions_head).max() <= 0.01
    assert _angle_deg(exact.orientations, gt.orientations_head).max() <= 0.01
    auto = head_correct(rec, SYNTH_REFS)
    assert _rigid_residual(auto.positions.reshape(-1, 3), gt.positions_head.reshape(-1, 3)) <= 0.01
    frame = head_correct(rec, SYNTH_REFS, target=0)
    np.testing.assert_allclose(frame.positions[0], rec.positions[0], atol=1e-9)


def test_input_is_not_mutated_and_step_is_logged():
    rec, _ = synthetic_speaker(duration_s=0.5)
    before = rec.positions.copy(), rec.orientations.copy(), rec.valid.copy()
    out = head_correct(rec, ",".join(SYNTH_REFS))
    assert out is not rec and "processing" not in rec.meta
    for a, b in zip(before, (rec.positions, rec.orientations, rec.valid), strict=True):
        np.testing.assert_array_equal(a, b)
    assert [s["step"] for s in out.meta["processing"]] == ["head_correct"]


def test_too_few_valid_references_invalidate_the_frame():
    rec, gt = synthetic_speaker(duration_s=1.0, head_rotation_max_deg=8.0)
    valid = rec.valid.copy()
    pos = rec.positions.copy()
    r = [rec.index(c) for c in SYNTH_REFS]
    valid[10:20, r[0]] = False  # one of four missing: three left, still corrected
    valid[30:40, r[0]] = valid[30:40, r[1]] = False  # only two left: frame invalid
    pos[30:40, r[1]] = np.nan
    holey = rec.replace(valid=valid, positions=pos)
    target = {c: gt.positions_head[0, rec.index(c)] for c in SYNTH_REFS}
    out = head_correct(holey, SYNTH_REFS, target=target)
    assert not out.valid[30:40].any() and np.isnan(out.positions[30:40]).all()
    assert out.valid[10:20, r[1]].all()
    keep = out.valid.copy()
    keep[:, r[0]] &= valid[:, r[0]]
    assert np.abs(out.positions[keep] - gt.positions_head[keep]).max() <= 0.01
    assert out.meta["processing"][-1]["invalid_frames"] == 10


def test_reference_errors():
    rec, _ = synthetic_speaker(duration_s=0.2)
    with pytest.raises(ValueError, match="at least 3"):
        head_correct(rec, ["ref", "nose"])
    with pytest.raises(ValueError, match="unknown reference"):
        head_correct(rec, ["ref", "nose", "chin"])
    line = rec.positions.copy()
    line[:, rec.index("head_left")] = 2 * line[:, rec.index("nose")] - line[:, rec.index("ref")]
    with pytest.raises(ValueError, match=r"collinear.*ref.*nose.*head_left|ref.*nose.*head_left.*collinear"):
        head_correct(rec.replace(positions=line), ["ref", "nose", "head_left"])
    with pytest.raises(ValueError, match="target has no position"):
        head_correct(rec, SYNTH_REFS, target={"ref": (0, 0, 0)})


def test_midsagittal_planar_correction(shared_data):
    rec = read_recording(shared_data / "mocha" / "fsew0_001_reconstructed_binary.ema")
    assert rec.dimensions == 2
    rng = np.random.default_rng(3)
    angle = _smooth(rng, rec.times, 1, np.radians(10.0))[:, 0]
    rot = np.zeros((rec.n_frames, 3, 3))
    rot[:, 0, 0] = 1.0
    rot[:, 1, 1] = rot[:, 2, 2] = np.cos(angle)
    rot[:, 2, 1] = np.sin(angle)
    rot[:, 1, 2] = -rot[:, 2, 1]
    trans = np.zeros((rec.n_frames, 3))
    trans[:, 1:] = _smooth(rng, rec.times, 2, 7.0)
    moved = _move(rec, rot, trans)
    target = {"ui": (0.0, 0.0, 0.0), "bn": np.median(rec.position("bn"), axis=0)}
    want, got = head_correct(rec, ["ui", "bn"], target=target), head_correct(moved, ["ui", "bn"], target=target)
    assert np.abs(got.positions - want.positions).max() <= 0.01
    assert np.all(got.positions[..., 0] == 0.0)
    auto = head_correct(moved, ["ui", "bn"])
    assert _rigid_residual(auto.positions.reshape(-1, 3), want.positions.reshape(-1, 3)) <= 0.01
    assert auto.positions[:, rec.index("ui")].std(axis=0).max() < 0.2  # the reference is still
    assert auto.meta["processing"][-1]["planar"] is True
    with pytest.raises(ValueError, match="at least 2"):
        head_correct(rec, ["ui"])


def test_occlusal_frame_axes_and_shared_transform():
    front, left, right = np.array([1.0, 2.0, 3.0]), np.array([25.0, 40.0, 5.0]), np.array([-20.0, 42.0, 8.0])
    m = occlusal_frame(front, left, right)
    out = [m[:3, :3] @ p + m[:3, 3] for p in (front, left, right)]
    np.testing.assert_allclose(out[0], 0.0, atol=1e-12)
    np.testing.assert_allclose([p[2] for p in out], 0.0, atol=1e-12)  # plane z = 0
    mid = 0.5 * (out[1] + out[2])
    assert abs(mid[0]) < 1e-9 and mid[1] > 0  # back is +y
    assert out[1][0] > 0 > out[2][0]  # left is +x
    assert np.linalg.det(m[:3, :3]) == pytest.approx(1.0)

    rec, _ = synthetic_speaker(duration_s=0.3)
    bite = rec.select(["ref", "head_left", "head_right"])
    aligned = align_occlusal(rec, biteplate=bite)
    matrix = np.array(aligned.meta["processing"][-1]["matrix"])
    again = apply_transform(rec, matrix)
    np.testing.assert_allclose(again.positions, aligned.positions, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(aligned.orientations, axis=-1), 1.0, atol=1e-12)
    ref = np.median(aligned.position("ref"), axis=0)
    np.testing.assert_allclose(ref, 0.0, atol=1e-9)
    explicit = align_occlusal(rec, (np.median(rec.position("ref"), axis=0), "head_left", "head_right"))
    np.testing.assert_allclose(explicit.positions, aligned.positions, atol=1e-9)
    with pytest.warns(UserWarning, match="swapped"):
        align_occlusal(rec, ("ref", "head_right", "head_left"))
    with pytest.raises(ValueError, match="rigid"):
        apply_transform(rec, np.diag([2.0, 2.0, 2.0, 1.0]))
    with pytest.raises(ValueError, match="collinear"):
        occlusal_frame(front, front + 1, front + 2)
