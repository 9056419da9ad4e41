"""Kinematics operators: signals as F-curves on the rig, gesture landmarks as timeline markers.

Each operator gathers its properties, calls one library function of
:mod:`ema_rig.rigging.blender.kinematics` and reports; a failure is one error
line and the scene stays as it was (the library computes before it writes).
"""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, StringProperty

from ..ema_bvh.errors import SettingsError
from .props import active_recording, poll_recording, report_failure


class EMA_OT_add_signals(bpy.types.Operator):
    """Compute kinematic signals (speeds, distances …) and key them as custom properties of the rig's
    armature, at the sample times, so the Graph Editor plots them under the animation"""

    bl_idname = "ema.add_signals"
    bl_label = "Add Signals"
    bl_options = frozenset({"REGISTER", "UNDO"})

    signals: StringProperty(name="Signals", default="T1.speed",
                            description="Comma-separated specs: T1.speed, T1.z, T1.vz, T1.accel, jaw.opening, "
                                        "UL-LL (distance), UL-LL.2d …")
    filter_hz: FloatProperty(name="Low-pass", default=20.0, min=0.0, soft_max=50.0, unit="NONE",
                             description="Low-pass the positions at this frequency (Hz) before differentiating "
                                         "(0 = no filter)")

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return poll_recording(cls, context)

    def invoke(self, context: bpy.types.Context, _event: bpy.types.Event) -> set[str]:
        return context.window_manager.invoke_props_dialog(self)

    def execute(self, context: bpy.types.Context) -> set[str]:
        from ..rigging.blender.kinematics import add_signal_curves

        try:
            names = add_signal_curves(active_recording(context.scene), self.signals, scene=context.scene,
                                      filter_hz=self.filter_hz or None)
        except Exception as exc:
            return report_failure(self, exc)
        self.report({"INFO"}, f"Keyed {len(names)} signal curves: {', '.join(names)}")
        return {"FINISHED"}


class EMA_OT_add_landmarks(bpy.types.Operator):
    """Find gesture landmarks (MVIEW lp_findgest: GONS … GOFFS) in a window or in every matching label
    interval, and mark them on the timeline"""

    bl_idname = "ema.add_landmarks"
    bl_label = "Add Landmarks"
    bl_options = frozenset({"REGISTER", "UNDO"})

    signal: StringProperty(name="Signal", default="T1.speed",
                           description="The gesture's signal: T1.speed (tangential velocity), T1.z, UL-LL …")
    source: EnumProperty(name="Search", default="LABELS",
                         items=(("LABELS", "Label Intervals", "Every matching interval of a label file"),
                                ("WINDOW", "Window", "One time window")))
    labels_path: StringProperty(name="Labels", subtype="FILE_PATH",
                                description="Label file (.lab, .TextGrid); empty = the one beside the recording")
    tier: StringProperty(name="Tier", description="TextGrid tier name (empty = the first interval tier)")
    label_match: StringProperty(name="Match", description="Regular expression the labels must match "
                                                          "(empty = all)")
    pad_s: FloatProperty(name="Pad", default=0.1, min=0.0, soft_max=0.5, unit="TIME_ABSOLUTE",
                         description="Search each interval padded by this much on both sides")
    window_start: FloatProperty(name="Start", default=0.0, unit="TIME_ABSOLUTE", description="Window start (s)")
    window_end: FloatProperty(name="End", default=1.0, unit="TIME_ABSOLUTE", description="Window end (s)")
    filter_hz: FloatProperty(name="Low-pass", default=20.0, min=0.0, soft_max=50.0,
                             description="Low-pass the positions at this frequency (Hz) first (0 = none)")
    replace: BoolProperty(name="Replace", default=True, description="Remove earlier landmark markers first")

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return poll_recording(cls, context)

    def invoke(self, context: bpy.types.Context, _event: bpy.types.Event) -> set[str]:
        return context.window_manager.invoke_props_dialog(self)

    def _labels(self, context: bpy.types.Context) -> str | None:
        from ..rigging.blender.labels import label_file_for

        if self.source != "LABELS":
            return None
        if self.labels_path:
            return bpy.path.abspath(self.labels_path)
        found = label_file_for(active_recording(context.scene))
        if found is None:
            raise SettingsError("no label file beside the recording: choose one")
        return str(found)

    def execute(self, context: bpy.types.Context) -> set[str]:
        from ..rigging.blender.kinematics import add_landmark_markers

        try:
            labels = self._labels(context)
            gestures = add_landmark_markers(
                active_recording(context.scene), self.signal, scene=context.scene, labels=labels,
                windows=None if labels is not None else [(self.window_start, self.window_end)],
                tier=self.tier or None, label_match=self.label_match or None, pad_s=self.pad_s,
                filter_hz=self.filter_hz or None, replace=self.replace)
        except Exception as exc:
            return report_failure(self, exc)
        found = sum(g.found for g in gestures)
        self.report({"INFO"}, f"{found} of {len(gestures)} gestures of {self.signal} marked on the timeline")
        return {"FINISHED"}


CLASSES = (EMA_OT_add_signals, EMA_OT_add_landmarks)
