"""Animation data on both sides of Blender 4.4's slotted actions: one place for writing and reading F-curves.

Blender 4.4 moved F-curves from ``Action.fcurves`` into a channelbag of an
action slot (``bpy_extras.anim_utils.action_ensure_channelbag_for_slot``);
4.2 LTS and 4.3 have only ``Action.fcurves``.  Every module that keys or reads
animation goes through :func:`new_channels`, :func:`object_fcurves` and
:func:`write_fcurve`, so the whole extension runs on 4.2 through 5.0.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import bpy
import numpy as np

from ..geometry import keys

__all__ = ["LINEAR", "evaluated_vertices", "fcurve_keys", "goto_frame", "has_slotted_actions", "new_channels",
           "object_fcurves", "write_fcurve", "write_fcurves"]

LINEAR = keys.INTERPOLATION["LINEAR"]
_JITTER = keys.KEY_TYPE["JITTER"]


def goto_frame(scene: bpy.types.Scene, frame: float) -> None:
    """Evaluate ``scene`` at a fractional scene frame (``frame_set`` with the fraction as subframe)."""
    whole = math.floor(frame)
    scene.frame_set(int(whole), subframe=float(frame - whole))


def has_slotted_actions() -> bool:
    """True on Blender 4.4 and later (actions with slots and channelbags)."""
    return "slots" in bpy.types.Action.bl_rna.properties


class _LegacyChannels:
    """The channelbag interface (``fcurves.new(..., group_name=)``, ``find``, iteration) on a pre-4.4 action."""

    def __init__(self, action: Any) -> None:
        self.fcurves = self
        self._action = action

    def new(self, data_path: str, index: int = 0, group_name: str = "") -> Any:
        return self._action.fcurves.new(data_path, index=index, action_group=group_name)

    def find(self, data_path: str, index: int = 0) -> Any:
        return self._action.fcurves.find(data_path, index=index)

    def __iter__(self):
        return iter(self._action.fcurves)

    def __len__(self) -> int:
        return len(self._action.fcurves)


def new_channels(ob: bpy.types.ID, action: bpy.types.Action, slot_name: str | None = None) -> Any:
    """Assign ``action`` to ``ob`` and return where its F-curves go (a channelbag, or the legacy action).

    4.4+: ``action`` gets a slot of its own for ``ob``, so one action can animate
    many objects.  4.2/4.3 have no slots: an action already in use gets a new
    action of its own for ``ob``, named after both.
    """
    anim = ob.animation_data_create()
    if not has_slotted_actions():
        if action.users or len(action.fcurves):
            action = bpy.data.actions.new(f"{action.name} {slot_name or ob.name}")
        anim.action = action
        return _LegacyChannels(action)
    anim.action = action
    from bpy_extras import anim_utils

    slot = action.slots.new(id_type=ob.id_type, name=slot_name or ob.name)
    anim.action_slot = slot
    return anim_utils.action_ensure_channelbag_for_slot(action, slot)


def object_fcurves(ob: bpy.types.ID) -> Any | None:
    """The F-curves animating ``ob`` (its slot's channelbag, or a pre-4.4 action's), or None."""
    anim = getattr(ob, "animation_data", None)
    if anim is None or anim.action is None:
        return None
    if not has_slotted_actions():
        return _LegacyChannels(anim.action)
    slot = anim.action_slot
    if slot is None:
        return None
    from bpy_extras import anim_utils

    return anim_utils.action_get_channelbag_for_slot(anim.action, slot)


def write_fcurve(channels: Any, data_path: str, index: int, frames: np.ndarray, values: np.ndarray, *,
                 interpolation: int = LINEAR, held: np.ndarray | None = None, group: str = "") -> Any:
    """One F-curve written in bulk: keys at ``frames`` with ``values``; ``held`` keys are typed JITTER.

    See :func:`write_fcurves`, which writes several curves on the same frames.
    """
    return write_fcurves(channels, data_path, frames, np.asarray(values)[:, None], indices=(index,),
                         interpolation=interpolation, held=held, group=group)[0]


def write_fcurves(channels: Any, data_path: str, frames: np.ndarray, values: np.ndarray, *,
                  indices: Sequence[int] | None = None, interpolation: int = LINEAR,
                  held: np.ndarray | None = None, group: str = "") -> list[Any]:
    """F-curves ``data_path[indices[j]]`` keyed at ``frames`` with the columns ``values[:, j]``.

    Two writes per curve: ``co_ui`` sets each key and moves its handles by as much,
    and fresh keys are all zero, so the handles land on the key (sorted linear keys:
    nothing for ``fc.update()`` to recompute, and the Graph Editor frames the curve
    correctly) at a third of the cost of writing ``co`` and both handles; then the
    interpolation as uint8, Blender's internal char storage (the raw fast path).
    ``held`` keys are typed JITTER.  The interleaved (frame, value) buffer is filled
    one column at a time, the frames once.
    """
    n = len(frames)
    values = np.asarray(values)
    indices = range(values.shape[1]) if indices is None else indices
    co = np.empty((n, 2), dtype=np.float32)
    co[:, 0] = frames
    flat = co.reshape(-1)
    ipo = np.full(n, interpolation, dtype=np.uint8)
    types = np.where(held, _JITTER, 0).astype(np.uint8) if held is not None and held.any() else None
    out = []
    for j, index in enumerate(indices):
        fc = channels.fcurves.new(data_path, index=index, group_name=group)
        points = fc.keyframe_points
        points.add(n)
        co[:, 1] = values[:, j]
        points.foreach_set("co_ui", flat)
        points.foreach_set("interpolation", ipo)
        if types is not None:
            points.foreach_set("type", types)
        out.append(fc)
    return out


def fcurve_keys(ob: bpy.types.Object, data_path: str, index: int = 0) -> np.ndarray | None:
    """Keys ``(K, 2)`` (frame, value) of one F-curve of ``ob``'s action (one bulk read), or None."""
    bag = object_fcurves(ob)
    if bag is None:
        return None
    fc = bag.fcurves.find(data_path, index=index)
    if fc is None:
        return None
    co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
    fc.keyframe_points.foreach_get("co", co)
    return co.reshape(-1, 2).astype(np.float64)


def evaluated_vertices(ob: bpy.types.Object, depsgraph: Any, *, relative_to: bpy.types.Object | None = None,
                       buf: np.ndarray | None = None, local: bool = False,
                       index: np.ndarray | None = None) -> np.ndarray:
    """Vertex positions ``(V, 3)`` float64 of ``ob``'s evaluated mesh (after its modifiers) at the
    current frame, in world space, in ``relative_to``'s local space, or (``local``) in ``ob``'s own;
    one bulk read into ``buf`` (float32, 3·V, reused when given).  ``index``: only these vertices are
    converted and transformed (the read is one call either way)."""
    ev = ob.evaluated_get(depsgraph)
    pos = ev.data.attributes["position"].data
    if buf is None or len(buf) != 3 * len(pos):
        buf = np.empty(3 * len(pos), dtype=np.float32)
    pos.foreach_get("vector", buf)
    v = buf.reshape(-1, 3) if index is None else buf.reshape(-1, 3)[index]
    if local:
        return v.astype(np.float64)
    m = ev.matrix_world if relative_to is None else relative_to.matrix_world.inverted() @ ev.matrix_world
    m = np.array(m, dtype=np.float64)
    return v.astype(np.float64) @ m[:3, :3].T + m[:3, 3]
