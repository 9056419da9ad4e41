"""Live mode in Blender, from the installed extension: Start/Stop operators, the tick, recording, failures.

The outlet is ``stream_recording`` in a thread of this process (loopback LSL,
a unique stream name); headless Blender runs no timers, so the test calls the
installed module's ``tick`` itself, as the timer would.
"""

from __future__ import annotations

import importlib
import sys
import threading
import uuid

import numpy as np
import pytest

pytestmark = pytest.mark.blender

MODULE = "bl_ext.user_default.ema_rig"


@pytest.fixture
def live(bpy, installed_extension, lsl_loopback):
    return importlib.import_module(f"{MODULE}.rigging.blender.live")


@pytest.fixture
def outlet(shared_data):
    from ema_rig.ema_bvh.live_outlet import replaying
    from ema_rig.ema_bvh.readers import read_recording

    rec = read_recording(shared_data / "ag501/0021.pos").frames(slice(0, 1500))
    name = f"ema-rig-blender-{uuid.uuid4().hex[:10]}"
    with replaying(rec, name, speed=2.0) as thread:
        yield rec, name
    assert not thread.is_alive()


def _start(bpy, name: str, record_path) -> None:
    """Live mode on the test stream with the AG501 role preset, recording to ``record_path``."""
    settings = bpy.context.scene.ema_live
    settings.stream_name, settings.role_preset = name, "ag501-reidy"
    settings.record_path = str(record_path)
    assert bpy.ops.ema.live_start() == {"FINISHED"}


def _ids(bpy) -> dict[str, int]:
    return {k: len(getattr(bpy.data, k)) for k in ("objects", "collections", "meshes", "actions")}


def test_start_tick_stop_drives_the_rig_and_records(bpy, live, outlet, tmp_path):
    rec, name = outlet
    _start(bpy, name, tmp_path / "session.est")
    session = live.active_session()
    assert session.collection.name == f"EMA live {name}"
    tongue = next(ob for ob in bpy.data.objects if ob.get("ema_rig_part") == "tongue")
    coil = session.coils[rec.index("Ch5")]
    assert coil.animation_data is None or coil.animation_data.action is None  # detached while live
    dg = bpy.context.evaluated_depsgraph_get()
    before = np.array(tongue.evaluated_get(dg).data.vertices[0].co)
    shown = 0
    for _ in range(2000):
        shown += live.tick()
        if session.recorder.n_samples >= 1000:
            break
        threading.Event().wait(0.002)
    assert session.shown > 0 and session.latency_ms() is not None
    n = session.recorder.n_samples
    last = session.recorder.recording()
    c = rec.index("Ch5")
    k = np.flatnonzero(last.valid[:, c])[-1]
    np.testing.assert_allclose(np.array(coil.location), last.positions[k, c] * 0.001, atol=1e-6)
    dg = bpy.context.evaluated_depsgraph_get()
    assert np.abs(np.array(tongue.evaluated_get(dg).data.vertices[0].co) - before).max() > 0  # the rig moved
    assert bpy.ops.ema.live_stop() == {"FINISHED"}
    assert live.active_session() is None
    assert coil.animation_data.action is not None  # the coils have their animation back

    from ema_rig.ema_bvh.readers import read_recording

    back = read_recording(tmp_path / "session.est")
    assert back.n_frames >= n and back.coils == rec.coils
    m = back.n_frames
    np.testing.assert_array_equal(back.valid, rec.valid[:m])
    np.testing.assert_allclose(back.positions[back.valid], rec.positions[:m][rec.valid[:m]], rtol=2e-7, atol=1e-5)


def test_start_without_a_stream_reports_one_line_and_changes_nothing(bpy, live):
    settings = bpy.context.scene.ema_live
    settings.stream_name, settings.timeout = f"no-such-{uuid.uuid4().hex[:8]}", 0.3
    before = _ids(bpy)
    with pytest.raises(RuntimeError) as exc:
        bpy.ops.ema.live_start()
    message = str(exc.value).strip()
    assert "not found" in message and len(message.splitlines()) == 1 and "Traceback" not in message
    assert _ids(bpy) == before and live.active_session() is None
    with pytest.raises(RuntimeError):
        bpy.ops.ema.live_stop()  # poll: not running


def test_live_panel_draws(bpy, live, draw_panel):
    panel = sys.modules[f"{MODULE}.addon.panel_live"].EMA_PT_live
    calls = [c[0] for c in draw_panel(panel)]
    assert "operator" in calls


def test_active_recording_is_driven_with_live_head_correction(bpy, live, outlet, shared_data):
    """Bind on an imported recording: its coils follow the stream, head-corrected onto its configuration."""
    rec, name = outlet
    assert bpy.ops.ema.import_recording(filepath=str(shared_data / "ag501/0021.pos")) == {"FINISHED"}
    assert bpy.ops.ema.apply_role_preset(preset="ag501-reidy") == {"FINISHED"}
    assert bpy.ops.ema.build_rig() == {"FINISHED"}
    settings = bpy.context.scene.ema_live
    settings.stream_name, settings.bind, settings.head_correct = name, "RECORDING", "Ch1,Ch2,Ch6"
    objects = len(bpy.data.objects)
    assert bpy.ops.ema.live_start() == {"FINISHED"}
    session = live.active_session()
    assert session.collection.name == "EMA 0021" and not session.built
    assert len(bpy.data.objects) == objects and session.corrector.target is not None
    for _ in range(2000):
        if live.tick() and session.shown >= 20:
            break
        threading.Event().wait(0.002)
    refs = [session.coils[rec.index(c)] for c in ("Ch1", "Ch2", "Ch6")]
    got = np.array([np.array(ob.location) for ob in refs]) / 0.001
    want = np.array([session.corrector.target[c] for c in ("Ch1", "Ch2", "Ch6")])
    assert np.abs(got - want).max() < 2.0  # reference coils stay on the reference configuration (mm)
    done = bpy.ops.ema.live_stop()
    assert done == {"FINISHED"} and refs[0].animation_data.action is not None


def test_loading_a_file_stops_live_mode_and_keeps_the_recording(bpy, live, outlet, tmp_path):
    _, name = outlet
    _start(bpy, name, tmp_path / "cut.est")
    for _ in range(50):
        live.tick()
    bpy.ops.wm.read_homefile(use_empty=True)
    assert live.active_session() is None
    assert (tmp_path / "cut.est").is_file() and not (tmp_path / "cut.est.part").exists()
