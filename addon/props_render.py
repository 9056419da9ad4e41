"""Settings of the Render section (``Scene.ema_rig.render``): output, view, size, rate, sound, captions."""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntVectorProperty, StringProperty

__all__ = ["CLASSES", "EMA_PG_render"]

_VIEWS = (
    ("sagittal", "Sagittal", "Orthographic midsagittal view, face to the left"),
    ("oblique", "Oblique", "Perspective view from front-left-above"),
    ("both", "Both", "Sagittal and oblique side by side"),
)


class EMA_PG_render(bpy.types.PropertyGroup):
    """Settings of the Render section (``Scene.ema_rig.render``)."""

    filepath: StringProperty(name="Output", subtype="FILE_PATH", default="//",
                             description="MP4 file to write (a folder: <recording>.mp4 in it; // = next to the .blend)")
    resolution: IntVectorProperty(name="Resolution", size=2, default=(640, 360), min=16, soft_max=3840,
                                  description="Width and height of one view in pixels")
    fps: FloatProperty(name="Frame Rate", default=25.0, min=1.0, soft_max=120.0,
                       description="Frames per second of the video")
    view: EnumProperty(name="View", items=_VIEWS, default="sagittal")
    audio: BoolProperty(name="Audio", default=True,
                        description="Add the recording's sound (the .wav next to its file, or the file below)")
    audio_path: StringProperty(name="Sound File", subtype="FILE_PATH", default="",
                               description="WAV file to use instead of the one found next to the recording")
    audio_offset_s: FloatProperty(name="Audio Offset", default=0.0, unit="TIME_ABSOLUTE",
                                  description="EMA time of the first audio sample (s)")
    strip: StringProperty(name="Data Strip", default="",
                          description="Rows of a strip under the view: waveform or spectrogram, then signals "
                                      "such as T1.z, T1.speed, UL-LL (comma-separated; empty for none); "
                                      "the labels found next to the recording come as its last row")
    caption: BoolProperty(name="Captions", default=False,
                          description="Show the labels found next to the recording as captions")


CLASSES = (EMA_PG_render,)
