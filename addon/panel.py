"""3D Viewport sidebar tab "EMA": Recording (bl_order 0), Rig (10) with its sub-panels.

Geometry (bl_order 15): maxilla registration and mesh clean-up; Evaluate (20): evaluation,
glTF export and labels; Render takes 30.
"""

from __future__ import annotations

import math

import bpy

from ..rigging.blender.coils import recording_info
from .props import active_recording
from .props_rig import role_label


class SidebarPanel:
    """What every EMA panel shares: the 3-D view's sidebar, the EMA tab."""

    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "EMA"


class EMA_PT_recording(SidebarPanel, bpy.types.Panel):
    """Import buttons and what the active recording holds: rate, duration, coils, gaps"""

    bl_idname = "EMA_PT_recording"
    bl_label = "Recording"
    bl_order = 0

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        row = layout.row(align=True)
        row.operator("ema.import_recording", text="Import", icon="IMPORT")
        row.operator("ema.import_bvh", text="Import BVH", icon="IMPORT")
        if context.active_object is not None and context.active_object.type == "ARMATURE":
            layout.operator("ema.use_armature", icon="ARMATURE_DATA")

        settings = getattr(context.scene, "ema_rig", None)
        if settings is not None:
            layout.prop(settings, "recording", text="")
        info = recording_info(active_recording(context.scene))
        if not info:
            layout.label(text="No recording in this scene", icon="INFO")
            return

        col = layout.column(align=True)
        col.label(text=f"Source: {info.get('source', '?')}")
        col.label(text=f"Rate: {info.get('sample_rate_hz', 0.0):g} Hz")
        col.label(text=f"Duration: {info.get('duration_s', 0.0):.2f} s ({info.get('n_frames', 0)} samples)")
        coils = info.get("coils", [])
        col.label(text=f"Coils: {len(coils)}")
        col.label(text=f"Invalid: {100.0 * info.get('invalid_fraction', 0.0):.1f} %")
        never = info.get("never_valid", [])
        if never:
            col.label(text=f"Never valid: {', '.join(never)}", icon="ERROR")

        if settings is None:
            return
        layout.prop(settings, "show_coils", icon="TRIA_DOWN" if settings.show_coils else "TRIA_RIGHT")
        if settings.show_coils:
            roles = info.get("roles", {})
            shares = info.get("invalid_fraction_per_coil", {})
            grid = layout.grid_flow(row_major=True, columns=3, even_columns=False, align=True)
            for coil in coils:
                grid.label(text=coil)
                grid.label(text=roles.get(coil, "") or "-")
                grid.label(text=f"{100.0 * shares.get(coil, 0.0):.1f} %")


def _rig_collection(recording: bpy.types.Collection | None) -> bpy.types.Collection | None:
    """The rig built for ``recording`` (None if none yet)."""
    from ..rigging.blender.rig import rig_collections

    found = rig_collections(recording) if recording is not None else []
    return found[0] if found else None


class RigSection(SidebarPanel):
    """A sidebar panel that needs the add-on's scene settings."""

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return getattr(context.scene, "ema_rig", None) is not None


class EMA_PT_rig(RigSection, bpy.types.Panel):
    """Build the tongue and jaw rig of the active recording; roles, meshes and options below"""

    bl_idname = "EMA_PT_rig"
    bl_label = "Rig"
    bl_order = 10

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        recording = active_recording(context.scene)
        if recording is None:
            layout.label(text="Import a recording to build a rig", icon="INFO")
            return
        rig = _rig_collection(recording)
        col = layout.column(align=True)
        col.scale_y = 1.4
        col.operator("ema.build_rig", text="Rebuild Rig" if rig else "Build Rig", icon="ARMATURE_DATA")
        if rig is not None:
            layout.label(text=f"{rig.name}: {len(rig.all_objects)} objects", icon="CHECKMARK")


class EMA_PT_rig_roles(RigSection, bpy.types.Panel):
    """Which coil plays which articulatory role"""

    bl_idname = "EMA_PT_rig_roles"
    bl_label = "Roles"
    bl_parent_id = "EMA_PT_rig"
    bl_order = 0

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        rig = context.scene.ema_rig.rig
        row = layout.row(align=True)
        row.prop(rig, "role_preset", text="")
        row.operator("ema.apply_role_preset", text="Apply", icon="CHECKMARK").preset = rig.role_preset
        if not len(rig.roles):
            layout.label(text="Roles are detected from the coil names", icon="INFO")
            return
        col = layout.column(align=True)
        for item in rig.roles:
            col.prop(item, "coil_choice", text=role_label(item.role))


class EMA_PT_rig_meshes(RigSection, bpy.types.Panel):
    """Tongue, maxilla and mandible: built-in, from a file (units, axes) or a mesh object of the scene"""

    bl_idname = "EMA_PT_rig_meshes"
    bl_label = "Meshes"
    bl_parent_id = "EMA_PT_rig"
    bl_order = 1
    bl_options = frozenset({"DEFAULT_CLOSED"})

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        rig = context.scene.ema_rig.rig
        for part in ("tongue", "maxilla", "mandible"):
            mesh = getattr(rig, part)
            box = layout.box()
            box.prop(mesh, "source", text=part.capitalize())
            if mesh.source == "FILE":
                box.prop(mesh, "filepath", text="")
                row = box.row(align=True)
                row.prop(mesh, "units", text="")
                row.prop(mesh, "axes", text="")
            elif mesh.source == "OBJECT":
                box.prop(mesh, "object", text="")


