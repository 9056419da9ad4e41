"""ema-rig: EMA articulography recordings → BVH and animated tongue/jaw rigs in Blender.

This file is both the ``ema_rig`` Python package and the root of the Blender
extension.  It imports ``bpy`` only inside :func:`register`/:func:`unregister`,
so ``import ema_rig.ema_bvh`` works in any Python.
"""

__version__ = "0.1.0"


def register() -> None:
    from . import addon

    if hasattr(addon, "register"):
        addon.register()


def unregister() -> None:
    from . import addon

    if hasattr(addon, "unregister"):
        addon.unregister()
