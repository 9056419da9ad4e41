"""EMA coils as animated empties in Blender: one collection per recording.

Every coil becomes an Empty ``EMA <coil>`` (a single arrow whose local +Z is
the coil axis) with custom properties ``ema_coil``, ``ema_role`` and
``ema_recording``; the collection ``EMA <recording>`` carries the recording's
description under ``ema_recording``.  Code downstream (rig builder, evaluation,
panel) finds coils by these properties, never by object name.

Keys are written in bulk on 5.0 slotted actions (one action per recording,
one slot per coil) at the exact sample times, so playback is real time at any
scene frame rate.  Orientation is keyed as a quaternion (``rotation_mode =
'QUATERNION'``): the swing rotation taking +Z to the coil axis, signs kept
continuous, no twist (see :func:`..geometry.keys.swing_quaternions`).  Only w, x and y
are keyed: the swing about an axis perpendicular to +Z has z = 0.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import bpy
import numpy as np

from ...ema_bvh.errors import SettingsError
from ...ema_bvh.recording import Recording
from ..geometry import keys
from .anim import new_channels, write_fcurve, write_fcurves

__all__ = [
    "ARROW_SIZE_MM",
    "add_recording",
    "find_coils",
    "objects_by_role",
    "recording_collections",
    "recording_info",
    "rekey_recording",
    "remove_recording",
]

#: Length of a coil's arrow (mm, before ``scale``).
ARROW_SIZE_MM = 5.0
#: Name of the animated 0/1 custom property that says whether a sample was valid.
VALID_PROP = "ema_valid"

_CONSTANT = keys.INTERPOLATION["CONSTANT"]


# ----------------------------------------------------------------- lookup
def recording_info(collection: bpy.types.Collection | None) -> dict[str, Any]:
    """The ``ema_recording`` description of a recording collection as a plain dict ({} if none)."""
    if collection is None:
        return {}
    meta = collection.get("ema_recording")
    return meta.to_dict() if hasattr(meta, "to_dict") else {}


def recording_collections(scene: bpy.types.Scene | None = None) -> list[bpy.types.Collection]:
    """Recording collections (those carrying ``ema_recording``), of ``scene`` or of the whole file."""
    pool = bpy.data.collections if scene is None else scene.collection.children_recursive
    return [c for c in pool if hasattr(c.get("ema_recording"), "to_dict")]


def find_coils(collection: bpy.types.Collection) -> dict[str, bpy.types.Object]:
    """``{coil name: object}`` for the coil objects of a recording, found by ``ema_coil``."""
    return {ob["ema_coil"]: ob for ob in collection.all_objects if "ema_coil" in ob}


def objects_by_role(collection: bpy.types.Collection) -> dict[str, bpy.types.Object]:
    """``{role: object}`` for the coils that have a role; ValueError if a role is given twice."""
    found: dict[str, bpy.types.Object] = {}
    for ob in collection.all_objects:
        role = ob.get("ema_role", "")
        if "ema_coil" not in ob or not role:
            continue
        if role in found:
            raise SettingsError(f"role {role!r} is carried by both {found[role].name!r} and {ob.name!r}")
        found[role] = ob
    return found


# ----------------------------------------------------------------- removal
def remove_collection_tree(collection: bpy.types.Collection) -> None:
    """Delete a collection, its child collections, their objects and the actions, data and node groups
    (the collision's Geometry Nodes) only they used."""
    colls = [collection, *collection.children_recursive]
    objects = {ob for c in colls for ob in c.objects}
    actions = {ob.animation_data.action for ob in objects if ob.animation_data and ob.animation_data.action}
    datas = {ob.data for ob in objects if ob.data is not None}
    trees = {m.node_group for ob in objects for m in ob.modifiers if m.type == "NODES" and m.node_group is not None}
    for ob in objects:
        bpy.data.objects.remove(ob, do_unlink=True)
    for act in actions:
        if act.users == 0:
            bpy.data.actions.remove(act)
    for tree in trees:
        if tree.users == 0:
            bpy.data.node_groups.remove(tree)
    for data in datas:
        pool = getattr(bpy.data, _DATA_POOLS.get(type(data).__name__, ""), None)
        if pool is not None and data.users == 0:
            pool.remove(data)
    for c in reversed(colls):
        bpy.data.collections.remove(c)


#: ``bpy.data`` collection holding each kind of object data the rig may create.
_DATA_POOLS = {
    "Mesh": "meshes",
    "Curve": "curves",
    "Armature": "armatures",
    "Camera": "cameras",
    "Light": "lights",
    "Lattice": "lattices",
}


def _collections_named(name: str) -> list[bpy.types.Collection]:
    return [c for c in recording_collections() if recording_info(c).get("name") == name]


def remove_recording(name: str) -> int:
    """Delete every recording collection called ``name`` (by its metadata), with its objects; count removed."""
    old = _collections_named(name)
    for c in old:
        remove_collection_tree(c)
    return len(old)


# ----------------------------------------------------------------- creation helpers
def _recording_name(rec: Recording) -> str:
    for key in ("name", "path", "file"):
        value = rec.meta.get(key)
        if value:
            return Path(str(value)).stem if key != "name" else str(value)
    return rec.source or "recording"


def new_coil_empty(coil: str, role: str, name: str, size: float) -> bpy.types.Object:
    """A coil's empty (a single arrow along its axis) tagged with its coil name, role and recording."""
    ob = bpy.data.objects.new(f"EMA {coil}", None)
    ob.empty_display_type = "SINGLE_ARROW"
    ob.empty_display_size = size
    ob.rotation_mode = "QUATERNION"
    ob["ema_coil"] = coil
    ob["ema_role"] = role
    ob["ema_recording"] = name
    ob["ema_never_valid"] = False
    return ob


def coil_role_map(roles: Mapping[str, str] | None, coils: tuple[str, ...]) -> dict[str, str]:
    """``{coil: role}`` checked against the coils (SettingsError for a coil the recording does not have)."""
    roles = dict(roles or {})
    unknown = sorted(set(roles) - set(coils))
    if unknown:
        raise SettingsError(f"roles given for unknown coils {unknown}; coils are {list(coils)}")
    taken: dict[str, str] = {}
    for coil, role in roles.items():
        if role and role in taken:
            raise SettingsError(f"role {role!r} given to both {taken[role]!r} and {coil!r}")
        taken[role] = coil
    return roles


def _rename_clean(collection: bpy.types.Collection, name: str, action: bpy.types.Action | None) -> None:
    """Give the objects of a freshly built recording their plain names once the old one is gone."""
    collection.name = f"EMA {name}"
    if action is not None:
        action.name = f"EMA {name}"
    for ob in collection.objects:
        coil = ob.get("ema_coil")
        if coil is not None:
            ob.name = f"EMA {coil}"


# ----------------------------------------------------------------- add_recording
def _key_values(rec: Recording, scale: float) -> tuple[np.ndarray, np.ndarray | None]:
    """Positions (Blender units) and swing quaternions per sample and coil, invalid samples held.

    When every sample is valid there is nothing to hold: the recording's own arrays
    go in (the same values, without hold_invalid's gathered copy).
    """
    all_valid = bool(rec.valid.all())
    positions = (rec.positions if all_valid else keys.hold_invalid(rec.positions, rec.valid)) * scale
    quats = None
    if rec.orientations is not None:
        if all_valid:
            axes = rec.orientations
        else:
            axes = keys.hold_invalid(rec.orientations, rec.valid)
            axes[:, keys.never_valid(rec.valid)] = (0.0, 0.0, 1.0)
        quats = keys.swing_quaternions(axes)
    return positions, quats


def _key_coil(ob: bpy.types.Object, c: int, coil: str, rec: Recording, positions: np.ndarray,
              quats: np.ndarray | None, frames: np.ndarray, action: bpy.types.Action) -> None:
    """Key coil ``c`` of ``rec`` on ``ob``: location, swing quaternion, ``ema_valid`` (bulk writes)."""
    ob[VALID_PROP] = 1
    ob.location = positions[0, c]
    held = ~rec.valid[:, c]
    bag = new_channels(ob, action, f"EMA {coil}")
    group = f"EMA {coil}"
    write_fcurves(bag, "location", frames, positions[:, c], held=held, group=group)
    if quats is not None:
        ob.rotation_quaternion = quats[0, c]
        # z stays 0 for a swing away from +Z
        write_fcurves(bag, "rotation_quaternion", frames, quats[:, c, :3], held=held, group=group)
    steps = keys.change_points(rec.valid[:, c])
    write_fcurve(bag, f'["{VALID_PROP}"]', 0, frames[steps], rec.valid[steps, c].astype(np.float64),
                 interpolation=_CONSTANT, group=group)


def rekey_recording(collection: bpy.types.Collection, rec: Recording, frames: np.ndarray) -> None:
    """Replace the coils' keys of a recording collection with ``rec``'s positions (same coils and samples).

    Used to move a raw recording into the head frame in place: the collection and
    its coil objects stay (so references to them stay valid), only their animation
    changes (one new action, the old one removed), and the collection's metadata
    says the recording is now head-corrected.  Coils never valid before keep their keys.
    """
    info = recording_info(collection)
    scale = float(info.get("scale_m_per_mm", 0.001))
    coil_obs = find_coils(collection)
    positions, quats = _key_values(rec, scale)
    name = str(info.get("name", collection.name))
    old = {ob.animation_data.action for ob in coil_obs.values()
           if ob.animation_data is not None and ob.animation_data.action is not None}
    action = bpy.data.actions.new(f"EMA {name}")
    action["ema_recording"] = name
    frames = np.asarray(frames, dtype=float)
    for c, coil in enumerate(rec.coils):
        ob = coil_obs.get(coil)
        if ob is None or ob.get("ema_never_valid") or not rec.valid[:, c].any():
            continue
        if ob.animation_data is not None:
            ob.animation_data.action = None
        _key_coil(ob, c, coil, rec, positions, quats, frames, action)
    for a in old:
        if a.users == 0:
            bpy.data.actions.remove(a)
    action.name = f"EMA {name}"
    meta = keys.recording_metadata(rec, name, {c: str(ob.get("ema_role", "")) for c, ob in coil_obs.items()},
                                   scale)
    for key in ("head_corrected", "head_correction", "invalid_fraction", "invalid_fraction_per_coil"):
        info[key] = meta[key]
    collection["ema_recording"] = info


def add_recording(
    rec: Recording,
    *,
    scene: bpy.types.Scene | None = None,
    name: str | None = None,
    roles: dict[str, str] | None = None,
    scale: float = 0.001,
    frame_start: int = 1,
    set_frame_range: bool = True,
) -> bpy.types.Collection:
    """Create the collection ``EMA <name>`` with one animated arrow empty per coil.

    Positions are multiplied by ``scale`` (mm → m by default); key k sits on
    scene frame ``frame_start + (t_k - t_0) * fps / fps_base``.  Invalid samples
    hold the last valid value (a leading gap the first valid one), are keyed
    with type JITTER, and the animated 0/1 property ``ema_valid`` marks them.
    A coil that is never valid stays at the origin, hidden, ``ema_never_valid``.
    Re-adding a recording of the same name replaces the old collection; if
    building fails, the scene is left as it was.
    """
    scene = scene or bpy.context.scene
    name = name or _recording_name(rec)
    roles = coil_role_map(roles, rec.coils)
    render = scene.render
    frames = keys.scene_frames(rec.times, render.fps, render.fps_base, frame_start)
    positions, quats = _key_values(rec, scale)
    dead = keys.never_valid(rec.valid)
    invalid = rec.invalid_fraction()
    old = _collections_named(name)

    created: list[bpy.types.ID] = []
    try:
        coll = bpy.data.collections.new(f"EMA {name}")
        created.append(coll)
        coll["ema_recording"] = keys.recording_metadata(rec, name, roles, scale)
        action = bpy.data.actions.new(f"EMA {name}") if rec.n_frames else None
        if action is not None:
            created.append(action)
            action["ema_recording"] = name
        for c, coil in enumerate(rec.coils):
            ob = new_coil_empty(coil, roles.get(coil, ""), name, ARROW_SIZE_MM * scale)
            created.append(ob)
            coll.objects.link(ob)
            ob["ema_invalid_fraction"] = invalid[coil]
            if dead[c] or action is None:
                ob["ema_never_valid"] = bool(dead[c])
                ob.hide_viewport = ob.hide_render = bool(dead[c])
                continue
            _key_coil(ob, c, coil, rec, positions, quats, frames, action)
    except BaseException:
        for block in reversed(created):
            _remove_id(block)
        raise

    for c in old:  # the old recording of this name goes only once the new one is complete
        remove_collection_tree(c)
    scene.collection.children.link(coll)
    _rename_clean(coll, name, action)
    if set_frame_range and rec.n_frames:
        scene.frame_start = int(frame_start)
        scene.frame_end = max(int(frame_start), math.ceil(frames[-1] - 1e-6))
    return coll


def _remove_id(block: bpy.types.ID) -> None:
    """Undo one data-block created by a failed :func:`add_recording`."""
    if isinstance(block, bpy.types.Object):
        bpy.data.objects.remove(block, do_unlink=True)
    elif isinstance(block, bpy.types.Action):
        bpy.data.actions.remove(block)
    elif isinstance(block, bpy.types.Collection):
        bpy.data.collections.remove(block)
