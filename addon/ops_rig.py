"""Rig operators (thin glue): gather the panel's settings into a RigSpec, call ``build_rig``, report.

``build_rig`` replaces the previous rig of the recording and leaves the scene as
it was when it fails; the operator then reports the error and returns CANCELLED.
"""

from __future__ import annotations

import bpy
from bpy.props import EnumProperty

from ..rigging.geometry.roles import ROLE_PRESETS
from .props import active_recording, poll_recording, report_failure
from .props_rig import PRESET_ITEMS, recording_coils, set_roles
from .rig_spec import detect_roles, mesh_arrays_from_props, remember_roles, spec_from_props


class EMA_OT_build_rig(bpy.types.Operator):
    """Build (or rebuild) the tongue and jaw rig of the active recording from the Rig panel's settings"""

    bl_idname = "ema.build_rig"
    bl_label = "Build Rig"
    bl_options = frozenset({"REGISTER", "UNDO"})

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return poll_recording(cls, context)

    def execute(self, context: bpy.types.Context) -> set[str]:
        from ..rigging.blender.rig import build_rig

        scene = context.scene
        recording = active_recording(scene)
        props = scene.ema_rig.rig
        try:
            spec = spec_from_props(props, recording)
            rig = build_rig(recording, spec, scene=scene, meshes=mesh_arrays_from_props(props, recording))
        except Exception as exc:
            return report_failure(self, exc)
        remember_roles(props, spec)
        bones = len(rig.armature.data.bones) if rig.armature is not None else 0
        self.report({"INFO"}, f"Built {rig.collection.name}: {bones} bones, bound at sample {rig.bind_frame}")
        if rig.head_correction is not None and rig.head_correction.message:
            self.report({"INFO"}, f"Head correction: {rig.head_correction.message}")
        if rig.notes:
            self.report({"WARNING"}, "; ".join(rig.notes))
        return {"FINISHED"}


class EMA_OT_apply_role_preset(bpy.types.Operator):
    """Fill the role table from a preset, or from the coil names of the active recording"""

    bl_idname = "ema.apply_role_preset"
    bl_label = "Apply Role Preset"
    bl_options = frozenset({"REGISTER", "UNDO"})

    preset: EnumProperty(name="Preset", description="Role assignment to apply", items=PRESET_ITEMS)

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return poll_recording(cls, context)

    def execute(self, context: bpy.types.Context) -> set[str]:
        recording = active_recording(context.scene)
        rig = context.scene.ema_rig.rig
        if self.preset == "AUTO":
            roles = detect_roles(rig, recording)
            self.report({"INFO"}, f"Detected {len(roles)} roles from the coil names")
            return {"FINISHED"}
        coils = recording_coils(recording)
        preset = ROLE_PRESETS[self.preset]
        found = {role: coil for role, coil in preset.items() if coil in coils}
        missing = sorted(set(preset.values()) - set(found.values()))
        if not found:
            self.report({"ERROR"}, f"none of the {self.preset} coils ({', '.join(sorted(preset.values()))}) "
                                   f"is in the recording; coils are {', '.join(coils)}")
            return {"CANCELLED"}
        set_roles(rig, found)
        rig.role_preset = self.preset
        note = f"; not in the recording: {', '.join(missing)}" if missing else ""
        self.report({"WARNING"} if missing else {"INFO"}, f"Applied {self.preset}: {len(found)} roles{note}")
        return {"FINISHED"}


CLASSES = (EMA_OT_build_rig, EMA_OT_apply_role_preset)
