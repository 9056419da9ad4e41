"""Segment labels as timeline markers: one marker per label start, named by the label text.

Labels are on the audio clock (see :mod:`ema_rig.ema_bvh.audio`): label time
``t`` is EMA time ``t - offset_s``, drawn at scene frame
``frame_start + (t - offset_s - t0) * fps / fps_base`` like the coil keys
(:func:`..geometry.keys.scene_frames`), rounded to the nearest whole frame (markers sit on
whole frames).  The markers made are remembered on the scene
(``ema_label_markers``) so adding labels again replaces them without touching
markers the user placed.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import bpy

from ...ema_bvh.audio import ema_time_to_frame
from ...ema_bvh.errors import SettingsError
from ...ema_bvh.labels import LABEL_SUFFIXES, Label, find_companion, read_labels
from .coils import recording_info

__all__ = ["MARKERS_PROP", "add_label_markers", "add_labels_for_recording", "label_file_for", "remove_label_markers"]

#: Scene property listing the ``"frame name"`` of every marker made from labels.
MARKERS_PROP = "ema_label_markers"


def _key(frame: int, name: str) -> str:
    return f"{int(frame)} {name}"


def remove_label_markers(scene: bpy.types.Scene, prop: str = MARKERS_PROP) -> int:
    """Delete the markers an earlier :func:`add_label_markers` (with the same ``prop``) made; how many went."""
    made = set(scene.get(prop, []))
    gone = [m for m in scene.timeline_markers if _key(m.frame, m.name) in made]
    for m in gone:
        scene.timeline_markers.remove(m)
    if prop in scene:
        del scene[prop]
    return len(gone)


def add_label_markers(scene: bpy.types.Scene, labels: Sequence[Label] | str | os.PathLike, *, t0_s: float,
                      fps: float | None = None, fps_base: float | None = None, frame_start: float = 1.0,
                      offset_s: float = 0.0, replace: bool = True, prop: str = MARKERS_PROP,
                      ) -> list[bpy.types.TimelineMarker]:
    """A timeline marker at the start of every label (a file path is read with :func:`read_labels`).

    ``t0_s`` is the EMA time on scene frame ``frame_start`` (the recording's
    first sample); ``fps``/``fps_base`` default to the scene's.  ``replace``
    first removes the markers of an earlier call.  ``prop`` names the scene
    property that remembers them (another one keeps another set of markers apart,
    e.g. gesture landmarks).  Returns the new markers.
    """
    if isinstance(labels, (str, os.PathLike)):
        labels = read_labels(labels)
    render = scene.render
    fps = float(render.fps if fps is None else fps)
    fps_base = float(render.fps_base if fps_base is None else fps_base)
    frames = [round(ema_time_to_frame(lab.start_s - offset_s, float(t0_s), fps, fps_base, float(frame_start)))
              for lab in labels]  # raises ValueError on a bad frame rate before anything changes
    if replace:
        remove_label_markers(scene, prop)
    made = list(scene.get(prop, []))
    out = []
    for lab, frame in zip(labels, frames, strict=True):
        name = lab.text.strip()
        out.append(scene.timeline_markers.new(name, frame=int(frame)))
        made.append(_key(frame, name))
    scene[prop] = made
    return out


def label_file_for(recording: bpy.types.Collection) -> Path | None:
    """The label file next to a recording's source file (``.lab``/``.TextGrid``, by name), or None."""
    src = str(recording_info(recording).get("file", ""))
    return find_companion(src, LABEL_SUFFIXES) if src else None


def add_labels_for_recording(scene: bpy.types.Scene, recording: bpy.types.Collection,
                             labels: Sequence[Label] | str | os.PathLike, *, offset_s: float = 0.0,
                             replace: bool = True) -> list[bpy.types.TimelineMarker]:
    """:func:`add_label_markers` on a recording collection's clock: its first sample time and frame."""
    from .rig_read import sample_frames

    info = recording_info(recording)
    if not info:
        raise SettingsError(f"{getattr(recording, 'name', recording)!r} is not an EMA recording collection")
    frames = sample_frames(recording, scene=scene)
    return add_label_markers(scene, labels, t0_s=float(info.get("time_start_s", 0.0)), offset_s=offset_s,
                             frame_start=float(frames[0]) if len(frames) else 1.0, replace=replace)
