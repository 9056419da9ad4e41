"""Headless Workbench rendering to MP4 with sound (``rigging.blender.render``) and ``ema-rig render``.

Renders are tiny (96x54 or so, no anti-aliasing, 0.4 s at 25 fps = 10 frames).
MP4 files are checked by their box structure (``moov/trak/mdia``: ``hdlr``
handler and ``mdhd`` duration), by Blender's movie-clip loader and by decoding
the sound track with ``aud``.
"""

from __future__ import annotations

import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ema_rig.ema_bvh import write_est
from ema_rig.ema_bvh.labels import Label
from ema_rig.ema_bvh.synth import synthetic_recording, synthetic_speaker
from ema_rig.ema_bvh.synth_audio import write_wav
from ema_rig.rigging import cli
from ema_rig.rigging.cli import batch
from ema_rig.rigging.cli.render import (
    child_command,
    output_paths,
    parse_resolution,
    parse_shard,
    select_shard,
)

FPS = 25
SIZE = (96, 54)
CLICK_S, OFFSET_S = 0.2, 0.08  # click at 0.2 s of audio; audio sample 0 at EMA time 0.08 s
TINY = ["--resolution", "96x54", "--aa", "OFF", "-q"]


# --------------------------------------------------------------------- helpers
def _boxes(data: bytes, start: int, end: int):
    pos = start
    while pos + 8 <= end:
        size, kind = struct.unpack(">I4s", data[pos:pos + 8])
        head = 8
        if size == 1:
            size, head = struct.unpack(">Q", data[pos + 8:pos + 16])[0], 16
        elif size == 0:
            size = end - pos
        yield kind.decode("latin-1"), pos + head, pos + size
        pos += size


def mp4_tracks(path: Path) -> dict[str, float]:
    """``{handler ('vide'/'soun'): duration s}`` from the MP4's moov/trak/mdia boxes."""
    data = path.read_bytes()
    top = {k: (a, b) for k, a, b in _boxes(data, 0, len(data))}
    out = {}
    for kind, a, b in _boxes(data, *top["moov"]):
        if kind != "trak":
            continue
        mdia = next((x, y) for k, x, y in _boxes(data, a, b) if k == "mdia")
        info = {k: (x, y) for k, x, y in _boxes(data, *mdia)}
        h = info["hdlr"][0]
        m = info["mdhd"][0]
        scale, dur = (struct.unpack(">IQ", data[m + 20:m + 32]) if data[m] == 1
                      else struct.unpack(">II", data[m + 12:m + 20]))
        out[data[h + 8:h + 12].decode()] = dur / scale
    return out


def _pixels(bpy, path: Path) -> np.ndarray:
    img = bpy.data.images.load(str(path))
    w, h = img.size
    px = np.empty(w * h * img.channels, dtype=np.float32)
    img.pixels.foreach_get(px)
    bpy.data.images.remove(img)
    return px.reshape(h, w, -1)[::-1, :, :3]  # row 0 = top


def _project(bpy, scene, cam, points_world: np.ndarray) -> np.ndarray:
    """Pixel (column, row from the top) of world points in ``scene`` seen by ``cam``."""
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    w, h = scene.render.resolution_x, scene.render.resolution_y
    uv = np.array([tuple(world_to_camera_view(scene, cam, Vector(p)))[:2] for p in points_world])
    return np.column_stack([uv[:, 0] * w, (1 - uv[:, 1]) * h])


def _click_wav(path: Path, rate: int = 16000, duration_s: float = 0.4) -> Path:
    t = np.arange(round(duration_s * rate)) / rate
    x = 0.2 * np.sin(2 * np.pi * 440 * t)
    i = round(CLICK_S * rate)
    x[i:i + 16] = 0.95
    return write_wav(path, x, rate)


def _scene(bpy, duration_s: float = 0.4, **setup):
    from ema_rig.rigging.blender import render
    from ema_rig.rigging.blender.scene import build_scene, new_scene

    rec = synthetic_recording(duration_s=duration_s)
    scene = new_scene()
    render.set_fps(scene, FPS)
    _, rig = build_scene(rec, None, name="utt", scene=scene)
    return rec, render.setup_render(scene, rig, **{"resolution": SIZE, "render_aa": "OFF", **setup})


