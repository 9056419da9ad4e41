"""The data strip under the video: rows parsed and drawn once, a cursor that follows the frame's time."""

from __future__ import annotations

import numpy as np
import pytest

from ema_rig.ema_bvh.labels import Label
from ema_rig.ema_bvh.synth import synthetic_speaker
from ema_rig.ema_bvh.synth_audio import synthetic_audio, write_wav
from ema_rig.rigging.outputs.strip import draw_strip, parse_strip

pytest.importorskip("matplotlib")


@pytest.fixture(scope="module")
def speaker(tmp_path_factory):
    rec, truth = synthetic_speaker(duration_s=1.0)
    wav = write_wav(tmp_path_factory.mktemp("strip") / "s.wav", synthetic_audio(truth, 16000), 16000)
    return rec, wav


def _png(path) -> np.ndarray:
    from matplotlib.image import imread

    return imread(str(path))


def test_parse_strip_orders_and_checks(speaker):
    rec, _ = speaker
    assert parse_strip("T1.z, waveform ,jaw", rec.coils) == ["waveform", "T1.z", "jaw"]
    assert parse_strip(["spectrogram", "T1.speed", "upperlip-lowerlip"], rec.coils)[0] == "spectrogram"
    with pytest.raises(ValueError, match="no coil"):
        parse_strip("waveform,T9.z", rec.coils)
    with pytest.raises(ValueError, match="one of"):
        parse_strip("waveform,spectrogram", rec.coils)
    with pytest.raises(ValueError, match="empty"):
        parse_strip(" , ", rec.coils)


@pytest.mark.parametrize("audio", ["waveform", "spectrogram"])
def test_draw_strip_size_and_time_axis(speaker, tmp_path, audio):
    rec, wav = speaker
    labs = [Label(0.0, 0.5, "ta"), Label(0.5, 1.0, "ka")]
    img = draw_strip(rec, [audio, "T1.z", "jaw"], tmp_path / "s.png", (320, 160), wav=wav, labels=labs,
                     t_range=(0.0, 0.96))
    px = _png(img.path)
    assert px.shape[:2] == (160, 320)
    assert img.x_of(0.0) == img.x0_px < img.x_of(0.48) < img.x_of(0.96) == img.x1_px <= 320
    assert img.x_of(0.48) == pytest.approx(0.5 * (img.x0_px + img.x1_px))
    assert (px[..., :3].min(axis=2) < 0.5).mean() > 0.02  # something is drawn
    no_audio = draw_strip(rec, [audio, "T1.z"], tmp_path / "n.png", (320, 100))  # no sound: the row is left out
    assert _png(no_audio.path).shape[:2] == (100, 320)


def test_strip_under_the_video_with_moving_cursor(speaker, tmp_path):
    pytest.importorskip("bpy")
    from ema_rig.rigging.blender.render import render_still, set_fps, setup_render
    from ema_rig.rigging.blender.render_tracks import add_audio, add_data_strip
    from ema_rig.rigging.blender.scene import build_scene, new_scene
    from ema_rig.rigging.plan.spec import RigSpec

    rec, wav = speaker
    scene = new_scene()
    set_fps(scene, 25)
    _, rig = build_scene(rec, RigSpec.from_recording(rec, markers=False, collision=False), name="s", scene=scene)
    setup = setup_render(scene, rig, resolution=(160, 90), render_aa="OFF", composite=True)
    add_audio(setup, wav)
    image = add_data_strip(setup, rec, ["waveform", "T1.z"], wav=wav, labels=[Label(0.0, 1.0, "ta")], height=60,
                           folder=tmp_path)
    assert (setup.scene.render.resolution_x, setup.scene.render.resolution_y) == (160, 150)
    cols = []
    for frame in (setup.scene.frame_start, setup.scene.frame_start + 12):
        px = _png(render_still(setup, frame, tmp_path / f"f{frame}.png"))
        assert px.shape[:2] == (150, 160)
        strip = px[95:, :, :3]
        red = (strip[..., 0] > 0.6) & (strip[..., 1] < 0.3) & (strip[..., 2] < 0.3)
        cols.append(float(np.mean(np.nonzero(red.sum(axis=0) > 20)[0])))
        view = px[:90, :, :3]
        assert np.ptp(view) > 0.2  # the 3-D view is still there, above the strip
    assert cols[0] == pytest.approx(image.x_of(image.t0_s), abs=2)
    assert cols[1] == pytest.approx(image.x_of(image.t0_s + 12 / 25), abs=2)
