"""Gap filling, low-pass, sign continuity, resampling, the process() pipeline and the ema2bvh flags."""

from __future__ import annotations

import numpy as np
import pytest

from ema_rig.ema_bvh import cli, read_recording
from ema_rig.ema_bvh.bvh import read_bvh
from ema_rig.ema_bvh.processing import (
    fill_gaps,
    lowpass,
    orientation_continuity,
    process,
    reject_rms,
    resample,
    valid_runs,
)
from ema_rig.ema_bvh.recording import Recording
from ema_rig.ema_bvh.synth import synthetic_speaker

RATE = 250.0


def _signal_recording(values: np.ndarray, axes: np.ndarray | None = None, valid: np.ndarray | None = None,
                      rate: float = RATE, rms: np.ndarray | None = None) -> Recording:
    """One coil "c" whose x, y, z all follow ``values`` (F,) mm (y doubled, z negated)."""
    n = len(values)
    pos = np.stack([values, 2 * values, -values], axis=1)[:, None]
    meta = {} if rms is None else {"extra": {"rms": rms[:, None]}}
    return Recording(coils=("c",), times=np.arange(n) / rate, positions=pos,
                     orientations=None if axes is None else axes[:, None],
                     valid=np.ones((n, 1), bool) if valid is None else valid[:, None], sample_rate=rate, meta=meta)


def _turning_axes(t: np.ndarray) -> np.ndarray:
    """Unit axes (F, 3) turning slowly (0.5 Hz) in a tilted plane."""
    a = 0.6 * np.sin(2 * np.pi * 0.5 * t)
    return np.stack([np.cos(a), np.sin(a) * 0.8, np.sin(a) * 0.6], axis=1)


def test_valid_runs():
    assert valid_runs(np.array([1, 1, 0, 1, 0, 0, 1], bool)) == [(0, 2), (3, 4), (6, 7)]
    assert valid_runs(np.zeros(3, bool)) == []


def test_pchip_fills_short_gap_and_leaves_long_and_edge_gaps():
    t = np.arange(500) / RATE
    x = 30 * (t - 1) ** 3 - 5 * (t - 1)  # smooth, cubic-ish, mm
    valid = np.ones(500, bool)
    valid[100:110] = False  # 40 ms: filled
    valid[300:330] = False  # 120 ms: too long
    valid[:5] = False  # touches the start
    rec = _signal_recording(np.where(valid, x, np.nan), axes=_turning_axes(t), valid=valid)
    out = fill_gaps(rec, max_gap_s=0.05)
    assert out.valid[100:110].all()
    assert not out.valid[300:330].any() and not out.valid[:5].any()
    assert np.abs(out.positions[100:110, 0, 0] - x[100:110]).max() < 0.01
    np.testing.assert_allclose(out.positions[100:110, 0, 1], 2 * x[100:110], atol=0.02)
    interp = out.extra["interpolated"]
    assert interp.shape == (500, 1) and interp[100:110].all() and interp.sum() == 10
    np.testing.assert_allclose(np.linalg.norm(out.orientations[out.valid[:, 0], 0], axis=1), 1.0, atol=1e-12)
    ang = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", out.orientations[100:110, 0],
                                                 _turning_axes(t)[100:110]), -1, 1)))
    assert ang.max() < 0.1
    step = out.meta["processing"][-1]
    assert step["filled_samples"] == {"c": 10} and step["gaps_left"] == 2  # too long, and at the start
    assert not rec.valid[100:110].any()  # input untouched


def test_filled_axes_keep_the_sign_before_the_gap():
    t = np.arange(200) / RATE
    axes = _turning_axes(t)
    axes[120:] *= -1  # the device flipped the sign inside the gap
    valid = np.ones(200, bool)
    valid[115:125] = False
    out = fill_gaps(_signal_recording(t, axes=axes, valid=valid), 0.05)
    filled = out.orientations[115:125, 0]
    assert np.all(np.einsum("ij,j->i", filled, axes[114]) > 0.99)


def test_rms_rejection_before_filling():
    t = np.arange(300) / RATE
    rms = np.full(300, 2.0)
    rms[50:53] = 40.0
    rec = _signal_recording(np.sin(2 * np.pi * t), rms=rms)
    rejected = reject_rms(rec, 10.0)
    assert not rejected.valid[50:53].any() and rejected.valid.sum() == 297
    out = fill_gaps(rec, 0.05, rms_max=10.0)
    assert out.valid.all() and out.extra["interpolated"][50:53].all()
    assert [s["step"] for s in out.meta["processing"]] == ["reject_rms", "fill_gaps"]
    with pytest.raises(ValueError, match="no rms"):
        reject_rms(_signal_recording(t), 5.0)