# --------------------------------------------------------------------- the video
@pytest.fixture(scope="module")
def video(tmp_path_factory):
    bpy = pytest.importorskip("bpy")
    from ema_rig.rigging.blender.render_scene import render_recording

    d = tmp_path_factory.mktemp("video")
    rec = synthetic_recording(duration_s=0.4)
    seen = []
    result = render_recording(rec, d / "utt.mp4", audio=_click_wav(d / "utt.wav"), audio_offset_s=OFFSET_S,
                              labels=[Label(0.1, 0.3, "ba")], fps=FPS, resolution=SIZE, render_aa="OFF",
                              progress=lambda done, total: seen.append((done, total)))
    scenes = {s.name: [(m.name, m.frame) for m in s.timeline_markers] for s in bpy.data.scenes}
    return rec, result, seen, scenes, d


def test_video_has_h264_and_aac_streams_of_the_recording_length(video):
    rec, result, seen, _, d = video
    assert result.path == d / "utt.mp4" and result.frames == 10 and result.fps == FPS
    assert seen == [(k, 10) for k in range(1, 11)]
    tracks = mp4_tracks(result.path)
    assert set(tracks) == {"vide", "soun"}
    assert tracks["vide"] == pytest.approx(10 / FPS, abs=1e-3)
    assert 0 <= tracks["vide"] - rec.duration_s < 1 / FPS  # one frame per 1/fps from the first sample
    assert abs(tracks["soun"] - tracks["vide"]) < 1 / FPS
    data = result.path.read_bytes()
    assert b"avc1" in data and b"mp4a" in data
    assert sorted(p.name for p in d.iterdir()) == ["utt.mp4", "utt.wav"]  # no temporary file left


def test_blender_reads_the_video_back(video, bpy):
    _, result, *_ = video
    clip = bpy.data.movieclips.load(str(result.path))
    assert clip.frame_duration == 10 and tuple(clip.size) == SIZE


def test_audio_is_in_sync_to_well_under_a_frame(video, bpy):
    import aud

    _, result, *_ = video
    sound = aud.Sound(str(result.path))
    rate, channels = sound.specs
    assert (rate, channels) == (48000.0, 1)
    samples = sound.data()[:, 0]
    assert 0.15 < np.abs(samples[: int(0.1 * rate)]).max() < 0.3  # the 0.2 tone before the click
    click = np.flatnonzero(np.abs(samples) > 0.6)[0] / rate
    # EMA time t is shown at video time t - t0 (t0 = 0 here); audio time a is at EMA time a + offset
    assert click == pytest.approx(CLICK_S + OFFSET_S, abs=0.005)


def test_labels_become_timeline_markers(video):
    *_, scenes, _ = video
    # labels are on the audio clock: start 0.1 s = EMA time 0.1 + offset, on frame 1 + t * fps (rounded)
    assert next(iter(scenes.values())) == [("ba", round(1 + (0.1 + OFFSET_S) * FPS))]


# --------------------------------------------------------------------- stills
def test_sagittal_view_face_left_frames_everything_and_moves_with_the_tongue(bpy, tmp_path):
    from ema_rig.rigging.blender.render import COLORS, render_still

    rec, setup = _scene(bpy, duration_s=1.0, resolution=(160, 90))
    scene, cam = setup.scene, setup.cameras["sagittal"]
    assert cam.data.type == "ORTHO" and scene.frame_end - scene.frame_start + 1 == 25
    pix = _project(bpy, scene, cam, rec.positions[rec.valid] * 0.001)
    assert (pix > 0).all() and (pix[:, 0] < 160).all() and (pix[:, 1] < 90).all()
    tip, dorsum = (_project(bpy, scene, cam, rec.position(c)[:1] * 0.001)[0] for c in ("T1", "T3"))
    assert tip[0] < dorsum[0]  # the front of the mouth is on the left of the image
    t1 = rec.position("T1")
    k = int(np.argmax(np.linalg.norm(t1 - t1[0], axis=1)))  # the sample where the tip moved most
    frames = (1, min(scene.frame_end, 1 + round(rec.times[k] * FPS)))
    a, b = (_pixels(bpy, render_still(setup, f, tmp_path / f"f{f}.png")) for f in frames)
    corner = (slice(0, 5), slice(0, 5))
    assert np.array_equal(a[corner], b[corner])  # static background
    assert a[corner].mean() == pytest.approx(COLORS["background"][0] ** (1 / 2.2), abs=0.03)  # light grey
    c0, r0 = np.floor(_project(bpy, scene, cam, t1[[0, k]] * 0.001).min(axis=0)).astype(int) - 4
    c1, r1 = np.ceil(_project(bpy, scene, cam, t1[[0, k]] * 0.001).max(axis=0)).astype(int) + 4
    assert np.abs(a[r0:r1, c0:c1] - b[r0:r1, c0:c1]).max() > 0.2  # the tongue tip moved


