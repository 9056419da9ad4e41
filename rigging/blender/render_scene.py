"""Render a recording of the open Blender file to MP4 without touching the user's scenes (the panel's Render).

The video is made exactly as ``ema-rig render`` makes it (:func:`.render.render_recording`):
the recording, read back from its collection, is rigged again in a temporary
scene at the video's frame rate with the same rig settings and meshes, rendered
with Workbench and its sound, and every data-block the render made (scenes,
objects, meshes, actions, cameras, sounds …) is removed again afterwards,
whether the render succeeded or failed.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import bpy

from ...ema_bvh.labels import LABEL_SUFFIXES, find_companion
from ..plan.spec import RigSpec
from .coils import recording_info
from .render import RenderResult, check_video_path, companion_wav, render_recording
from .rig_read import recording_from_collection

__all__ = ["render_open_recording"]

#: The bpy.data collections a render adds to (everything here made during the render is removed after it).
_POOLS = ("scenes", "objects", "meshes", "curves", "armatures", "actions", "collections", "materials",
          "cameras", "lights", "sounds", "texts", "images", "worlds", "node_groups")


def _ids() -> dict[str, set[int]]:
    return {pool: {block.as_pointer() for block in getattr(bpy.data, pool)} for pool in _POOLS}


def _remove_new(before: Mapping[str, set[int]]) -> None:
    new = [block for pool in _POOLS for block in getattr(bpy.data, pool) if block.as_pointer() not in before[pool]]
    if new:
        bpy.data.batch_remove(new)


def render_open_recording(recording: bpy.types.Collection, out_path: str | os.PathLike, *,
                          spec: RigSpec | None = None, meshes: Mapping[str, Any] | None = None,
                          view: str = "sagittal", resolution: Sequence[int] = (640, 360), fps: float = 25.0,
                          render_aa: str = "FXAA", audio: str | os.PathLike | bool | None = None,
                          audio_offset_s: float = 0.0, labels: str | os.PathLike | bool | None = None,
                          caption: bool = False, progress: Callable[[int, int], None] | None = None,
                          strip: str | Sequence[str] | None = None, strip_height: int | None = None,
                          ) -> RenderResult:
    """Render ``recording`` (a recording collection of the open file) to ``out_path`` (MP4, with sound).

    ``audio``/``labels``: a file, False for none, None to look next to the
    recording's source file.  ``strip``/``strip_height``: the data strip under the view, as for
    :func:`.render.render_recording`.  ``spec``/``meshes`` as for :func:`.rig.build_rig`
    (default: the rig settings the coil names suggest, built-in meshes).  The
    open file's scenes, frame and selection are as they were afterwards.
    """
    out = check_video_path(out_path)
    rec, _ = recording_from_collection(recording)
    info = recording_info(recording)
    src = str(info.get("file", ""))
    if audio is None:
        audio = (companion_wav(src) if src else None) or False
    if labels is None:
        labels = (find_companion(src, LABEL_SUFFIXES) if src else None) or False
    # a name of its own: a recording or rig of the same name would replace the user's
    name = f"{info.get('name') or recording.name} (render)"
    if spec is not None:
        spec = dataclasses.replace(spec, name=f"EMA rig {name}")
    window = bpy.context.window
    shown = window.scene if window is not None else None
    before = _ids()
    try:
        scene = bpy.data.scenes.new(f"EMA render {name}")
        return render_recording(rec, out, spec, audio=audio, audio_offset_s=audio_offset_s, labels=labels,
                                caption=caption, view=view, fps=fps, resolution=resolution, render_aa=render_aa,
                                meshes=meshes, name=name, progress=progress, scene=scene,
                                strip=strip, strip_height=strip_height)
    finally:
        if window is not None and shown is not None:
            window.scene = shown
        _remove_new(before)
