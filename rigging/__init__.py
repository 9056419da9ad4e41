"""Rig geometry (pure numpy/trimesh) and the builders that create Blender data.

``build_rig`` and ``Rig`` need Blender (``bpy``) and are imported on first use,
so the pure modules (``rigging.geometry``, ``rigging.roles``, ``rigging.spec``)
work in any Python.
"""

from __future__ import annotations

from typing import Any

__all__ = ["Rig", "RigSpec", "build_rig"]


def __getattr__(name: str) -> Any:
    if name in ("build_rig", "Rig"):
        from . import blender_rig

        return getattr(blender_rig, name)
    if name == "RigSpec":
        from .spec import RigSpec

        return RigSpec
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