def test_maxilla_is_semi_transparent_and_markers_in_front(bpy, tmp_path):
    from ema_rig.rigging.blender.render import render_still

    _, setup = _scene(bpy)
    rig, scene = setup.rig, setup.scene
    assert all(m.show_in_front for m in rig.markers.values()) and len(rig.markers) == 10
    for ob in (rig.tongue, rig.mandible, *rig.markers.values()):
        ob.hide_render = True

    def image(name: str) -> np.ndarray:
        return _pixels(bpy, render_still(setup, 1, tmp_path / f"{name}.png"))

    grey = image("grey")
    covered = np.abs(grey - grey[0, 0]).max(axis=2) > 0.02  # where the maxilla is
    assert covered.sum() > 50
    scene.world.color = (0.0, 0.0, 0.0)
    black = image("black")
    assert np.abs(grey - black)[covered].mean() > 0.1  # the background shows through the maxilla
    rig.maxilla.color[3] = 1.0
    opaque_black = image("opaque_black")
    scene.world.color = (0.6, 0.6, 0.6)
    assert np.abs(image("opaque_grey") - opaque_black)[covered].mean() < 0.02  # control: alpha 1 hides it


def test_both_views_side_by_side_with_captions(bpy, tmp_path):
    from ema_rig.rigging.blender.render import render_still
    from ema_rig.rigging.blender.render_tracks import add_captions

    _, setup = _scene(bpy, view="both", resolution=(128, 72))
    assert setup.scene != setup.source and setup.size == (256, 72)
    assert setup.cameras["oblique"].data.type == "PERSP"
    plain = _pixels(bpy, render_still(setup, 3, tmp_path / "plain.png"))
    background = plain[0, 0]
    for half in (plain[:, :128], plain[:, 128:]):
        assert (np.abs(half - background).max(axis=2) > 0.1).mean() > 0.05  # each half shows the rig
    strips = add_captions(setup, [Label(0.0, 0.2, "hello"), Label(0.2, 0.4, "world")])
    assert [(s.text, s.frame_final_start, s.frame_final_end) for s in strips] == [("hello", 1, 6), ("world", 6, 11)]
    captioned = _pixels(bpy, render_still(setup, 3, tmp_path / "caption.png"))
    bottom = slice(60, 72), slice(100, 156)
    assert np.abs(captioned[bottom] - plain[bottom]).max() > 0.3
    assert np.array_equal(captioned[:30], plain[:30])


def test_setup_errors(bpy):
    from ema_rig.rigging.blender.render import setup_render
    from ema_rig.rigging.blender.render_tracks import add_captions

    _, setup = _scene(bpy)
    rig, scene = setup.rig, setup.source
    with pytest.raises(ValueError, match="fps"):
        setup_render(scene, rig, fps=30)
    with pytest.raises(ValueError, match="even"):
        setup_render(scene, rig, resolution=(97, 54))
    with pytest.raises(ValueError, match="view"):
        setup_render(scene, rig, view="top")
    with pytest.raises(ValueError, match="composite"):
        add_captions(setup, [Label(0.0, 0.1, "a")])


def test_failed_render_leaves_no_file_and_keeps_the_old_one(bpy, tmp_path):
    from ema_rig.rigging.blender.render import render_video

    _, setup = _scene(bpy)
    old = tmp_path / "utt.mp4"
    old.write_bytes(b"old video")
    setup.scene.render.resolution_x = 97  # H.264 refuses odd widths: the encoder fails to start
    with pytest.raises(RuntimeError):
        render_video(setup, old)
    assert [p.name for p in tmp_path.iterdir()] == ["utt.mp4"] and old.read_bytes() == b"old video"
    with pytest.raises(ValueError, match="mp4"):
        render_video(setup, tmp_path / "utt.avi")


