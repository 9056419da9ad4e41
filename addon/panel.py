"""3D Viewport sidebar tab "EMA": the recording panel (build/evaluate/render panels follow it)."""

from __future__ import annotations

import bpy

from ..rigging.blender_coils import recording_info
from .props import active_recording


class EMA_PT_recording(bpy.types.Panel):
    """Import buttons and what the active recording holds: rate, duration, coils, gaps"""

    bl_idname = "EMA_PT_recording"
    bl_label = "Recording"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "EMA"
    bl_order = 0

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        row = layout.row(align=True)
        row.operator("ema.import_recording", text="Import", icon="IMPORT")
        row.operator("ema.import_bvh", text="Import BVH", icon="IMPORT")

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


CLASSES = (EMA_PT_recording,)
