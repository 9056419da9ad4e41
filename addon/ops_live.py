"""Live mode operators (thin glue over :mod:`ema_rig.rigging.blender.live`) and their scene settings.

Start connects to the LSL stream of the Live panel and drives the rig from a
``bpy.app.timers`` tick; Stop ends it, writes the recording and gives the coils
their animation back.  Each calls one library function; a failure is one
reported line and leaves the scene as it was.
"""

from __future__ import annotations

import bpy
from bpy.props import EnumProperty, FloatProperty, PointerProperty, StringProperty

from ..ema_bvh.errors import SettingsError
from .props import active_recording, report_failure
from .props_rig import PRESET_ITEMS

_BIND_ITEMS = (
    ("STREAM", "First Second", "Build a new rig on the first second of the stream"),
    ("RECORDING", "Active Recording", "Drive the active recording's coils and rig (its bind pose)"),
)



class EMA_PG_live(bpy.types.PropertyGroup):
    """Where the live stream comes from, what the rig is bound on, and where the session is recorded"""

    stream_name: StringProperty(name="Stream", description="LSL stream name (empty: the first stream of the type)")
    stream_type: StringProperty(name="Type", description="LSL stream type", default="EMA")
    layout_file: StringProperty(name="Layout", subtype="FILE_PATH",
                                description="Layout file (TOML/JSON) for a stream without channel labels")
    bind: EnumProperty(name="Rig", items=_BIND_ITEMS, default="STREAM",
                       description="What the live rig is bound on")
    role_preset: EnumProperty(name="Roles", items=PRESET_ITEMS, description="Coil roles for a rig built live")
    head_correct: StringProperty(name="Head Correction", description="Reference coils, comma separated (empty: none)")
    occlusal: StringProperty(name="Occlusal", description="Front, left, right coils of the occlusal plane (empty: none)")
    record_path: StringProperty(name="Record", subtype="FILE_PATH",
                                description="EST file the session is written to (empty: not recorded)")
    timeout: FloatProperty(name="Timeout", description="Seconds to wait for the stream", default=5.0, min=0.1,
                           soft_max=30.0, unit="TIME_ABSOLUTE")

    @classmethod
    def register(cls) -> None:
        bpy.types.Scene.ema_live = PointerProperty(type=cls)

    @classmethod
    def unregister(cls) -> None:
        from ..rigging.blender import live as blender_live

        if blender_live.active_session() is not None:
            blender_live.stop_live()
        del bpy.types.Scene.ema_live


def _running() -> bool:
    from ..rigging.blender.live import active_session

    return active_session() is not None


class EMA_OT_live_start(bpy.types.Operator):
    """Connect to the LSL stream and let the rig follow it live (nothing is keyed)"""

    bl_idname = "ema.live_start"
    bl_label = "Start Live"
    bl_options = frozenset({"REGISTER"})

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if _running():
            cls.poll_message_set("Live mode is running")
            return False
        return getattr(context.scene, "ema_live", None) is not None

    def execute(self, context: bpy.types.Context) -> set[str]:
        from ..rigging.blender.live import start_live
        from ..rigging.geometry.roles import ROLE_PRESETS

        s = context.scene.ema_live
        try:
            recording = active_recording(context.scene) if s.bind == "RECORDING" else None
            if s.bind == "RECORDING" and recording is None:
                raise SettingsError("no recording in this scene to drive: import one, or bind on the first second")
            session = start_live(context.scene, name=s.stream_name.strip() or None,
                                 stream_type=s.stream_type.strip() or None, recording=recording,
                                 layout=bpy.path.abspath(s.layout_file) if s.layout_file else None,
                                 record_path=bpy.path.abspath(s.record_path) if s.record_path else None,
                                 reference=s.head_correct, occlusal=s.occlusal, timeout=s.timeout,
                                 roles=ROLE_PRESETS.get(s.role_preset))
        except Exception as exc:
            return report_failure(self, exc)
        lay = session.source.layout
        self.report({"INFO"}, f"Live: {session.source.label}, {len(lay.coils)} coils at "
                              f"{session.source.sample_rate:g} Hz driving {session.collection.name}")
        return {"FINISHED"}


class EMA_OT_live_stop(bpy.types.Operator):
    """Stop live mode: close the stream, write the recording, give the coils their animation back"""

    bl_idname = "ema.live_stop"
    bl_label = "Stop Live"
    bl_options = frozenset({"REGISTER"})

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if not _running():
            cls.poll_message_set("Live mode is not running")
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        from ..rigging.blender.live import stop_live

        try:
            done = stop_live()
        except Exception as exc:
            return report_failure(self, exc)
        lat = done["latency_ms"]
        text = f"Live stopped: {done['samples']} samples, {done['shown']} shown"
        if lat is not None:
            text += f", latency median {lat[0]:.1f} ms, p99 {lat[1]:.1f} ms"
        if done["path"] is not None:
            text += f"; recorded {done['recorded']} samples to {done['path'].name}"
        self.report({"INFO"}, text)
        return {"FINISHED"}


CLASSES = (EMA_PG_live, EMA_OT_live_start, EMA_OT_live_stop)