# --------------------------------------------------------------------- CLI (no bpy needed)
def _args(*flags: str):
    return cli.build_parser().parse_args(["render", *flags])


def test_parsers():
    assert parse_resolution("640x360") == (640, 360) and parse_resolution("96,54") == (96, 54)
    assert parse_shard("2/8") == (2, 8)
    for bad in ("641x360", "640", "8x8"):
        with pytest.raises(Exception, match=r"even|expected"):
            parse_resolution(bad)
    for bad in ("0/2", "3/2", "1-2"):
        with pytest.raises(Exception, match="K/N"):
            parse_shard(bad)
    assert select_shard(list("abcde"), 1, 2) == list("ace") and select_shard(list("abcde"), 2, 2) == list("bd")


def test_outputs_mirror_inputs_and_refuse_clashes(tmp_path):
    for name in ("b.ema", "a.ema", "sub/c.pos"):
        (tmp_path / name).parent.mkdir(exist_ok=True)
        (tmp_path / name).write_text("x")
    pairs = output_paths(_args(str(tmp_path), "--out-dir", "vids"))
    assert [(s.name, str(o)) for s, o in pairs] == [("a.ema", "vids/a.mp4"), ("b.ema", "vids/b.mp4"),
                                                     ("c.pos", "vids/sub/c.mp4")]
    with pytest.raises(ValueError, match="-o names one video"):
        output_paths(_args(str(tmp_path), "-o", "x.mp4"))
    with pytest.raises(ValueError, match="both be rendered"):
        output_paths(_args(str(tmp_path / "a.ema"), str(tmp_path / "a.ema"), "--out-dir", "v"))
    with pytest.raises(ValueError, match="next to each input"):
        output_paths(_args(str(tmp_path), "--out-dir", "v", "--audio", "a.wav"))


def test_child_command_carries_every_option():
    flags = ["in.ema", "--out-dir", "v", "--jobs", "2", "--view", "both", "--fps", "30", "--resolution", "320x180",
             "--tongue-axes", "0,1,0,-1,0,0,0,0,1", "--hinge", "0,80,-20", "--no-markers", "--caption",
             "--audio-offset", "-0.25", "--frame", "rig", "--roles", "T1=T2,T2=T1,T3=T3", "--tongue-units", "2.5",
             "--strip", "waveform,T1.z", "--strip-height", "40"]
    parent = _args(*flags)
    command = child_command(parent.func.keywords["parser"], parent, Path("in.ema"), Path("v/in.mp4"))
    assert command[:2] == [sys.executable, str(Path(batch.__file__).resolve())] and command[2] == "render"
    child = _args(*command[3:])
    assert (child.output, child.force, child.quiet, child.out_dir, child.jobs) == ("v/in.mp4", True, True, None, 1)
    for key in ("view", "fps", "resolution", "tongue_axes", "hinge", "markers", "caption", "audio_offset",
                "frame", "roles", "tongue_units", "strip", "strip_height"):
        assert getattr(child, key) == getattr(parent, key), key
    blender = child_command(parent.func.keywords["parser"], parent, Path("in.ema"), Path("o.mp4"), "/opt/blender")
    assert blender[:5] == ["/opt/blender", "-b", "--factory-startup", "--python", command[1]]
    assert blender[5:7] == ["--", "render"]


