"""Blender operators, panels and properties: thin glue over :mod:`ema_rig.rigging`.

Everything the add-on registers is listed once, in :data:`CLASSES` (property
groups first, so the PointerProperty types exist before the classes using them).
"""

from __future__ import annotations

import bpy

from . import (
    ops_eval,
    ops_geometry,
    ops_import,
    ops_kinematics,
    ops_live,
    ops_render,
    ops_rig,
    panel,
    panel_kinematics,
    panel_live,
    props,
    props_render,
    props_rig,
)

CLASSES: tuple[type, ...] = (
    *props_rig.CLASSES,
    *props_render.CLASSES,
    *props.CLASSES,
    *ops_import.CLASSES,
    *ops_rig.CLASSES,
    *ops_eval.CLASSES,
    *ops_geometry.CLASSES,
    *ops_render.CLASSES,
    *ops_kinematics.CLASSES,
    *ops_live.CLASSES,
    *panel.CLASSES,
    *panel_kinematics.CLASSES,  # after panel.CLASSES: their parent panels register first
    *panel_live.CLASSES,
)


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    props.register_properties()
    ops_import.register_menus()


def unregister() -> None:
    ops_import.unregister_menus()
    props.unregister_properties()
    for cls in reversed(CLASSES):
        if getattr(cls, "is_registered", False):
            bpy.utils.unregister_class(cls)
