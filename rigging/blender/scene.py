"""Whole-scene steps shared by ``ema-rig build``, ``ema-rig demo`` and batch scripts (bpy).

A fresh scene, recording + rig into it, a sound strip aligned with EMA time,
and an atomic ``.blend`` save (temporary name in the same folder, then rename),
so a failed run never leaves a half-written scene file behind.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import bpy

from ...ema_bvh.errors import EmaError, SettingsError
from ...ema_bvh.recording import Recording
from ..outputs.paths import check_output_path
from ..plan.spec import RigSpec
from .coils import add_recording, recording_info

__all__ = ["add_sound_strip", "all_strips", "editor_strips", "set_media_type", "build_scene", "check_blend_path", "new_scene", "save_blend"]


def editor_strips(editor: bpy.types.SequenceEditor) -> Any:
    """The editor's top-level strips (``strips`` in 5.0, ``sequences`` before) with ``new_sound`` … ``new_effect``."""
    return editor.strips if hasattr(editor, "strips") else editor.sequences


def all_strips(editor: bpy.types.SequenceEditor) -> Any:
    """Every strip of the editor, meta strips' contents included (``strips_all``, before 5.0 ``sequences_all``)."""
    return editor.strips_all if hasattr(editor, "strips_all") else editor.sequences_all


def set_media_type(image_settings: Any, media_type: str) -> None:
    """``media_type`` (5.0: 'IMAGE' or 'VIDEO', to be set before ``file_format``); older Blenders have none."""
    if hasattr(image_settings, "media_type"):
        image_settings.media_type = media_type


def new_scene() -> bpy.types.Scene:
    """Start from an empty file (no default cube, camera or light); add-ons stay enabled."""
    bpy.ops.wm.read_homefile(use_empty=True)
    return bpy.context.scene


def check_blend_path(path: str | os.PathLike) -> Path:
    """The absolute output path; ValueError unless it ends in ``.blend`` in an existing folder."""
    return check_output_path(path, (".blend",), "a .blend file")


def save_blend(path: str | os.PathLike) -> Path:
    """Save the open file as ``path`` atomically: to a temporary name in the same folder, then renamed.

    On failure the temporary file is removed and an existing ``path`` is left
    untouched.  Saved with ``copy=False``, so the session now lives in the
    output folder (``//`` paths resolve there) but ``bpy.data.filepath`` names
    the temporary file: call this as the last step that needs the file name.
    """
    out = check_blend_path(path)
    tmp = out.with_name(f".{out.stem}.{os.getpid()}.tmp.blend")
    try:
        result = bpy.ops.wm.save_as_mainfile(filepath=str(tmp), copy=False, check_existing=False)
        if result != {"FINISHED"} or not tmp.is_file():
            raise EmaError(f"{out}: Blender did not save the file ({', '.join(result)})")
        os.replace(tmp, out)
    finally:
        for leftover in (tmp, tmp.with_name(tmp.name + "1")):  # .blend1: Blender's backup copy
            if leftover.exists():
                leftover.unlink()
    return out


def add_sound_strip(scene: bpy.types.Scene, wav_path: str | os.PathLike, *,
                    recording: bpy.types.Collection | None = None, audio_start_s: float = 0.0,
                    frame_start: float = 1.0, name: str = "speech", channel: int = 1) -> Any:
    """Add ``wav_path`` as a sound strip whose first sample sits at EMA time ``audio_start_s``.

    The recording's first sample (``time_start_s`` in its metadata) is on
    scene frame ``frame_start`` (as :func:`.coils.add_recording` put it),
    so audio and coils share one clock.  Also turns on audio sync and scrubbing.
    """
    path = Path(wav_path).resolve()
    if not path.is_file():
        raise SettingsError(f"{wav_path}: no such sound file")
    t0 = float(recording_info(recording).get("time_start_s", 0.0)) if recording is not None else 0.0
    frame = float(frame_start) + (float(audio_start_s) - t0) * scene.render.fps / scene.render.fps_base
    editor = scene.sequence_editor or scene.sequence_editor_create()
    # Strips start on whole frames (5.0 drops a fraction), so start on the frame at
    # or before the audio's first sample and delay the sound by the remainder.
    whole = math.floor(frame + 1e-9)
    strip = editor_strips(editor).new_sound(name, str(path), channel=channel, frame_start=whole)
    strip.frame_start = whole
    strip.sound_offset = max(0.0, (frame - whole) * scene.render.fps_base / scene.render.fps)
    scene.sync_mode = "AUDIO_SYNC"
    scene.use_audio_scrub = True
    return strip


def build_scene(rec: Recording, spec: RigSpec | None = None, *, name: str | None = None,
                scene: bpy.types.Scene | None = None, set_frame_range: bool = True,
                ) -> tuple[bpy.types.Collection, Any]:
    """Add ``rec`` as a recording collection and build its rig; returns (recording collection, Rig).

    The recording is head-corrected first as ``spec`` says (:func:`..geometry.head_frame.correct_for_rig`,
    the step :func:`.rig.build_rig` takes for a raw collection), so the collection holds
    the coils the rig follows.  If the rig cannot be built, the recording added for it is removed again.
    """
    from ..geometry.head_frame import correct_for_rig
    from ..plan.spec import RigSpec
    from .coils import remove_recording
    from .rig import build_rig

    scene = scene or bpy.context.scene
    spec = spec or RigSpec.from_recording(rec)
    rec, hc = correct_for_rig(rec, spec.roles, spec.references, enabled=spec.head_correct)
    collection = add_recording(rec, scene=scene, name=name, set_frame_range=set_frame_range)
    try:
        rig = build_rig(collection, spec, scene=scene, recording=rec)
        rig.head_correction = hc
        return collection, rig
    except BaseException:
        remove_recording(recording_info(collection)["name"])
        raise
