"""Add-on state: one PointerProperty per ID type (``Scene.ema_rig``), nothing else on bpy.types."""

from __future__ import annotations

import traceback

import bpy
from bpy.props import BoolProperty, IntProperty, PointerProperty

from ..ema_bvh.errors import failure_line, is_reported
from .props_render import EMA_PG_render
from .props_rig import EMA_PG_rig


def _is_recording(_self: bpy.types.PropertyGroup, collection: bpy.types.Collection) -> bool:
    return hasattr(collection.get("ema_recording"), "to_dict")


def _is_mesh(_self: bpy.types.PropertyGroup, ob: bpy.types.Object) -> bool:
    return ob.type == "MESH"


def _recording_changed(self: EMA_PG_scene, _context: bpy.types.Context | None) -> None:
    """Keep the role table when it fits the new recording's coils, else detect roles afresh."""
    from .props_rig import recording_coils, roles_fit
    from .rig_spec import detect_roles

    if self.recording is not None and not roles_fit(self.rig, recording_coils(self.recording)):
        detect_roles(self.rig, self.recording)


class EMA_PG_scene(bpy.types.PropertyGroup):
    """Per-scene EMA settings; later features add their own groups as PointerProperties here."""

    recording: PointerProperty(
        name="Recording",
        description="Collection of the EMA recording the panels work on",
        type=bpy.types.Collection,
        poll=_is_recording,
        update=_recording_changed,
    )
    show_coils: BoolProperty(
        name="Show Coils",
        description="List every coil with its share of invalid samples",
        default=False,
    )
    rig: PointerProperty(type=EMA_PG_rig, name="Rig", description="Settings of the rig the Build button makes")
    maxilla: PointerProperty(
        name="Maxilla", type=bpy.types.Object, poll=_is_mesh,
        description="Maxilla mesh object that Register to EMA moves onto the recording's palate contour",
    )
    use_incisor: BoolProperty(
        name="Incisor Landmark", default=True,
        description="Tie the maxilla's incisal point to the upper-incisor coil (when the recording has one)",
    )
    carry_selected: BoolProperty(
        name="Carry Selected", default=False,
        description="Move the other selected mesh objects (e.g. an MRI tongue) with the maxilla",
    )
    target_vertices: IntProperty(
        name="Target Vertices", default=7000, min=4,
        description="Vertex count Clean and Decimate reduces the active mesh to",
    )
    render: PointerProperty(type=EMA_PG_render, name="Render", description="Settings of the Render section")


CLASSES = (EMA_PG_scene,)


def register_properties() -> None:
    bpy.types.Scene.ema_rig = PointerProperty(type=EMA_PG_scene, name="EMA Rig")


def unregister_properties() -> None:
    if hasattr(bpy.types.Scene, "ema_rig"):
        del bpy.types.Scene.ema_rig


def active_recording(scene: bpy.types.Scene) -> bpy.types.Collection | None:
    """The recording the panels work on: the chosen one, else the scene's only/first recording."""
    settings = getattr(scene, "ema_rig", None)
    if settings is not None and settings.recording is not None:
        return settings.recording
    from ..rigging.blender.coils import recording_collections

    found = recording_collections(scene)
    return found[0] if found else None


def poll_recording(cls: type[bpy.types.Operator], context: bpy.types.Context) -> bool:
    """An operator's poll: True with a recording in the scene, else False with "Import an EMA recording first"."""
    if active_recording(context.scene) is None:
        cls.poll_message_set("Import an EMA recording first")
        return False
    return True


def report_failure(op: bpy.types.Operator, exc: BaseException) -> set[str]:
    """Report ``exc`` as the operator's one-line error and return CANCELLED (every operator's ``except``).

    A failure the user can fix (:data:`~..ema_bvh.errors.REPORTED`) shows its message; anything else is
    a bug: its traceback goes to Blender's console and the line says so (as rigify's Generate does).
    """
    if not is_reported(exc):
        traceback.print_exception(exc)
    op.report({"ERROR"}, failure_line(exc))
    return {"CANCELLED"}