# --------------------------------------------------------------------- CLI end to end
@pytest.fixture(scope="module")
def corpus(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("corpus")
    for seed in (0, 1):
        write_est(synthetic_recording(duration_s=0.4, seed=seed), d / f"utt{seed}.ema")
    return d


def test_cli_renders_a_batch_in_parallel_and_resumes(bpy, corpus, tmp_path, capsys):
    out = tmp_path / "vids"
    assert cli.main(["render", str(corpus), "--out-dir", str(out), "--jobs", "2", *TINY]) == 0
    videos = sorted(out.iterdir())
    assert [p.name for p in videos] == ["utt0.mp4", "utt1.mp4"]
    assert all(set(mp4_tracks(p)) == {"vide"} for p in videos)  # no WAV next to the inputs: no sound
    stamps = [p.stat().st_mtime_ns for p in videos]
    assert cli.main(["render", str(corpus), "--out-dir", str(out), "--jobs", "2", "-q"]) == 0
    assert [p.stat().st_mtime_ns for p in videos] == stamps  # both skipped
    assert capsys.readouterr().err == ""


def test_cli_shards_split_the_inputs(bpy, corpus, tmp_path):
    for k in (1, 2):
        out = tmp_path / f"shard{k}"
        assert cli.main(["render", str(corpus), "--out-dir", str(out), "--shard", f"{k}/2", *TINY]) == 0
        assert [p.name for p in out.iterdir()] == [f"utt{k - 1}.mp4"]


def test_cli_broken_input_one_line_error_others_rendered(bpy, corpus, tmp_path, capsys):
    src = tmp_path / "in"
    src.mkdir()
    (src / "good.ema").write_bytes((corpus / "utt0.ema").read_bytes())
    (src / "broken.ema").write_bytes((corpus / "utt0.ema").read_bytes()[:300])
    _click_wav(src / "good.wav")  # found next to the input: the video gets sound
    out = tmp_path / "vids"
    assert cli.main(["render", str(src), "--out-dir", str(out), "--jobs", "2", *TINY]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ema-rig: error: ") and "broken.ema" in err[0], err
    assert [p.name for p in out.iterdir()] == ["good.mp4"]  # no partial or temporary file for the broken one
    assert set(mp4_tracks(out / "good.mp4")) == {"vide", "soun"}


def test_batch_script_renders_like_blender(corpus, tmp_path):
    pytest.importorskip("bpy")
    out = tmp_path / "b.mp4"
    proc = subprocess.run([sys.executable, str(Path(batch.__file__).resolve()), "--background", "--", "render",
                           str(corpus / "utt1.ema"), "-o", str(out), "--view", "oblique", *TINY],
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert mp4_tracks(out)["vide"] == pytest.approx(0.4, abs=1e-3)


def test_cli_strip_grows_the_video_and_bad_rows_fail_first(bpy, corpus, tmp_path, capsys):
    pytest.importorskip("matplotlib")
    out = tmp_path / "strip.mp4"
    assert cli.main(["render", str(corpus / "utt0.ema"), "-o", str(out), "--strip", "T1.z,jaw", "--strip-height",
                     "40", *TINY]) == 0
    assert mp4_tracks(out)["vide"] == pytest.approx(0.4, abs=1 / FPS)
    data = out.read_bytes()
    tkhd = data.index(b"tkhd")  # track header: width, height as 16.16 fixed point at its end
    version = data[tkhd + 4]
    end = tkhd + 4 + (96 if version == 1 else 84)
    width, height = struct.unpack(">II", data[end - 8:end])
    assert (width >> 16, height >> 16) == (96, 54 + 40)
    bad = tmp_path / "bad.mp4"
    assert cli.main(["render", str(corpus / "utt0.ema"), "-o", str(bad), "--strip", "waveform,T9.z", *TINY]) == 1
    err = capsys.readouterr().err
    assert "T9" in err and err.count("\n") == 1 and not bad.exists()


def test_cli_single_input_error_is_one_line(bpy, tmp_path, capsys):
    bad = tmp_path / "bad.ema"
    bad.write_text("not a recording\n")
    assert cli.main(["render", str(bad), "-o", str(tmp_path / "bad.mp4"), *TINY]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("ema-rig: error: ") and str(bad) in err
    assert not (tmp_path / "bad.mp4").exists()


def test_synthetic_speaker_end_to_end(bpy, tmp_path):
    from ema_rig.ema_bvh.synth_audio import synthetic_audio
    from ema_rig.rigging.blender.render_scene import render_recording

    rec, truth = synthetic_speaker(duration_s=0.8)
    wav = write_wav(tmp_path / "s.wav", synthetic_audio(truth, 16000), 16000)
    result = render_recording(rec, tmp_path / "s.mp4", audio=wav, view="both", caption=True,
                              labels=[Label(0.0, 0.4, "a"), Label(0.4, 0.8, "b")], resolution=(64, 36),
                              render_aa="OFF")
    tracks = mp4_tracks(result.path)
    assert tracks["vide"] == pytest.approx(0.8, abs=1e-3) and abs(tracks["soun"] - 0.8) < 1 / FPS
    clip = bpy.data.movieclips.load(str(result.path))
    assert tuple(clip.size) == (128, 36)