class EMA_PT_rig_options(RigSection, bpy.types.Panel):
    """Bind sample, chain, jaw hinge, markers, tongue curve, skin weights and palate collision"""

    bl_idname = "EMA_PT_rig_options"
    bl_label = "Options"
    bl_parent_id = "EMA_PT_rig"
    bl_order = 2
    bl_options = frozenset({"DEFAULT_CLOSED"})

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        layout.use_property_split = True
        rig = context.scene.ema_rig.rig
        for name in ("bind_frame", "chain_bones", "tongue_curve", "skin_weights", "collision",
                     "root_follows_jaw", "volume_preserve", "head_correct", "jaw_mode", "hinge_mode"):
            layout.prop(rig, name)
        if rig.hinge_mode == "GIVEN":
            layout.prop(rig, "hinge_mm")
        layout.prop(rig, "markers")
        if rig.markers:
            layout.prop(rig, "marker_radius_mm")


class EMA_PT_geometry(RigSection, bpy.types.Panel):
    """Fit a maxilla mesh onto the recording's palate contour; clean and decimate the active mesh"""

    bl_idname = "EMA_PT_geometry"
    bl_label = "Geometry"
    bl_order = 15
    bl_options = frozenset({"DEFAULT_CLOSED"})

    def draw(self, context: bpy.types.Context) -> None:
        from .ops_geometry import RMS_PROP

        layout = self.layout
        settings = context.scene.ema_rig
        layout.prop(settings, "maxilla")
        row = layout.row(align=True)
        row.prop(settings, "use_incisor")
        row.prop(settings, "carry_selected")
        layout.operator("ema.register_maxilla", icon="SNAP_ON")
        if settings.maxilla is not None and RMS_PROP in settings.maxilla:
            layout.label(text=f"Last fit: rms {float(settings.maxilla[RMS_PROP]):.2f} mm", icon="CHECKMARK")
        layout.separator()
        layout.prop(settings, "target_vertices")
        layout.operator("ema.prepare_mesh", icon="MOD_DECIM").target_vertices = settings.target_vertices


class EMA_PT_evaluate(RigSection, bpy.types.Panel):
    """How well the rig follows the coils (last mean r), glTF export and label markers"""

    bl_idname = "EMA_PT_evaluate"
    bl_label = "Evaluate"
    bl_order = 20

    def draw(self, context: bpy.types.Context) -> None:
        from ..rigging.blender.evaluate import OFFSET_PROP, RESULT_PROP

        layout = self.layout
        recording = active_recording(context.scene)
        rig = _rig_collection(recording)
        if rig is None:
            layout.label(text="Build a rig to evaluate or export it", icon="INFO")
        else:
            col = layout.column(align=True)
            props = context.scene.ema_rig.rig
            col.prop(props, "eval_leave_out")
            op = col.operator("ema.evaluate_rig", text="Evaluate", icon="GRAPH")
            op.leave_out = props.eval_leave_out
            if RESULT_PROP in rig:
                r, offset = float(rig[RESULT_PROP]), float(rig.get(OFFSET_PROP, float("nan")))
                text = "Mean r: n/a" if math.isnan(r) else f"Mean r {r:.3f}"
                if not math.isnan(offset):
                    text += f", offset {offset:.2f} mm"
                col.label(text=text, icon="CHECKMARK")
            layout.operator("ema.export_gltf", text="Export glTF", icon="EXPORT")
        if recording is not None:
            layout.operator("ema.add_labels", text="Add Labels", icon="MARKER_HLT")


class EMA_PT_render(RigSection, bpy.types.Panel):
    """Render the active recording to an MP4 video with its sound (as ema-rig render)"""

    bl_idname = "EMA_PT_render"
    bl_label = "Render"
    bl_order = 30
    bl_options = frozenset({"DEFAULT_CLOSED"})

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        if active_recording(context.scene) is None:
            layout.label(text="Import a recording to render it", icon="INFO")
            return
        settings = context.scene.ema_rig.render
        layout.use_property_split = True
        layout.prop(settings, "filepath")
        layout.prop(settings, "view")
        layout.prop(settings, "resolution")
        layout.prop(settings, "fps")
        layout.prop(settings, "audio")
        if settings.audio:
            layout.prop(settings, "audio_path")
            layout.prop(settings, "audio_offset_s")
        layout.prop(settings, "caption")
        layout.prop(settings, "strip")
        layout.operator("ema.render_video", icon="RENDER_ANIMATION")


CLASSES = (EMA_PT_recording, EMA_PT_rig, EMA_PT_rig_roles, EMA_PT_rig_meshes, EMA_PT_rig_options, EMA_PT_geometry,
           EMA_PT_evaluate, EMA_PT_render)
