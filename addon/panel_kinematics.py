"""EMA sidebar › Recording › Kinematics: signals as F-curves on the rig, landmarks as timeline markers."""

from __future__ import annotations

import bpy

from .panel import RigSection
from .props import active_recording


class EMA_PT_kinematics(RigSection, bpy.types.Panel):
    """Kinematic signals on the rig (Graph Editor) and gesture landmarks on the timeline"""

    bl_idname = "EMA_PT_kinematics"
    bl_label = "Kinematics"
    bl_parent_id = "EMA_PT_recording"
    bl_options = frozenset({"DEFAULT_CLOSED"})

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return active_recording(context.scene) is not None

    def draw(self, context: bpy.types.Context) -> None:
        from ..rigging.blender.kinematics import LANDMARK_MARKERS_PROP, SIGNALS_PROP, signal_target

        layout = self.layout
        recording = active_recording(context.scene)
        try:
            target = signal_target(recording)
        except ValueError:
            target = None
        col = layout.column(align=True)
        if target is None:
            col.label(text="Build a rig to key signals on it", icon="INFO")
        else:
            col.operator("ema.add_signals", text="Add Signals…", icon="GRAPH")
            names = list(target.get(SIGNALS_PROP, []))
            if names:
                col.label(text=f"On {target.name}: {', '.join(names)}", icon="FCURVE")
        layout.operator("ema.add_landmarks", text="Add Landmarks…", icon="MARKER_HLT")
        n = len(context.scene.get(LANDMARK_MARKERS_PROP, []))
        if n:
            layout.label(text=f"{n} landmark markers", icon="CHECKMARK")


CLASSES = (EMA_PT_kinematics,)
