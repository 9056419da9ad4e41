"""Add-on state: one PointerProperty per ID type (``Scene.ema_rig``), nothing else on bpy.types."""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, PointerProperty


def _is_recording(_self: bpy.types.PropertyGroup, collection: bpy.types.Collection) -> bool:
    return hasattr(collection.get("ema_recording"), "to_dict")


class EMA_PG_scene(bpy.types.PropertyGroup):
    """Per-scene EMA settings; later features add their own groups as PointerProperties here."""

    recording: PointerProperty(
        name="Recording",
        description="Collection of the EMA recording the panels work on",
        type=bpy.types.Collection,
        poll=_is_recording,
    )
    show_coils: BoolProperty(
        name="Show Coils",
        description="List every coil with its share of invalid samples",
        default=False,
    )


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
    from ..rigging.blender_coils import recording_collections

    found = recording_collections(scene)
    return found[0] if found else None
