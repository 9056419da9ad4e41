"""The built-in synthetic speaker: determinism, anatomy, rigid jaw and head, tongue curve, audio."""

from __future__ import annotations

import wave

import numpy as np
import pytest

from ema_rig.ema_bvh import Recording
from ema_rig.ema_bvh.synth import (
    COILS,
    GroundTruth,
    SyntheticSpeaker,
    synthetic_ground_truth,
    synthetic_recording,
    synthetic_speaker,
)
from ema_rig.ema_bvh.synth_audio import synthetic_audio, write_wav

REFS = ("ref", "nose", "head_left", "head_right")


@pytest.fixture(scope="module")
def demo() -> tuple[Recording, GroundTruth]:
    return synthetic_speaker()


@pytest.fixture(scope="module")
def long_truth() -> GroundTruth:
    return synthetic_ground_truth(duration_s=40.0, seed=5)


def _polyline_distance(points: np.ndarray, curve: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance of each point (K, 3) to a polyline (N, 3), and the direction of the nearest segment."""
    a, b = curve[:-1], curve[1:]
    ab = b - a
    s = np.clip(np.einsum("kni,ni->kn", points[:, None] - a, ab) / np.einsum("ni,ni->n", ab, ab), 0, 1)
    nearest = a + s[..., None] * ab
    d = np.linalg.norm(points[:, None] - nearest, axis=-1)
    seg = d.argmin(axis=1)
    return d.min(axis=1), ab[seg] / np.linalg.norm(ab[seg], axis=1, keepdims=True)


# ---------------------------------------------------------------------------- determinism, shapes
def test_same_seed_same_arrays_and_different_seed_differs():
    a, b, c = synthetic_recording(seed=3), synthetic_recording(seed=3), synthetic_recording(seed=4)
    for name in ("times", "positions", "orientations", "valid"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert np.abs(a.positions - c.positions).max() > 1.0
    assert a.meta == {"synthetic": True, "seed": 3, "units": "mm", "name": "synthetic"}


def test_shorter_recording_is_a_prefix_of_a_longer_one():
    short, long = synthetic_recording(duration_s=2.0, seed=9), synthetic_recording(duration_s=7.0, seed=9)
    np.testing.assert_allclose(long.positions[: short.n_frames], short.positions, atol=1e-9)


def test_shapes_dtypes_and_metadata(demo):
    rec, gt = demo
    f = 600
    assert rec.coils == COILS and rec.source == "synthetic" and rec.sample_rate == 200.0
    assert rec.positions.shape == rec.orientations.shape == (f, 10, 3)
    assert rec.positions.dtype == rec.orientations.dtype == np.float64
    assert rec.valid.shape == (f, 10) and rec.valid.dtype == np.bool_ and rec.valid.all()
    np.testing.assert_array_equal(rec.times, np.arange(f) / 200.0)
    assert rec.duration_s == pytest.approx(3.0)
    assert gt.positions_head.shape == gt.orientations_head.shape == (f, 10, 3)
    assert gt.head_rotation.shape == (f, 3, 3) and gt.head_translation.shape == (f, 3)
    assert gt.jaw_angle_deg.shape == (f,)
    np.testing.assert_array_equal(gt.hinge_axis, [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(gt.hinge_point, [0.0, 75.0, -10.0])
    other = synthetic_recording(sample_rate=500.0, duration_s=1.5)
    assert other.n_frames == 750 and other.sample_rate == 500.0


def test_bad_parameters_are_rejected():
    for bad in ({"sample_rate": 0}, {"duration_s": -1}, {"noise_mm": -0.1}, {"jaw_max_deg": 90},
                {"hinge_mm": (0.0, 75.0)}, {"sample_rate": float("nan")}):
        with pytest.raises(ValueError):
            SyntheticSpeaker(**bad)
    with pytest.raises(TypeError):
        synthetic_recording(no_such_parameter=1)


# ----------------------------------------------------------------------------------------- anatomy
def test_anatomy_in_canonical_axes(demo, long_truth):
    rec, _ = demo
    mean_y = {c: np.nanmean(rec.position(c)[:, 1]) for c in ("T1", "T2", "T3")}
    assert 5 < mean_y["T1"] < 16 and 22 < mean_y["T2"] < 33 and 40 < mean_y["T3"] < 52
    assert mean_y["T1"] < mean_y["T2"] < mean_y["T3"]
    ph = long_truth.positions_head
    idx = {c: i for i, c in enumerate(long_truth.coils)}
    assert (ph[:, idx["upperlip"], 2] > ph[:, idx["lowerlip"], 2]).all()
    assert (ph[:, idx["upperlip"], 1] < 0).all() and (ph[:, idx["lowerlip"], 1] < 0).all()
    assert rec.position("head_left")[:, 0].min() > 50 and rec.position("head_right")[:, 0].max() < -50
    assert rec.position("nose")[:, 2].min() > 50
    np.testing.assert_allclose(ph[:, idx["ref"]], 0.0, atol=1e-12)
    assert np.abs(ph[:, :3, 0]).max() <= 2.0  # small lateral deviation of the tongue
    jaw_z = np.nanmean(rec.position("jaw")[:, 2])
    assert -30 < jaw_z < -12  # MOCHA's lower incisor is about 21 mm below the upper one


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tongue_between_palate_and_jaw(seed):
    gt = synthetic_ground_truth(duration_s=20.0, seed=seed)
    ph = gt.positions_head
    for c in range(3):
        palate_z = np.interp(ph[:, c, 1], gt.palate[:, 1], gt.palate[:, 2])
        assert (ph[:, c, 2] < palate_z - 1.0).all(), gt.coils[c]
        assert (ph[:, c, 2] > ph[:, gt.coils.index("jaw"), 2]).all(), gt.coils[c]


def test_tongue_coil_spacing(long_truth):
    ph = long_truth.positions_head
    for a, b in ((0, 1), (1, 2)):
        gap = np.linalg.norm(ph[:, a] - ph[:, b], axis=1)
        assert 10 <= gap.min() and gap.max() <= 25


def test_motion_amplitudes_and_rhythm(long_truth):
    ph, jaw = long_truth.positions_head, long_truth.jaw_angle_deg
    assert 0 <= jaw.min() and jaw.max() <= 12.0 and jaw.max() > 8.0
    for c in range(3):
        assert 5 <= np.ptp(ph[:, c, 2]) <= 30
    spectrum = np.abs(np.fft.rfft(jaw - jaw.mean()))
    freq = np.fft.rfftfreq(len(jaw), 1 / 200.0)
    assert 2.0 <= freq[spectrum.argmax()] <= 8.0


def test_orientations_are_unit_vectors(demo):
    rec, gt = demo
    np.testing.assert_allclose(np.linalg.norm(rec.orientations, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(gt.orientations_head, axis=-1), 1.0, atol=1e-12)
    tongue_up = gt.orientations_head[:, :3, 2]
    assert (tongue_up.mean(axis=0) > 0.5).all()  # roughly the upward surface normal


# ------------------------------------------------------------------------------------------ jaw
def test_jaw_is_a_rigid_rotation_about_the_hinge(long_truth):
    gt = long_truth
    jaw = gt.positions_head[:, gt.coils.index("jaw")]
    rel = jaw - gt.hinge_point
    assert np.linalg.norm(rel, axis=1).std() < 1e-9
    np.testing.assert_allclose(rel[:, 0], rel[0, 0], atol=1e-12)  # rotation about x keeps x
    angle = np.degrees(np.unwrap(np.arctan2(rel[:, 2], rel[:, 1])))
    # canonical x points to the subject's left: a positive angle about it lowers the incisor
    np.testing.assert_allclose(angle - angle[0], gt.jaw_angle_deg - gt.jaw_angle_deg[0], atol=1e-9)
    assert np.corrcoef(gt.jaw_angle_deg, jaw[:, 2])[0, 1] < -0.99
    assert np.corrcoef(gt.jaw_angle_deg, jaw[:, 1])[0, 1] > 0.9  # opening moves it slightly back
    rest = np.einsum("fji,fj->fi", gt.jaw_rotation, rel)  # undo the jaw rotation: a fixed point
    np.testing.assert_allclose(rest, np.broadcast_to(rest[0], rest.shape), atol=1e-9)


def test_hinge_parameter_moves_the_pivot():
    gt = synthetic_ground_truth(hinge_mm=(0.0, 85.0, 5.0), duration_s=2.0)
    rel = gt.positions_head[:, gt.coils.index("jaw")] - [0.0, 85.0, 5.0]
    assert np.linalg.norm(rel, axis=1).std() < 1e-9


# ------------------------------------------------------------------------------------ tongue curve
def test_tongue_coils_lie_on_the_ground_truth_curve(demo):
    rec, gt = demo
    frames = np.arange(0, rec.n_frames, 7)
    curves = gt.tongue_curve(frames, n_points=512)  # dense: the chord error is then ~1e-4 mm
    assert curves.shape == (len(frames), 512, 3)
    assert gt.tongue_curve(5).shape == (64, 3)
    assert (curves[:, 0, 1] > curves[:, -1, 1]).all()  # root (back) first, tip last
    world_curves = gt.tongue_curve(frames, world=True)
    for k, f in enumerate(frames):
        d, direction = _polyline_distance(gt.positions_head[f, :3], curves[k])
        assert d.max() < 0.005  # exactly on the surface (the rig tests allow 0.5 mm)
        assert np.abs(np.einsum("ki,ki->k", direction, gt.orientations_head[f, :3])).max() < 0.05
        assert _polyline_distance(rec.positions[f, :3], world_curves[k])[0].max() < 0.5


# ----------------------------------------------------------------------------------- head motion
def test_head_motion_is_bounded_and_rigid(long_truth):
    gt = long_truth
    rot, trans = gt.head_rotation, gt.head_translation
    np.testing.assert_allclose(rot @ rot.transpose(0, 2, 1), np.broadcast_to(np.eye(3), rot.shape), atol=1e-12)
    angle = np.degrees(np.arccos(np.clip((np.trace(rot, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    assert 0.2 < angle.max() <= 2.0 and 0.2 < np.linalg.norm(trans, axis=1).max() <= 2.0
    world = gt.positions_world
    idx = [gt.coils.index(c) for c in REFS]
    for i in idx:
        for j in idx:
            if i < j:
                assert np.linalg.norm(world[:, i] - world[:, j], axis=1).std() < 1e-9
    assert np.abs(world[:, idx[0]]).max() > 0.1  # the references really move
    back = np.einsum("fji,fcj->fci", rot, world - trans[:, None])
    np.testing.assert_allclose(back, gt.positions_head, atol=1e-9)


def test_recording_is_the_ground_truth_in_world_axes(demo):
    rec, gt = demo
    np.testing.assert_allclose(rec.positions, gt.positions_world, atol=1e-12)
    np.testing.assert_allclose(rec.orientations, gt.to_world(gt.orientations_head, vectors=True), atol=1e-12)
    np.testing.assert_allclose(gt.to_world(gt.positions_head[7], 7), rec.positions[7], atol=1e-12)
    still_rec, still_gt = synthetic_speaker(head_motion=False)
    np.testing.assert_array_equal(still_rec.positions, still_gt.positions_head)


# ---------------------------------------------------------------------------- noise and dropouts
def test_noise_has_the_requested_size():
    rec, gt = synthetic_speaker(noise_mm=0.5, orientation_noise_deg=1.0, duration_s=5.0)
    assert (rec.positions - gt.positions_world).std() == pytest.approx(0.5, rel=0.05)
    np.testing.assert_allclose(np.linalg.norm(rec.orientations, axis=-1), 1.0, atol=1e-12)


def test_dropouts_are_short_gaps_on_tongue_coils():
    rec, gt = synthetic_speaker(dropouts=True, duration_s=6.0, seed=2)
    np.testing.assert_array_equal(rec.valid, ~gt.dropout)
    assert rec.valid[:, 3:].all() and not rec.valid[:, :3].all()
    assert np.isnan(rec.positions[~rec.valid]).all() and np.isnan(rec.orientations[~rec.valid]).all()
    assert np.isfinite(rec.positions[rec.valid]).all()
    for c in range(3):
        invalid = np.concatenate([[0], (~rec.valid[:, c]).astype(int), [0]])
        starts, ends = np.flatnonzero(np.diff(invalid) == 1), np.flatnonzero(np.diff(invalid) == -1)
        assert len(starts) >= 1 and ((ends - starts) / rec.sample_rate).max() <= 0.3
        assert rec.valid[0, c] and rec.valid[-1, c]


# --------------------------------------------------------------------------------------- audio
def test_audio_follows_the_jaw_and_round_trips_through_wav(tmp_path, demo):
    rec, gt = demo
    audio = synthetic_audio(gt)
    assert audio.dtype == np.float32 and audio.shape == (48000,)
    assert np.abs(audio).max() <= 1.0 and np.abs(audio).max() > 0.1
    np.testing.assert_array_equal(audio, synthetic_audio(SyntheticSpeaker()))
    rms = np.sqrt((audio.astype(np.float64).reshape(600, 80) ** 2).mean(axis=1))  # per EMA frame
    assert np.corrcoef(rms, gt.jaw_angle_deg)[0, 1] > 0.5
    from_rec = synthetic_audio(rec, sample_rate=8000)
    assert from_rec.shape == (24000,) and np.abs(from_rec).max() > 0.1

    path = write_wav(tmp_path / "out" / "demo.wav", audio, 16000)
    assert [p.name for p in path.parent.iterdir()] == ["demo.wav"]
    with wave.open(str(path), "rb") as wav:
        assert (wav.getnchannels(), wav.getsampwidth(), wav.getframerate()) == (1, 2, 16000)
        assert wav.getnframes() == len(audio)
        back = np.frombuffer(wav.readframes(wav.getnframes()), dtype="<i2") / 32767.0
    np.testing.assert_allclose(back, audio, atol=1.0 / 32767)
    with pytest.raises(ValueError):
        write_wav(tmp_path / "bad.wav", audio, 0)
    assert not (tmp_path / "bad.wav").exists()


# ----------------------------------------------------------------------------------------- speed
@pytest.mark.slow
def test_one_hour_at_200_hz_generates_in_bulk():
    """Bulk generation gives the whole hour (its speed: benchmarks/bench_formats.py)."""
    rec = synthetic_recording(duration_s=3600.0)
    assert rec.positions.shape == (720_000, 10, 3) and rec.valid.all()
