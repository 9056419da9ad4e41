"""3D Viewport sidebar "EMA" › Live (bl_order 40): stream, rig binding, recording, start/stop and latency."""

from __future__ import annotations

import bpy

from .panel import SidebarPanel


class EMA_PT_live(SidebarPanel, bpy.types.Panel):
    """Follow a running articulograph (Lab Streaming Layer) with the rig; latency and recording"""

    bl_idname = "EMA_PT_live"
    bl_label = "Live"
    bl_order = 40
    bl_options = frozenset({"DEFAULT_CLOSED"})

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return getattr(context.scene, "ema_live", None) is not None

    def draw(self, context: bpy.types.Context) -> None:
        from ..rigging.blender.live import active_session

        layout = self.layout
        settings = context.scene.ema_live
        session = active_session()
        col = layout.column()
        col.enabled = session is None
        col.use_property_split = True
        for name in ("stream_name", "stream_type", "layout_file", "bind"):
            col.prop(settings, name)
        if settings.bind == "STREAM":
            col.prop(settings, "role_preset")
        for name in ("head_correct", "occlusal", "record_path"):
            col.prop(settings, name)
        row = layout.row(align=True)
        row.scale_y = 1.4
        if session is None:
            row.operator("ema.live_start", text="Start Live", icon="PLAY")
            return
        row.operator("ema.live_stop", text="Stop Live", icon="PAUSE")
        box = layout.box().column(align=True)
        box.label(text=session.source.label, icon="LINKED")
        lost = session.lost_since is not None
        box.label(text=session.status, icon="ERROR" if lost else "CHECKMARK")
        box.label(text=f"Samples: {session.source.samples} received, {session.shown} shown")
        lat = session.latency_ms()
        box.label(text="Latency: -" if lat is None else f"Latency: median {lat[0]:.1f} ms, p99 {lat[1]:.1f} ms")
        if session.recorder is not None:
            box.label(text=f"Recording: {session.recorder.n_samples} samples → {session.recorder.path.name}")


CLASSES = (EMA_PT_live,)
