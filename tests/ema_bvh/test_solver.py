"""AG500 amplitude model and position solver: TAPADM transcription, Jacobian, synthetic and real trajectories.

Noise model used below: Gaussian amplitude noise with std 1e-3 (amplitude 1 is a
sensor at the centre aligned with T1; the median |amplitude| of the speaker in the
volume is about 0.65, so this is ~0.15 % of a typical amplitude).  It gives about
0.3 mm RMS position error (0.1 mm at 3e-4, 0.9 mm at 3e-3) and a TAPADM rms of 0.7.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from ema_rig.ema_bvh import ag500_track
from ema_rig.ema_bvh.ag500_model import (
    AT,
    H0,
    RK_M,
    TRANSMITTER_AXES,
    TRANSMITTER_POSITIONS_MM,
    forward_amplitudes,
    forward_jacobian,
    normalize_angles,
    scale_factors,
)
from ema_rig.ema_bvh.axes import CARSTENS_TO_CANONICAL, phi_theta_to_axis, to_canonical
from ema_rig.ema_bvh.carstens import read_amplitudes, read_pos
from ema_rig.ema_bvh.carstens_write import write_pos
from ema_rig.ema_bvh.errors import EmaFormatError
from ema_rig.ema_bvh.readers import read_recording
from ema_rig.ema_bvh.solver import load_calibration, solve_amplitude_file, solve_amplitudes, write_amp
from ema_rig.ema_bvh.synth import synthetic_recording

NOISE = 1e-3
BACK = CARSTENS_TO_CANONICAL.T


# ------------------------------------------------------------------ helpers
def _carstens(rec):
    """Positions and axes of a canonical Recording back in Carstens (Autokal) axes."""
    return to_canonical(rec.positions, BACK), to_canonical(rec.orientations, BACK)


def _errors(rec, p, o):
    pos, ax = _carstens(rec)
    dp = np.linalg.norm(pos - p, axis=-1)
    da = np.degrees(np.arccos(np.clip(np.sum(ax * o, axis=-1), -1.0, 1.0)))
    return dp, da


def _synthetic_volume(duration_s=2.0, shift=(0.0, 0.0, 0.0)):
    """Synthetic speaker in Carstens axes, bounding box centred at the AG500 centre (+ shift, mm)."""
    rec = synthetic_recording(duration_s=duration_s)
    p = to_canonical(rec.positions, BACK)
    o = to_canonical(rec.orientations, BACK)
    lo, hi = p.min(axis=(0, 1)), p.max(axis=(0, 1))
    return p - (lo + hi) / 2 + np.asarray(shift), o


def _random_poses(n, seed=0, radius=120.0):
    rng = np.random.default_rng(seed)
    p = rng.uniform(-radius, radius, (n, 3)) / np.sqrt(3)
    o = rng.normal(size=(n, 3))
    return p, o / np.linalg.norm(o, axis=1, keepdims=True)


def _calcamps_literal(p_mm, o, cf=None):
    """TAPADM calcamps.m transcribed step by step (docs/formats.md 4.8), one sample at a time."""
    rk = 0.3375
    s2 = 1 / np.sqrt(2)
    cs = np.array([[0, 0, -1], [0, -1, 0], [-1, 0, 0], [0, 0, 1], [0, 1, 0], [1, 0, 0]], float)
    ms = np.array([[1, 0, 0], [s2, s2, 0], [0, 1, 0], [0, s2, s2], [0, 0, 1], [-s2, 0, s2]])
    at = np.array([[-1 / np.sqrt(3), -s2, -1 / np.sqrt(6)], [1 / np.sqrt(3), -s2, 1 / np.sqrt(6)],
                   [-1 / np.sqrt(3), 0, 2 / np.sqrt(6)]])

    def trans2local(pos, ori, i):
        z = ms[i]
        y = np.cross(cs[i], ms[i])
        y /= np.linalg.norm(y)
        x = np.cross(y, z)
        x /= np.linalg.norm(x)
        rot = np.array([x, y, z])
        return rot @ (pos - rk * cs[i]), rot @ ori

    def kohlrausch(lp):
        rho = np.linalg.norm(lp)
        el = np.arcsin(lp[2] / rho)
        az = np.arctan2(lp[1], lp[0])
        e_r = lp / rho
        e_t = np.array([np.sin(el) * np.cos(az), np.sin(el) * np.sin(az), -np.cos(el)])  # towards lower elevation
        return (2 * np.sin(el) * e_r + np.cos(el) * e_t) / rho**3

    lp0, lo0 = trans2local(np.zeros(3), np.array([1.0, 0, 0]), 0)
    cfk = np.array([1, -1, -1, 1, 1, -1]) / (kohlrausch(lp0) @ lo0)
    cfk = cfk if cf is None else cfk * cf
    out = []
    for pos, ori in zip(p_mm, o, strict=True):
        tp, to = 0.001 * at @ pos, at @ ori
        row = []
        for i in range(6):
            lp, lo = trans2local(tp, to, i)
            row.append(kohlrausch(lp) @ lo * cfk[i])
        out.append(row)
    return np.array(out)


# --------------------------------------------------------------- forward model
def test_sensor_at_tapad_origin_along_t1_reads_one():
    assert H0 == pytest.approx(-1 / RK_M**3)
    t1_axis_autokal = AT.T @ [1.0, 0.0, 0.0]  # TAPAD +x expressed in the Autokal frame
    amps = forward_amplitudes(np.zeros(3), t1_axis_autokal)
    assert amps.shape == (6,) and amps[0] == pytest.approx(1.0, abs=1e-12)
    assert forward_amplitudes(np.zeros(3), -t1_axis_autokal)[0] == pytest.approx(-1.0, abs=1e-12)
    # T1 sits at −RK on TAPAD z: mapped to Autokal it is 337.5 mm from the origin
    assert np.linalg.norm(TRANSMITTER_POSITIONS_MM, axis=1) == pytest.approx([337.5] * 6)


def test_matches_literal_tapadm_transcription():
    p, o = _random_poses(40, seed=3)
    assert np.allclose(forward_amplitudes(p, o), _calcamps_literal(p, o), rtol=1e-10, atol=1e-12)
    cf = np.array([1.1, 0.9, 1.05, 0.97, 1.2, 0.8])
    assert np.allclose(forward_amplitudes(p, o, cf), _calcamps_literal(p, o, cf), rtol=1e-10, atol=1e-12)


def test_model_symmetries():
    p, o = _random_poses(50, seed=4)
    a = forward_amplitudes(p, o)
    assert np.allclose(forward_amplitudes(p, -o), -a)  # odd in the axis: o and −o are distinguishable
    o2 = _random_poses(50, seed=5)[1]
    s = o + 0.5 * o2  # linear in the axis (not only for unit vectors)
    assert np.allclose(forward_amplitudes(p, s), a + 0.5 * forward_amplitudes(p, o2))
    for i in range(6):  # each dipole field is symmetric about its own axis and even in the offset
        t, m = TRANSMITTER_POSITIONS_MM[i], TRANSMITTER_AXES[i]
        angle = 0.7
        k = np.array([[0, -m[2], m[1]], [m[2], 0, -m[0]], [-m[1], m[0], 0]])
        rot = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
        turned = forward_amplitudes((p - t) @ rot.T + t, o @ rot.T)[:, i]
        mirrored = forward_amplitudes(t - (p - t), o)[:, i]
        assert np.allclose(turned, a[:, i]) and np.allclose(mirrored, a[:, i])
    cal = np.linspace(0.5, 1.5, 6)
    assert np.allclose(forward_amplitudes(p, o, cal), a * cal)


def test_jacobian_matches_finite_differences():
    p, o = _random_poses(30, seed=6)
    cal = np.array([[1.0, 0.9, 1.1, 1.0, 0.95, 1.05]])
    amps, jac = forward_jacobian(p, o, cal)
    assert np.allclose(amps, forward_amplitudes(p, o, cal))
    phi, theta = np.degrees(np.arctan2(o[:, 1], o[:, 0])), np.degrees(np.arcsin(o[:, 2]))
    x = np.column_stack([p, phi, theta])
    h = 1e-5

    def f(x):
        return forward_amplitudes(x[:, :3], phi_theta_to_axis(x[:, 3], x[:, 4]), cal)

    fd = np.empty_like(jac)
    for j in range(5):
        dx = np.zeros(5)
        dx[j] = h
        fd[..., j] = (f(x + dx) - f(x - dx)) / (2 * h)
    rel = np.abs(fd - jac).max(axis=(1, 2)) / np.abs(jac).max(axis=(1, 2))
    assert rel.max() < 1e-5


def test_normalize_angles_keeps_the_signed_axis():
    phi, theta = normalize_angles(np.array([190.0, -200.0, 30.0, 10.0]), np.array([10.0, 20.0, 100.0, -95.0]))
    assert np.all((phi > -180) & (phi <= 180)) and np.all((theta >= -90) & (theta <= 90))
    before = phi_theta_to_axis(np.array([190.0, -200.0, 30.0, 10.0]), np.array([10.0, 20.0, 100.0, -95.0]))
    assert np.allclose(phi_theta_to_axis(phi, theta), before)
    assert phi[0] == pytest.approx(-170.0) and phi[1] == pytest.approx(160.0)


# ------------------------------------------------------------ solving: accuracy
@pytest.fixture(scope="module")
def speaker():
    p, o = _synthetic_volume()
    return p, o, forward_amplitudes(p, o)


def test_noise_free_synthetic_speaker(speaker):
    p, o, amps = speaker
    rec = solve_amplitudes(amps)
    assert rec.coils == tuple(f"Ch{i}" for i in range(1, 11)) and rec.sample_rate == 200.0
    assert rec.valid.all()
    dp, da = _errors(rec, p, o)
    assert dp.max() <= 0.01 and da.max() <= 0.01
    # canonical axes exactly as read_pos maps Carstens files
    assert np.allclose(rec.positions, to_canonical(p, CARSTENS_TO_CANONICAL), atol=0.01)
    assert np.nanmax(rec.extra["rms"]) < 0.01 and set(rec.extra) >= {"phi", "theta", "rms", "extra", "status"}


def test_noisy_synthetic_speaker(speaker):
    p, o, amps = speaker
    noisy = amps + np.random.default_rng(1).normal(scale=NOISE, size=amps.shape)
    rec = solve_amplitudes(noisy)
    dp, _ = _errors(rec, p, o)
    rms_err = np.sqrt(np.nanmean(dp**2))
    assert rec.valid.mean() > 0.99
    assert 0.05 < rms_err <= 0.5
    assert 0.2 < np.nanmedian(rec.extra["rms"]) < 2.0  # TAPADM scale: ≈ 1020 × residual norm


@pytest.fixture(scope="module")
def ag501_volume(shared_data):
    rec = read_pos(shared_data / "ag501" / "0021.pos")
    p = to_canonical(rec.positions[:1500, :8], BACK)
    o = to_canonical(rec.orientations[:1500, :8], BACK)
    return p - p.mean(axis=(0, 1)), o


def test_real_ag501_trajectories(ag501_volume):
    p, o = ag501_volume
    amps = forward_amplitudes(p, o)
    rec = solve_amplitudes(amps, sample_rate=250.0)
    dp, da = _errors(rec, p, o)
    assert rec.valid.all() and dp.max() <= 0.01 and da.max() <= 0.01
    noisy = amps + np.random.default_rng(2).normal(scale=NOISE, size=amps.shape)
    dp, _ = _errors(solve_amplitudes(noisy, sample_rate=250.0), p, o)
    assert np.sqrt(np.nanmean(dp**2)) <= 0.5


@pytest.mark.parametrize("shift", [(50.0, -50.0, 35.0), (-55.0, 45.0, -35.0)])
@pytest.mark.parametrize("start", [None, "zeros", "opposite"])
def test_cold_starts_far_from_the_answer(shift, start):
    p, o = _synthetic_volume(duration_s=0.3, shift=shift)
    amps = forward_amplitudes(p, o)
    first = {None: None, "zeros": np.zeros(5), "opposite": np.r_[-2 * np.asarray(shift), 180.0, -45.0]}[start]
    rec = solve_amplitudes(amps, start=first)
    dp, da = _errors(rec, p, o)
    assert rec.valid.all() and dp.max() <= 0.01 and da.max() <= 0.01


def test_small_chunks_and_a_wrong_segment_start_are_repaired(speaker, monkeypatch):
    p, _o, amps = speaker
    k = np.broadcast_to(scale_factors(), (amps.shape[1], 6))
    usable = np.ones(amps.shape[:2], bool)
    real_chain = ag500_track._chain

    def wrong_chain(ch, buf, starts, first):  # plant a plausible but wrong start in segment 1
        real_chain(ch, buf, starts, first)
        s = starts[1]
        buf.p[s, 0] += 15.0
        buf.cost[s, 0] = np.sum((forward_amplitudes(buf.p[s, 0], buf.o[s, 0]) - ch.amps[s, 0]) ** 2)

    monkeypatch.setattr(ag500_track, "_chain", wrong_chain)
    res = ag500_track.track(amps, k, usable, ag500_track.TrackOptions(chunk_frames=150, segment_frames=12))
    assert (res.status == 0).all()
    assert np.linalg.norm(res.p - p, axis=-1).max() <= 0.01


# ------------------------------------------------------------ files and bad input
def test_amp_pos_amp_round_trip(tmp_path, speaker):
    _p, _o, amps = speaker
    amp_file, pos_file = tmp_path / "take.amp", tmp_path / "take.pos"
    write_amp(amp_file, amps)
    back = read_amplitudes(amp_file)
    assert back.amps.shape == (amps.shape[0], 12, 6) and np.allclose(back.amps[:, :10], amps, atol=1e-6)
    rec = solve_amplitude_file(amp_file)
    assert rec.meta["inactive_channels"] == ["Ch11", "Ch12"] and rec.source == "carstens-ag500-amp"
    via_reader = read_recording(amp_file)
    assert np.allclose(via_reader.positions, rec.positions, equal_nan=True)
    write_pos(rec, pos_file, version="ag500")
    pos = read_pos(pos_file)
    assert np.allclose(pos.positions, rec.positions, atol=1e-4, equal_nan=True)
    pos_c, ax_c = _carstens(pos)
    again = forward_amplitudes(pos_c[:, :10], ax_c[:, :10])
    assert np.abs(again - back.amps[:, :10]).max() < 1e-5


def test_garbage_sample_becomes_nan_and_invalid(speaker):
    p, o, amps = speaker
    bad = amps.copy()
    bad[150, 3] = [5.0, -3.0, 10.0, 2.0, 2.0, -7.0]
    rec = solve_amplitudes(bad)
    assert not rec.valid[150, 3] and np.isnan(rec.positions[150, 3]).all()
    assert rec.extra["status"][150, 3] != 0 and rec.extra["extra"][150, 3] <= 0
    others = np.ones(rec.valid.shape, bool)
    others[150, 3] = False
    assert rec.valid[others].all()
    assert _errors(rec, p, o)[0][others].max() <= 0.01


def test_garbage_and_silent_channels_do_not_disturb_the_others(speaker):
    p, o, amps = speaker
    rng = np.random.default_rng(8)
    extra = np.stack([rng.uniform(-1, 1, amps.shape[::2]), rng.normal(scale=1e-3, size=amps.shape[::2])], axis=1)
    rec = solve_amplitudes(np.concatenate([amps, extra], axis=1))
    assert rec.valid[:, :10].all() and _errors(rec.select(rec.coils[:10]), p, o)[0].max() <= 0.01
    assert rec.valid[:, 10].mean() < 0.1  # random vectors: a few fit the 5-parameter model by chance
    assert not rec.valid[:, 11].any() and (rec.extra["status"][:, 11] == 4).all()  # too weak for a sensor


def test_nan_amplitudes_give_invalid_samples(speaker):
    p, o, amps = speaker
    holey = amps.copy()
    holey[100:120, 2] = np.nan
    holey[200, 5, 1] = np.inf
    rec = solve_amplitudes(holey)
    assert not rec.valid[100:120, 2].any() and not rec.valid[200, 5]
    assert rec.extra["status"][100:120, 2].tolist() == [4] * 20
    assert rec.valid.sum() == rec.valid.size - 21
    assert np.nanmax(_errors(rec, p, o)[0]) <= 0.01
    with pytest.raises(ValueError, match="no usable amplitudes"):
        solve_amplitudes(np.full((5, 12, 6), np.nan))


def test_random_amp_bytes_give_a_recording_or_ema_format_error(tmp_path):
    rng = np.random.default_rng(9)
    path = tmp_path / "noise.amp"
    blobs = [rng.integers(0, 256, size=288 * 50, dtype=np.uint8).tobytes(),
             (rng.normal(size=72 * 50) * 1e30).astype("<f4").tobytes(),
             rng.uniform(-1e-3, 1e-3, size=72 * 50).astype("<f4").tobytes()]
    outcomes = []
    for blob in blobs:
        path.write_bytes(blob)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            try:
                rec = read_recording(path)
            except EmaFormatError as exc:
                assert "noise.amp" in str(exc)
                outcomes.append("error")
            else:
                assert rec.valid.mean() < 0.05 and rec.n_frames == 50
                outcomes.append("recording")
    assert outcomes[-1] == "error"  # far too weak for any sensor


def test_bad_amp_size_raises_and_writes_nothing(tmp_path):
    path = tmp_path / "short.amp"
    path.write_bytes(b"\0" * 300)
    with pytest.raises(EmaFormatError, match="288-byte") as info:
        read_amplitudes(path)
    assert info.value.offset == 288
    with pytest.raises(EmaFormatError):
        solve_amplitude_file(path)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["short.amp"]


def test_ag50x_amplitudes_are_read_but_not_solved(tmp_path):
    text = "NumberOfChannels=2\nSamplingFrequencyHz=1250\n"
    text += "".join(f"Calf_Channel_{i}=[ 1 1 1 1 1 1 1 1 1 ]\n" for i in range(2))
    size = 512
    head = f"AG50xDATA_V003\n{size:08d}\n{text}".encode()
    path = tmp_path / "sweep.amp"
    path.write_bytes(head + b"\0" * (size - len(head)) + np.ones((4, 2, 9), "<f4").tobytes())
    assert read_amplitudes(path).amps.shape == (4, 2, 9)
    with pytest.raises(EmaFormatError, match="calcpos"):
        solve_amplitude_file(path)
    with pytest.raises(EmaFormatError, match="geometry"):
        solve_amplitudes(read_amplitudes(path))


def test_calibration_inputs(tmp_path, speaker):
    p, o, _amps = speaker
    cal = np.random.default_rng(7).uniform(0.8, 1.2, (10, 6))
    rec = solve_amplitudes(forward_amplitudes(p, o, cal), cal)
    assert _errors(rec, p, o)[0].max() <= 0.01
    # a 12-row text file (the .amp channels) and an .npy file
    cal12 = np.vstack([cal, np.ones((2, 6))])
    text = tmp_path / "cal.txt"
    text.write_text("# AG500 calibration: 12 rows x 6 factors\n" + "\n".join(" ".join(map(str, r)) for r in cal12))
    np.save(tmp_path / "cal.npy", cal12)
    assert np.allclose(load_calibration(text), cal12) and np.allclose(load_calibration(tmp_path / "cal.npy"), cal12)
    amp_file = tmp_path / "cal.amp"
    write_amp(amp_file, forward_amplitudes(p, o, cal))
    rec = solve_amplitude_file(amp_file, calibration=text)
    assert np.nanmax(_errors(rec.select([f"Ch{i}" for i in range(1, 11)]), p, o)[0]) <= 0.01


def test_bad_calibration_raises_naming_the_shape(tmp_path, speaker):
    amps = speaker[2]
    with pytest.raises(ValueError, match=r"\(10, 6\) or \(6,\)"):
        solve_amplitudes(amps, np.ones((10, 5)))
    with pytest.raises(ValueError, match="non-zero"):
        solve_amplitudes(amps, np.zeros(6))
    bad = tmp_path / "cal.txt"
    bad.write_text("1 1 1 1 1 1\n1 1 1\n")
    with pytest.raises(EmaFormatError, match="6 factors") as info:
        load_calibration(bad)
    assert info.value.line == 2
    rows = tmp_path / "rows.txt"
    rows.write_text("1 1 1 1 1 1\n" * 5)
    amp_file = tmp_path / "x.amp"
    write_amp(amp_file, amps)
    with pytest.raises(EmaFormatError, match=r"\(12, 6\)"):
        solve_amplitude_file(amp_file, calibration=rows)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["cal.txt", "rows.txt", "x.amp"]


def test_write_amp_rejects_bad_shapes_and_writes_nothing(tmp_path):
    with pytest.raises(ValueError, match=r"\(F, C ≤ 12, 6\)"):
        write_amp(tmp_path / "a.amp", np.zeros((3, 13, 6)))
    with pytest.raises(ValueError):
        write_amp(tmp_path / "a.amp", np.zeros((3, 12, 9)))
    assert list(tmp_path.iterdir()) == []
