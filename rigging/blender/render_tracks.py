"""What a video carries beside the picture: the sound, label markers, captions and the data strip."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import bpy

from ...ema_bvh.errors import SettingsError
from ...ema_bvh.recording import Recording
from .render import RenderSetup
from .scene import add_sound_strip, editor_strips

__all__ = ["add_audio", "add_captions", "add_data_strip", "add_label_markers"]


def add_audio(setup: RenderSetup, wav_path: str | os.PathLike, audio_start_s: float = 0.0) -> Any:
    """The sound strip on the output scene, its first sample at EMA time ``audio_start_s``, sample-exact.

    5.0 keeps strip starts on whole frames, so the strip starts on the frame at
    or before that time and ``sound_offset`` (a delay, s) adds the fraction.
    """
    strip = add_sound_strip(setup.scene, wav_path, recording=setup.recording, audio_start_s=audio_start_s)
    frame = setup.frame_of(audio_start_s)
    whole = math.floor(frame + 1e-9)
    strip.frame_start = whole
    r = setup.scene.render
    strip.sound_offset = max(0.0, (frame - whole) * r.fps_base / r.fps)
    return strip


def add_label_markers(setup: RenderSetup, labels: Sequence[Any], audio_start_s: float = 0.0) -> int:
    """Timeline markers at label starts (labels on the audio clock; audio sample 0 at EMA ``audio_start_s``)."""
    scenes = {setup.scene, setup.source}
    for lab in labels:
        frame = round(setup.frame_of(lab.start_s + audio_start_s))
        for sc in scenes:
            sc.timeline_markers.new(lab.text, frame=frame)
    return len(labels)


def add_captions(setup: RenderSetup, labels: Sequence[Any], audio_start_s: float = 0.0,
                 size: float = 0.07) -> list[Any]:
    """A sequencer TEXT strip per label at the bottom of the frame (needs a composite output scene)."""
    if setup.scene == setup.source:
        raise SettingsError("captions need a composite output scene: setup_render(..., composite=True)")
    editor = setup.scene.sequence_editor
    first, last = setup.scene.frame_start, setup.scene.frame_end
    strips = []
    for k, lab in enumerate(labels):
        a = max(first, round(setup.frame_of(lab.start_s + audio_start_s)))
        b = min(last + 1, round(setup.frame_of(lab.end_s + audio_start_s)))
        if b <= a or not lab.text.strip():
            continue
        span = {"length": b - a} if bpy.app.version >= (5, 0, 0) else {"frame_end": b}  # 5.0: length
        strip = editor_strips(editor).new_effect(f"EMA caption {k}", "TEXT", channel=8 + k % 2, frame_start=a, **span)
        strip.text, strip.font_size = lab.text, max(8.0, size * setup.size[1])
        strip.location = (0.5, 0.04)
        setattr(strip, "anchor_y" if hasattr(strip, "anchor_y") else "align_y", "BOTTOM")  # align_y before 4.4
        strip.use_box, strip.box_color = True, (0.0, 0.0, 0.0, 0.5)
        strips.append(strip)
    return strips


def add_data_strip(setup: RenderSetup, rec: Recording, rows: Sequence[str], *, wav: str | os.PathLike | None = None,
                   audio_start_s: float = 0.0, labels: Sequence[Any] = (), height: int | None = None,
                   folder: str | os.PathLike | None = None) -> Any:
    """Put the data strip (:func:`..outputs.strip.draw_strip`) under the 3-D view, with a cursor at the frame's time.

    Needs a composite output scene (``setup_render(..., composite=True)``): the view's
    scene strips move up, the output grows by ``height`` px (default 0.6 × the view's
    height), the strip is drawn once as an image strip, and a 2-px colour strip per frame at
    that frame's time is the cursor, so a frame costs no more than compositing three strips.  ``folder``: where the PNG goes (default:
    Blender's temporary folder); it must stay there until the video is written.
    Returns the :class:`..outputs.strip.StripImage`.
    """
    from ..outputs.strip import draw_strip

    sc = setup.scene
    if sc == setup.source:
        raise SettingsError("the data strip needs a composite output scene: setup_render(..., composite=True)")
    w_out, h_view = sc.render.resolution_x, setup.size[1]
    sh = int(height if height is not None else round(0.3 * h_view) * 2)
    if sh < 16 or sh % 2:
        raise SettingsError(f"strip height {sh}: must be even and at least 16 px (H.264)")
    r = sc.render
    rate = r.fps / r.fps_base
    n = sc.frame_end - sc.frame_start + 1
    t0 = setup.t0_s
    t1 = t0 + max(n - 1, 1) / rate
    folder = Path(folder) if folder is not None else Path(bpy.app.tempdir or os.environ.get("TMPDIR", "/tmp"))
    png = folder / f"ema_strip_{os.getpid()}_{id(setup):x}.png"
    image = draw_strip(rec, rows, png, (w_out, sh), wav=wav, audio_start_s=audio_start_s, labels=labels,
                       t_range=(t0, t1))
    r.resolution_y = h_view + sh
    editor = sc.sequence_editor
    for strip in list(editor_strips(editor)):
        if strip.type == "SCENE":
            strip.transform.offset_y = sh / 2
        elif strip.type == "TEXT":  # captions stay at the bottom of the 3-D view
            strip.location = (strip.location[0], (sh + strip.location[1] * h_view) / (h_view + sh))
    strips = editor_strips(editor)
    img = strips.new_image("EMA data strip", str(png), channel=20, frame_start=sc.frame_start,
                           fit_method="ORIGINAL")
    img.frame_final_duration = n
    img.transform.offset_y = -h_view / 2
    # the cursor: a 2-px colour strip per frame, each where its frame's time is (keyed strip
    # transforms are not evaluated when the sequencer renders in 5.0, so no animation is used)
    one = {"length": 1} if bpy.app.version >= (5, 0, 0) else {}
    for k in range(n):
        frame = sc.frame_start + k
        span = one or {"frame_end": frame + 1}
        cursor = strips.new_effect(f"EMA strip cursor {k}", "COLOR", channel=21, frame_start=frame, **span)
        cursor.color = (0.85, 0.05, 0.05)
        tf = cursor.transform
        tf.scale_x, tf.scale_y = 2.0 / w_out, sh / (h_view + sh)
        tf.offset_x, tf.offset_y = image.x_of(t0 + k / rate) - w_out / 2, -h_view / 2
    return image