def _gain_and_lag(freq: float, cutoff: float = 20.0) -> tuple[float, int]:
    t = np.arange(2000) / RATE
    x = np.sin(2 * np.pi * freq * t)
    y = lowpass(_signal_recording(x), cutoff).positions[:, 0, 0]
    core = slice(250, -250)
    gain = np.std(y[core]) / np.std(x[core])
    lags = np.arange(-10, 11)
    xc = [np.dot(x[core], np.roll(y, -k)[core]) for k in lags]
    return float(gain), int(lags[int(np.argmax(xc))])


def test_lowpass_is_zero_phase_and_attenuates():
    gain5, lag5 = _gain_and_lag(5.0)
    gain40, _ = _gain_and_lag(40.0)
    assert lag5 == 0
    assert 0.99 < gain5 <= 1.001
    assert gain40 < 0.01  # two passes of a 5th-order Butterworth: about -60 dB one octave above the cutoff


def test_lowpass_does_not_leak_across_gaps_and_keeps_axes_unit():
    t = np.arange(1000) / RATE
    x = np.sin(2 * np.pi * 3 * t)
    x[510:] += 100.0  # a 100 mm step on the far side of a gap
    valid = np.ones(1000, bool)
    valid[500:510] = False
    axes = _turning_axes(t)
    axes[::7] *= -1  # reported signs jump around
    rec = _signal_recording(x, axes=axes, valid=valid)
    out = lowpass(rec, 20.0)
    ref = lowpass(rec.frames(slice(0, 500)), 20.0)  # the first run alone
    np.testing.assert_allclose(out.positions[:500], ref.positions, atol=1e-9)
    assert np.abs(out.positions[:500, 0, 0] - x[:500]).max() < 0.01
    np.testing.assert_allclose(np.linalg.norm(out.orientations[valid, 0], axis=1), 1.0, atol=1e-12)
    np.testing.assert_array_equal(np.sign(np.einsum("ij,ij->i", out.orientations[valid, 0], axes[valid])), 1.0)
    short = np.ones(1000, bool)
    short[10:990] = False
    kept = lowpass(_signal_recording(x, valid=short), 20.0)
    np.testing.assert_array_equal(kept.positions[:10], _signal_recording(x).positions[:10])
    assert kept.meta["processing"][-1]["unfiltered_short_runs"] == 2
    with pytest.raises(ValueError, match="Nyquist"):
        lowpass(rec, 125.0)


def test_orientation_continuity_removes_artificial_flips():
    t = np.arange(400) / RATE
    axes = _turning_axes(t)
    flipped = axes.copy()
    flip_at = [50, 51, 52, 200, 333]
    sign = np.ones(400)
    for k in flip_at:
        sign[k:] *= -1
    flipped *= sign[:, None]
    valid = np.ones(400, bool)
    valid[195:205] = False  # a flip hidden in a gap is still undone
    out = orientation_continuity(_signal_recording(t, axes=flipped, valid=valid))
    np.testing.assert_allclose(out.orientations[valid, 0], axes[valid], atol=1e-12)
    assert out.meta["processing"][-1]["flips"] == {"c": len(flip_at)}


