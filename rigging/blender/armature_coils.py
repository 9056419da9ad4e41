"""Coil empties that follow an armature's bones (a BVH imported with Blender's own importer), so a rig can be built on them."""

from __future__ import annotations

import math

import bpy

from ...ema_bvh.errors import SettingsError
from .anim import object_fcurves
from .coils import ARROW_SIZE_MM, coil_role_map, new_coil_empty, remove_recording

__all__ = ["coils_from_armature"]


def _action_sample_rate(armature_ob: bpy.types.Object, scene: bpy.types.Scene) -> tuple[float, int, float]:
    """(sample rate Hz, key count, first frame) estimated from the armature's first F-curve."""
    bag = object_fcurves(armature_ob)
    if bag is None or not len(bag.fcurves):
        return 0.0, 0, float(scene.frame_start)
    fc = max(bag.fcurves, key=lambda f: len(f.keyframe_points))
    n = len(fc.keyframe_points)
    first, last = fc.range()
    fps = scene.render.fps / scene.render.fps_base
    rate = (n - 1) / (last - first) * fps if n > 1 and last > first else 0.0
    return float(rate), n, float(first)


def coils_from_armature(
    armature_ob: bpy.types.Object,
    *,
    scale: float = 1.0,
    roles: dict[str, str] | None = None,
    scene: bpy.types.Scene | None = None,
) -> bpy.types.Collection:
    """One ``EMA <coil>`` empty per leaf bone of an armature (e.g. from ``import_anim.bvh``).

    Each empty follows its bone by constraints: COPY_LOCATION of the bone head
    and COPY_ROTATION of the bone with the arrow (+Z) turned onto the bone's +Y
    (head → tail, the coil axis when the BVH End Site lies along the rest axis);
    the twist follows the bone's roll.  The empties are children of an
    ``EMA <armature> space`` empty scaled by ``scale``, so a BVH imported in mm
    can be brought to metres (``scale=0.001``).  Leaf bones are the coils: the
    dummy root of a single-root BVH (``__0``) is skipped.
    """
    if armature_ob is None or armature_ob.type != "ARMATURE":
        raise SettingsError(f"expected an armature object, got {getattr(armature_ob, 'type', armature_ob)!r}")
    scene = scene or bpy.context.scene
    name = armature_ob.name
    bones = [b.name for b in armature_ob.data.bones if not b.children]
    roles = coil_role_map(roles, tuple(bones))
    rate, n_keys, _ = _action_sample_rate(armature_ob, scene)

    remove_recording(name)
    coll = bpy.data.collections.new(f"EMA {name}")
    scene.collection.children.link(coll)
    coll["ema_recording"] = {
        "name": name,
        "source": "blender-armature",
        "file": "",
        "armature": name,
        "sample_rate_hz": rate,
        "n_frames": n_keys,
        "duration_s": n_keys / rate if rate > 0 else 0.0,
        "time_start_s": 0.0,
        "coils": bones,
        "roles": {b: roles.get(b, "") for b in bones},
        "invalid_fraction": 0.0,
        "invalid_fraction_per_coil": {b: 0.0 for b in bones},
        "never_valid": [],
        "has_orientation": True,
        "dimensions": 3,
        "space_scale": float(scale),
        "source_units": "scene",
    }
    space = bpy.data.objects.new(f"EMA {name} space", None)
    space.empty_display_type = "PLAIN_AXES"
    space.empty_display_size = ARROW_SIZE_MM * 0.001
    space.scale = (scale, scale, scale)
    space["ema_space"] = name
    coll.objects.link(space)
    arrow = ARROW_SIZE_MM * 0.001 / scale if scale > 0 else ARROW_SIZE_MM * 0.001
    for bone in bones:
        ob = new_coil_empty(bone, roles.get(bone, ""), name, arrow)
        coll.objects.link(ob)
        ob["ema_invalid_fraction"] = 0.0
        ob.parent = space
        ob.rotation_quaternion = (math.cos(-math.pi / 4), math.sin(-math.pi / 4), 0.0, 0.0)  # +Z → +Y
        loc = ob.constraints.new("COPY_LOCATION")
        loc.target, loc.subtarget, loc.head_tail = armature_ob, bone, 0.0
        loc.target_space, loc.owner_space = "WORLD", "LOCAL"
        rot = ob.constraints.new("COPY_ROTATION")
        rot.target, rot.subtarget = armature_ob, bone
        rot.mix_mode = "BEFORE"
    return coll
