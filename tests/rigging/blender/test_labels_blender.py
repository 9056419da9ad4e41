"""Labels as timeline markers on the EMA clock, with the sound strip: MOCHA fsew0_001, build --labels, operator."""

from __future__ import annotations

import shutil
import sys

import pytest

from ema_rig.ema_bvh import read_recording, write_est
from ema_rig.ema_bvh.labels import Label
from ema_rig.ema_bvh.synth import synthetic_recording

pytestmark = pytest.mark.blender

MOCHA = "mocha/fsew0_001_reconstructed_binary.ema"


@pytest.fixture(scope="module")
def mocha(shared_data):
    return read_recording(shared_data / MOCHA, layout="mocha")


def _lab_lines(path) -> list[tuple[float, str]]:
    """(start s, text) of a ``start end label`` file, read here without the library."""
    rows = []
    for line in path.read_text().splitlines():
        if line.strip():
            start, _end, text = line.split(maxsplit=2)
            rows.append((float(start), text.strip()))
    return rows


def test_mocha_labels_and_sound_line_up(bpy, shared_data, mocha):
    from ema_rig.rigging.blender.coils import add_recording
    from ema_rig.rigging.blender.labels import add_labels_for_recording
    from ema_rig.rigging.blender.rig_read import sample_frames
    from ema_rig.rigging.blender.scene import add_sound_strip

    scene = bpy.context.scene
    scene.render.fps = 25
    coll = add_recording(mocha, scene=scene, name="fsew0_001")
    markers = add_labels_for_recording(scene, coll, shared_data / "mocha" / "fsew0_001.lab")
    expected = _lab_lines(shared_data / "mocha" / "fsew0_001.lab")
    assert len(expected) == 18 and len(markers) == 18 and len(scene.timeline_markers) == 18
    t0 = float(mocha.times[0])
    assert t0 == 0.0  # MOCHA: EMA and audio start together, the first sample at t = 0
    for m, (start, text) in zip(markers, expected, strict=True):
        assert m.name == text
        assert m.frame == round(1 + (start - t0) * 25)  # frame 1 = the first EMA sample
    assert [m.frame for m in markers][:4] == [1, 7, 8, 10]  # 0, 0.25, 0.28, 0.35 s at 25 fps
    # the sound strip starts at EMA time 0: frame 1, the frame of the first coil key
    strip = add_sound_strip(scene, shared_data / "mocha" / "fsew0_001.wav", recording=coll, audio_start_s=0.0)
    assert strip.frame_start == pytest.approx(1.0) == pytest.approx(sample_frames(coll)[0])
    # a label sits where its audio time plays: "s" starts 1.42 s into the sound
    s_label = markers[16]
    assert s_label.name == "s" and abs(s_label.frame - (strip.frame_start + 1.42 * 25)) <= 0.5


def test_markers_replace_only_their_own(bpy, mocha):
    from ema_rig.rigging.blender.coils import add_recording
    from ema_rig.rigging.blender.labels import (
        add_label_markers,
        add_labels_for_recording,
        remove_label_markers,
    )

    scene = bpy.context.scene
    scene.render.fps = 24
    coll = add_recording(mocha, scene=scene, name="fsew0_001")
    user = scene.timeline_markers.new("mine", frame=3)
    labels = [Label(0.0, 0.5, "a"), Label(0.5, 1.0, " b "), Label(1.0, 1.0, "c")]
    add_labels_for_recording(scene, coll, labels)
    assert sorted((m.name, m.frame) for m in scene.timeline_markers) == [("a", 1), ("b", 13), ("c", 25), ("mine", 3)]
    add_labels_for_recording(scene, coll, labels, offset_s=0.25)  # audio started 0.25 s before EMA
    assert sorted((m.name, m.frame) for m in scene.timeline_markers) == [("a", -5), ("b", 7), ("c", 19), ("mine", 3)]
    add_label_markers(scene, labels[:1], t0_s=-1.0, fps=10, frame_start=5, replace=False)  # kept: both sets
    assert ("a", 15) in [(m.name, m.frame) for m in scene.timeline_markers] and len(scene.timeline_markers) == 5
    assert remove_label_markers(scene) == 4
    assert [(m.name, m.frame) for m in scene.timeline_markers] == [("mine", 3)] and user.name == "mine"
    with pytest.raises(ValueError, match="frame rate"):
        add_label_markers(scene, labels, t0_s=0.0, fps=0)
    assert len(scene.timeline_markers) == 1


def test_build_adds_the_companion_labels(bpy, shared_data, tmp_path, capsys):
    from ema_rig.rigging.cli import main

    src = tmp_path / "fsew0_001_reconstructed_binary.ema"  # copies: a label file only where we put it
    shutil.copy(shared_data / MOCHA, src)
    out = tmp_path / "mocha.blend"
    assert main(["build", str(src), "--layout", "mocha", "-o", str(out), "--chain-bones", "4"]) == 0
    assert "labels" not in capsys.readouterr().out and not len(bpy.context.scene.timeline_markers)
    shutil.copy(shared_data / "mocha" / "fsew0_001.lab", tmp_path)
    assert main(["build", str(src), "--layout", "mocha", "-o", str(out), "--chain-bones", "4"]) == 0
    assert "18 timeline markers" in capsys.readouterr().out
    assert [m.name for m in bpy.context.scene.timeline_markers][:3] == ["sil", "breath", "sil"]
    assert main(["build", str(src), "--layout", "mocha", "-o", str(out), "--labels", "none",
                 "--chain-bones", "4"]) == 0
    assert not len(bpy.context.scene.timeline_markers)
    out.unlink()
    assert main(["build", str(src), "--layout", "mocha", "-o", str(out), "--labels", str(tmp_path / "x.lab")]) == 1
    assert "no such label file" in capsys.readouterr().err and not out.exists()


def test_add_labels_operator(bpy, installed_extension, tmp_path):
    est = tmp_path / "utt.ema"
    write_est(synthetic_recording(duration_s=1.0), est)
    (tmp_path / "utt.lab").write_text("0 0.2 sil\n0.2 0.6 a\n0.6 1.0 sil\n")
    (tmp_path / "bad.lab").write_text("0 0.2 sil\nnot a label line at all\n")
    assert bpy.ops.ema.import_recording(filepath=str(est)) == {"FINISHED"}
    assert bpy.ops.ema.add_labels(filepath=str(tmp_path / "utt.lab")) == {"FINISHED"}
    assert [(m.name, m.frame) for m in bpy.context.scene.timeline_markers] == [("sil", 1), ("a", 6), ("sil", 15)]
    with pytest.raises(RuntimeError, match=r"bad\.lab"):
        bpy.ops.ema.add_labels(filepath=str(tmp_path / "bad.lab"))
    assert len(bpy.context.scene.timeline_markers) == 3  # unchanged by the failure
    module = sys.modules[f"{installed_extension.__name__}.rigging.blender.labels"]
    assert module.label_file_for(bpy.context.scene.ema_rig.recording) == tmp_path / "utt.lab"
