"""Live EMA over LSL: ``ema-rig stream`` → LiveSource → LiveRecorder, on loopback only.

Every stream gets a unique name (other processes on this machine may run LSL
too); outlets run in a thread or a subprocess and stop by themselves (a stop
event, a sample count, or the end of the recording), each join bounded.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import uuid

import numpy as np
import pytest

from ema_rig.ema_bvh.live import LiveBlock, LiveError, StreamLayout, StreamLost
from ema_rig.ema_bvh.live_inlet import LiveCorrector, LiveRecorder, LiveSource
from ema_rig.ema_bvh.live_outlet import stream_recording
from ema_rig.ema_bvh.readers import read_recording


@pytest.fixture(autouse=True)
def _loopback(lsl_loopback):
    """Every test here talks LSL over loopback only (see conftest.lsl_loopback)."""


def _name() -> str:
    return f"ema-rig-test-{uuid.uuid4().hex[:10]}"


class Outlet:
    """``stream_recording`` in a thread that waits for the inlet; joined (bounded) on exit."""

    def __init__(self, rec, name, **kwargs):
        self.stop = threading.Event()
        self.result: dict = {}

        def run():
            try:
                self.result["pushed"] = stream_recording(rec, name, stop=self.stop, wait_for_consumer=10.0, **kwargs)
            except BaseException as exc:
                self.result["error"] = exc

        self.thread = threading.Thread(target=run, daemon=True)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(15.0)
        assert not self.thread.is_alive()


def _receive(source: LiveSource, n: int, max_idle_pulls: int = 100) -> LiveBlock:
    """Pull until ``n`` samples arrived (or the stream stays silent for max_idle_pulls × 0.1 s)."""
    blocks, got, idle = [], 0, 0
    while got < n and idle < max_idle_pulls:
        block = source.pull(timeout=0.1)
        if block is None:
            idle += 1
            continue
        idle = 0
        blocks.append(block)
        got += len(block)
    return LiveBlock.concat(blocks)


def _same(a: np.ndarray, b: np.ndarray, valid: np.ndarray) -> None:
    np.testing.assert_allclose(a[valid], b[valid], rtol=2e-7, atol=1e-5)


# ----------------------------------------------------------------------------- layout
def test_layout_labels_round_trip_and_units():
    lay = StreamLayout.for_coils(["T1", "T2"], orientation=True)
    assert lay.labels() == ["T1_x", "T1_y", "T1_z", "T1_ox", "T1_oy", "T1_oz",
                            "T2_x", "T2_y", "T2_z", "T2_ox", "T2_oy", "T2_oz"]
    back = StreamLayout.from_labels(lay.labels(), ["millimeters"] * 3 + ["normalized"] * 3 + ["mm"] * 3 + [None] * 3)
    assert back.coils == ("T1", "T2") and np.array_equal(back.position, lay.position)
    cm = StreamLayout.from_labels(["a_x", "a_y", "a_z", "rms"], "cm")
    pos, ori, valid = cm.decode(np.array([[1.0, 2.0, np.nan, 7.0], [1.0, 2.0, 3.0, 7.0]]))
    assert ori is None and valid.tolist() == [[False], [True]] and pos[1, 0].tolist() == [10.0, 20.0, 30.0]


@pytest.mark.parametrize(("labels", "units", "problem"), [
    (["a_x", "a_y"], None, "no channel a_z"),
    (["rms", "gain"], None, "no <coil>_x"),
    (["a_x", "a_y", "a_z"], "furlong", "unknown position unit"),
    (["a_x", "a_y", "a_z", "a_ox", "b_x", "b_y", "b_z"], None, "only some coils"),
])
def test_bad_layouts_say_what_is_wrong(labels, units, problem):
    with pytest.raises(LiveError, match=problem):
        StreamLayout.from_labels(labels, units, source="test stream")


def test_layout_file(tmp_path):
    f = tmp_path / "wave.toml"
    f.write_text('coils = ["S1", "S2"]\norientation = true\nunits = "cm"\n')
    lay = StreamLayout.from_file(f)
    assert lay.coils == ("S1", "S2") and lay.orientation is not None and lay.scale == 10.0
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    with pytest.raises(LiveError, match=r"bad\.json"):
        StreamLayout.from_file(bad)


def test_missing_stream_is_one_clear_error():
    with pytest.raises(LiveError, match="not found within"):
        LiveSource(_name(), timeout=0.3).open()


# ----------------------------------------------------------------------------- stream → source → recorder
def test_every_sample_arrives_in_order_and_the_recording_equals_the_source(shared_data, tmp_path):
    """AG501 at 250 Hz replayed 10× fast and looped to 30 s worth of samples (7500): none lost or changed."""
    rec = read_recording(shared_data / "ag501/0021.pos")
    name, speed, n = _name(), 10.0, 7500
    with Outlet(rec, name, speed=speed, loop=True):
        source = LiveSource(name, timeout=10.0).open()
        assert source.layout.coils == rec.coils and source.layout.orientation is not None
        assert source.sample_rate == pytest.approx(rec.sample_rate * speed)
        recorder = LiveRecorder(tmp_path / "live.est", source.layout.coils, True, source.sample_rate,
                                meta={"name": "live"})
        blocks = []
        while recorder.n_samples < n:
            block = _receive(source, 1, max_idle_pulls=50)
            assert len(block), "the stream went silent"
            blocks.append(block)
            recorder.append(block)
        source.close()
    got = LiveBlock.concat(blocks)
    assert len(got) >= n
    k = np.arange(len(got)) % rec.n_frames
    lap = np.arange(len(got)) // rec.n_frames
    np.testing.assert_array_equal(got.valid, rec.valid[k])
    _same(got.positions, rec.positions[k], got.valid)
    _same(got.orientations, rec.orientations[k], got.valid)
    expected_t = (rec.times[k] - rec.times[0] + lap * rec.duration_s) / speed
    np.testing.assert_allclose(got.times - got.times[0], expected_t, atol=1e-6)
    assert np.all(np.diff(got.times) > 0)

    path = recorder.close()
    assert path is not None and not recorder.journal.exists()
    back = read_recording(path)
    assert back.coils == rec.coils and back.n_frames == len(got)
    np.testing.assert_array_equal(back.valid, got.valid)
    np.testing.assert_array_equal(back.positions[back.valid].astype(np.float32),
                                  got.positions[got.valid].astype(np.float32))  # float32-exact
    np.testing.assert_allclose(back.times, got.times, atol=1e-9, rtol=0)
    assert back.sample_rate == pytest.approx(rec.sample_rate * speed, rel=1e-3)


def test_ema_rig_stream_command_end_to_end(shared_data, tmp_path):
    """The CLI (a subprocess) replays a whole recording; every sample arrives, with its NaN gaps."""
    rec = read_recording(shared_data / "mocha/fsew0_001_reconstructed_binary.ema")
    name = _name()
    cmd = [sys.executable, "-m", "ema_rig.rigging.cli", "stream", str(shared_data / "mocha/fsew0_001_reconstructed_binary.ema"),
           "--name", name, "--speed", "4", "--wait", "20"]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, env=os.environ.copy())
    try:
        source = LiveSource(name, "EMA", timeout=20.0).open()
        got = _receive(source, rec.n_frames)
        source.close()
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    assert proc.returncode == 0, err
    assert f"samples sent: {rec.n_frames}" in err
    assert len(got) == rec.n_frames and got.orientations is None
    np.testing.assert_array_equal(got.valid, rec.valid)
    _same(got.positions, rec.positions, rec.valid)


def test_bad_recording_for_stream_is_one_line(tmp_path):
    bad = tmp_path / "nothing.pos"
    bad.write_bytes(b"\x00" * 10)
    result = subprocess.run([sys.executable, "-m", "ema_rig.rigging.cli", "stream", str(bad)], capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 1
    assert result.stderr.count("\n") == 1 and "nothing.pos" in result.stderr and "Traceback" not in result.stderr


def test_dropped_connection_is_reported_and_recording_resumes(shared_data, tmp_path):
    rec = read_recording(shared_data / "ag501/0021.pos")
    first, second = rec.frames(slice(0, 300)), rec.frames(slice(300, 600))
    name, sid = _name(), f"test-source-{uuid.uuid4().hex[:8]}"
    with Outlet(first, name, speed=10.0, source_id=sid) as out:
        source = LiveSource(name, timeout=10.0).open()
        recorder = LiveRecorder(tmp_path / "resumed.est", source.layout.coils, True, source.sample_rate)
        recorder.append(_receive(source, 300))
        out.thread.join(15.0)
    lost = None
    for _ in range(50):  # the outlet is gone: the next pulls report it
        try:
            source.pull(timeout=0.1)
        except StreamLost as exc:
            lost = exc
            break
    assert lost is not None and "connection lost after 300 samples" in str(lost)
    assert recorder.journal.stat().st_size > 0  # what was received is on disk already
    with Outlet(second, name, speed=10.0, source_id=sid):
        assert any(source.reconnect(2.0) for _ in range(5))
        recorder.append(_receive(source, 300))
        source.close()
    back = read_recording(recorder.close())
    assert back.n_frames == 600
    want = rec.frames(slice(0, 600))
    np.testing.assert_array_equal(back.valid, want.valid)
    _same(back.positions, want.positions, want.valid)


def test_live_head_correction_is_the_file_code(shared_data):
    """Blocks corrected live equal the file pipeline with the same reference configuration."""
    from ema_rig.ema_bvh.headcorr import head_correct

    rec = read_recording(shared_data / "ag501/0021.pos")
    bind = rec.frames(slice(0, 250))
    corr = LiveCorrector(bind, reference="Ch1,Ch2,Ch6", occlusal="Ch1,Ch2,Ch6")
    later = rec.frames(slice(1000, 1100))
    live = corr.apply(LiveBlock.from_recording(later), rec.coils, rec.sample_rate)
    ref = head_correct(later, ["Ch1", "Ch2", "Ch6"], target=corr.target)
    from ema_rig.ema_bvh.headcorr import apply_transform

    ref = apply_transform(ref, corr.matrix)
    np.testing.assert_allclose(live.positions[live.valid], ref.positions[ref.valid], atol=1e-9)
    assert np.allclose(corr.bind.positions[:, 0][corr.bind.valid[:, 0]].std(axis=0), 0, atol=0.5)


def test_recorder_refuses_a_missing_folder(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        LiveRecorder(tmp_path / "no" / "x.est", ["a"], False, 250.0)


def test_ema_rig_record_command(shared_data, tmp_path):
    from ema_rig.rigging.cli import main

    rec = read_recording(shared_data / "mocha/fsew0_001_reconstructed_binary.ema")
    name = _name()
    out = tmp_path / "rec.est"
    with Outlet(rec, name, speed=4.0):
        assert main(["record", str(out), "--name", name, "--duration", "1.5", "--timeout", "10"]) == 0
    back = read_recording(out)
    assert 0 < back.n_frames <= rec.n_frames and back.coils == rec.coils
    np.testing.assert_array_equal(back.valid, rec.valid[: back.n_frames])
