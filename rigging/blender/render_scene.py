"""Whole recordings to MP4: :func:`render_recording` (a file or Recording, what ``ema-rig render`` runs)
and :func:`render_open_recording` (a recording of the open file, the panel's Render).

The panel's video is made exactly as the command's:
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
from pathlib import Path
from typing import Any

import bpy

from ...ema_bvh.labels import LABEL_SUFFIXES, find_companion
from ...ema_bvh.recording import Recording
from ..geometry.head_frame import correct_for_rig
from ..plan.spec import RigSpec
from .coils import add_recording, recording_info
from .render import RenderResult, check_video_path, companion_wav, render_video, set_fps, setup_render
from .render_tracks import add_audio, add_captions, add_data_strip, add_label_markers
from .rig import build_rig
from .rig_read import recording_from_collection
from .scene import new_scene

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


def render_recording(source: str | os.PathLike | Recording, out_path: str | os.PathLike,
                     spec: RigSpec | None = None, *, audio: str | os.PathLike | bool | None = None,
                     audio_offset_s: float = 0.0, labels: str | os.PathLike | Sequence[Any] | bool | None = None,
                     caption: bool = False, view: str = "sagittal", fps: float = 25.0,
                     resolution: Sequence[int] = (640, 360), render_aa: str = "FXAA", frame: str = "all",
                     meshes: Mapping[str, Any] | None = None, layout: str | None = None, units: str | None = None,
                     name: str | None = None, progress: Callable[[int, int], None] | None = None,
                     scene: bpy.types.Scene | None = None, strip: str | Sequence[str] | None = None,
                     strip_height: int | None = None) -> RenderResult:
    """Read (or take) a recording, rig it in a new empty file and render it to ``out_path`` (MP4).

    ``audio``/``labels``: a file; None looks next to a recording file
    (:func:`~ema_rig.ema_bvh.labels.find_companion`); False: none.  Labels may
    also be a list of Label.  Audio sample 0 (and label time 0) sits at EMA
    time ``audio_offset_s``.  Replaces the file open in Blender, unless ``scene``
    (an empty scene to build in) is given: then the rest of the file is left alone.
    ``strip``: rows of a data strip under the view (``"waveform,T1.z,jaw"``, see
    :func:`..outputs.strip.parse_strip`), ``strip_height`` px high (default 0.6 × the view's height).
    """
    from ...ema_bvh.audio import wav_info
    from ...ema_bvh.labels import LABEL_SUFFIXES, find_companion, read_labels

    out = check_video_path(out_path)
    path = None if isinstance(source, Recording) else Path(source)
    if path is None:
        rec = source
    else:
        from ...ema_bvh.readers import read_recording

        rec = read_recording(path, layout=layout, units=units)
        rec.meta.setdefault("path", str(path))
    stem = name or (path.stem if path is not None else str(rec.meta.get("name") or "recording"))
    if audio is None or audio is True:
        audio = companion_wav(path, required=audio is True) if path is not None else None
    if labels is None or labels is True:
        labels = find_companion(path, LABEL_SUFFIXES) if path is not None else None
    wav = Path(audio) if audio not in (None, False) else None
    stereo = wav_info(wav).channels > 1 if wav is not None else False
    labs = list(read_labels(labels) if isinstance(labels, str | os.PathLike) else (labels or []))
    spec = spec or RigSpec.from_recording(rec, name=f"EMA {stem}")
    rec, hc = correct_for_rig(rec, spec.roles, spec.references, enabled=spec.head_correct)  # as build_rig does
    rows = None
    if strip:
        from ..outputs.strip import parse_strip

        rows = parse_strip(strip, rec.coils)  # before any work: a bad signal name fails now
    scene = scene if scene is not None else new_scene()
    set_fps(scene, fps)
    coll = add_recording(rec, scene=scene, name=stem)
    rig = build_rig(coll, spec, scene=scene, meshes=meshes, recording=rec)
    setup = setup_render(scene, rig, view=view, resolution=resolution, render_aa=render_aa, frame=frame,
                         composite=True if caption or rows else None)
    if wav is not None:
        add_audio(setup, wav, audio_offset_s)
    if labs:
        add_label_markers(setup, labs, audio_offset_s)
        if caption:
            add_captions(setup, labs, audio_offset_s)
    image = None
    try:
        if rows:
            image = add_data_strip(setup, rec, rows, wav=wav, audio_start_s=audio_offset_s, labels=labs,
                                   height=strip_height)
        return dataclasses.replace(render_video(setup, out, stereo=stereo, progress=progress),
                                   head_correction=hc.message)
    finally:
        if image is not None:
            image.path.unlink(missing_ok=True)
