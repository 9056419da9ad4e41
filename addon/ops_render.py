"""Render operator and its settings (thin glue over :func:`~..rigging.blender.render_scene.render_open_recording`).

The video is made as ``ema-rig render`` makes it: the active recording rigged
with the Rig panel's settings in a temporary scene at the chosen frame rate,
Workbench, H.264 with the recording's sound; the open file is left as it was.
Blender's progress bar shows the frames; the render blocks until it is done.
"""

from __future__ import annotations

from pathlib import Path

import bpy

from ..ema_bvh.errors import SettingsError
from .props import active_recording, poll_recording, report_failure
from .props_render import EMA_PG_render

__all__ = ["CLASSES", "EMA_OT_render_video", "output_path"]


def output_path(context: bpy.types.Context, settings: EMA_PG_render, recording: bpy.types.Collection) -> Path:
    """The MP4 path the settings name: a file, or ``<recording>.mp4`` in a folder (``//`` = the .blend's folder)."""
    from ..rigging.blender.coils import recording_info

    raw = settings.filepath or "//"
    if raw.startswith("//") and not bpy.data.filepath:
        raise SettingsError("save the .blend first or choose an output file (// means next to the .blend)")
    path = Path(bpy.path.abspath(raw))
    if raw.endswith(("/", "\\")) or path.is_dir():
        name = bpy.path.clean_name(str(recording_info(recording).get("name") or recording.name))
        path = path / f"{name}.mp4"
    return path if path.suffix.lower() == ".mp4" else path.with_suffix(".mp4")


class EMA_OT_render_video(bpy.types.Operator):
    """Render the active recording's rig to an MP4 video with its sound, as ema-rig render does"""

    bl_idname = "ema.render_video"
    bl_label = "Render Video"
    bl_options = frozenset({"REGISTER"})

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return poll_recording(cls, context)

    def execute(self, context: bpy.types.Context) -> set[str]:
        from ..rigging.blender.render_scene import render_open_recording
        from .rig_spec import mesh_arrays_from_props, spec_from_props

        scene = context.scene
        settings = scene.ema_rig.render
        recording = active_recording(scene)
        wm = context.window_manager
        try:
            out = output_path(context, settings, recording)
            audio = (bpy.path.abspath(settings.audio_path) if settings.audio_path else None) if settings.audio \
                else False
            spec = spec_from_props(scene.ema_rig.rig, recording)
            meshes = mesh_arrays_from_props(scene.ema_rig.rig, recording)
            wm.progress_begin(0, 1)
            try:
                result = render_open_recording(
                    recording, out, spec=spec, meshes=meshes, view=settings.view,
                    resolution=tuple(settings.resolution), fps=settings.fps, audio=audio,
                    audio_offset_s=settings.audio_offset_s,
                    labels=None if settings.caption or settings.strip.strip() else False,
                    caption=settings.caption, strip=settings.strip.strip() or None, progress=lambda done, total: wm.progress_update(done / max(total, 1)))
            finally:
                wm.progress_end()
        except Exception as exc:
            return report_failure(self, exc)
        self.report({"INFO"}, f"Rendered {result.path.name}: {result.frames} frames at {result.fps:g} fps "
                              f"in {result.seconds:.1f} s")
        return {"FINISHED"}


CLASSES = (EMA_OT_render_video,)