def test_resample_250_to_200_keeps_a_slow_signal():
    t = np.arange(1250) / RATE
    x = 10 * np.sin(2 * np.pi * 2 * t) + 3 * np.cos(2 * np.pi * 0.7 * t)
    valid = np.ones(1250, bool)
    valid[600:610] = False
    rms = np.linspace(1, 5, 1250)
    rec = _signal_recording(x, axes=_turning_axes(t), valid=valid, rms=rms)
    out = resample(rec, 200.0)
    assert out.sample_rate == 200.0 and out.n_frames == 1000
    np.testing.assert_allclose(np.diff(out.times), 0.005)
    tq = out.times
    want = 10 * np.sin(2 * np.pi * 2 * tq) + 3 * np.cos(2 * np.pi * 0.7 * tq)
    inner = out.valid[:, 0] & (tq > 0.1) & (tq < 4.9) & (np.abs(tq - 2.42) > 0.1)
    assert np.abs(out.positions[inner, 0, 0] - want[inner]).max() < 0.01
    gap = (tq > 599 / RATE) & (tq < 610 / RATE)
    assert not out.valid[gap, 0].any() and out.valid[~gap, 0].all()
    np.testing.assert_allclose(np.linalg.norm(out.orientations[out.valid[:, 0], 0], axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(out.extra["rms"][:, 0], np.interp(tq, t, rms), atol=1e-9)
    assert out.meta["processing"][-1]["antialias_hz"] == pytest.approx(80.0)
    up = resample(rec, 500.0)
    assert up.n_frames == 2499 and up.meta["processing"][-1]["antialias_hz"] is None


def test_process_pipeline_order_and_identity():
    rec = synthetic_speaker(duration_s=1.0, head_rotation_max_deg=6.0, dropouts=True)[0]
    assert rec.valid.mean() < 0.99
    out = process(rec, head_correct="ref,nose,head_left,head_right", max_gap_s=0.1, filter_hz=20.0,
                  resample_hz=100.0)
    assert [s["step"] for s in out.meta["processing"]] == [
        "orientation_continuity", "head_correct", "fill_gaps", "lowpass", "lowpass", "resample"]
    assert out.meta["processing"][-2]["cutoff_hz"] == pytest.approx(40.0)  # anti-alias at 0.4 x 100 Hz
    assert out.valid.all()  # the short dropouts were filled before filtering and resampling
    assert out.sample_rate == 100.0
    plain = process(rec, continuity=False)
    assert plain is not rec
    np.testing.assert_array_equal(plain.positions, rec.positions)


def test_cli_flags_end_to_end(tmp_path, shared_data, capsys):
    src = shared_data / "ag501" / "0021.pos"
    out = tmp_path / "out.bvh"
    assert cli.main([str(src), "-o", str(out), "--head-correct", "Ch1,Ch2,Ch3", "--filter", "20"]) == 0
    bvh = read_bvh(out)
    raw = read_recording(src)
    assert bvh.coils == tuple(f"Ch{i}" for i in range(1, 9)) and bvh.n_frames == raw.n_frames
    want = process(raw, head_correct=["Ch1", "Ch2", "Ch3"], filter_hz=20.0)
    np.testing.assert_allclose(bvh.positions, want.positions[:, :8], atol=2e-3)
    assert not np.allclose(bvh.positions, raw.positions[:, :8], atol=0.5)  # it was really processed

    bad = tmp_path / "bad.bvh"
    assert cli.main([str(src), "-o", str(bad), "--head-correct", "Ch1,Ch2"]) == 1
    assert "at least 3" in capsys.readouterr().err and not bad.exists()


def test_cli_synthetic_head_correction_recovers_head_frame(tmp_path):
    from ema_rig.ema_bvh.headcorr import rigid_fit

    out = tmp_path / "speaker.bvh"
    assert cli.main(["--synthetic", "-o", str(out), "--head-correct", "ref,nose,head_left,head_right"]) == 0
    got = read_bvh(out).positions.reshape(-1, 3)
    _, gt = synthetic_speaker()
    want = gt.positions_head.reshape(-1, 3)
    assert np.abs(got - want).max() > 0.5  # the synthetic head moves, so a plain copy would fail
    rot, t = rigid_fit(got[None], want, np.ones((1, len(want))))
    assert np.abs(got @ rot[0].T + t[0] - want).max() <= 0.01
    slow = tmp_path / "slow.bvh"
    assert cli.main(["--synthetic", "-o", str(slow), "--resample", "100", "--max-gap", "0.05"]) == 0
    assert read_bvh(slow).sample_rate == pytest.approx(100.0)


def test_help_lists_the_processing_flags(capsys):
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    text = capsys.readouterr().out
    for flag in ("--head-correct", "--max-gap", "--rms-max", "--filter", "--resample", "--occlusal"):
        assert flag in text


@pytest.fixture
def import_operator(bpy):
    """The recording import operator, registered for the test unless an installed extension has it."""
    from ema_rig.addon import ops_import

    cls = ops_import.EMA_OT_import_recording
    own = "import_recording" not in dir(bpy.ops.ema)
    if own:
        bpy.utils.register_class(cls)
    yield bpy.ops.ema.import_recording
    if own:
        bpy.utils.unregister_class(cls)


@pytest.mark.blender
def test_import_operator_runs_the_pipeline(bpy, import_operator, shared_data):
    from ema_rig.rigging.blender.coils import find_coils

    src = shared_data / "ag501" / "0021.pos"
    assert import_operator(filepath=str(src), head_correct="Ch1,Ch2,Ch3", filter_hz=20.0,
                           resample_hz=125.0) == {"FINISHED"}
    want = process(read_recording(src), head_correct="Ch1,Ch2,Ch3", filter_hz=20.0, resample_hz=125.0)
    coil = find_coils(bpy.data.collections["EMA 0021"])["Ch5"]
    bpy.context.scene.frame_set(1)
    np.testing.assert_allclose(coil.matrix_world.translation, want.positions[0, 4] * 0.001, atol=1e-6)
    before = len(bpy.data.objects)
    with pytest.raises(RuntimeError, match="at least 3"):
        import_operator(filepath=str(src), head_correct="Ch1,Ch2")
    assert len(bpy.data.objects) == before
