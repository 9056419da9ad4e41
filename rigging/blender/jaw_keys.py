"""The jaw's animation: the hinge empty keyed per sample (opening and glide) and the mandible's plottable values."""

from __future__ import annotations

import bpy
import numpy as np

from ..plan.rig_plan import RigPlan
from .anim import new_channels, write_fcurve, write_fcurves

__all__ = ["JAW_PROPS", "key_jaw_pivot", "key_jaw_values"]


#: Keyed custom properties of the mandible (the jaw's decomposition, for plotting).
JAW_PROPS = ("ema_jaw_opening_deg", "ema_jaw_protrusion_mm", "ema_jaw_lateral_mm")


def key_jaw_pivot(pivot: bpy.types.Object, plan: RigPlan, frames: np.ndarray, s: float, name: str,
                  created: list) -> None:
    """Key the pivot per sample: location = hinge + translation, rotation x = opening angle (bulk writes)."""
    motion = plan.jaw_motion
    action = bpy.data.actions.new(f"EMA jaw {name}")
    created.append(action)
    bag = new_channels(pivot, action, "EMA jaw hinge")
    loc = (motion.hinge_mm + motion.translation_mm) * s
    held = ~motion.valid
    write_fcurves(bag, "location", frames, loc, held=held, group="EMA jaw")
    write_fcurve(bag, "rotation_euler", 0, frames, np.radians(motion.opening_deg), held=held, group="EMA jaw")


def key_jaw_values(mandible: bpy.types.Object, plan: RigPlan, frames: np.ndarray, name: str,
                   created: list) -> None:
    """The mandible's plottable jaw values: opening (deg), protrusion and lateral shift (mm), keyed per sample."""
    motion = plan.jaw_motion
    values = (motion.opening_deg, motion.protrusion_mm, motion.lateral_mm)
    action = bpy.data.actions.new(f"EMA jaw values {name}")
    created.append(action)
    for prop, v in zip(JAW_PROPS, values, strict=True):
        mandible[prop] = float(v[plan.bind_frame])
    bag = new_channels(mandible, action, "EMA mandible")
    for prop, v in zip(JAW_PROPS, values, strict=True):
        write_fcurve(bag, f'["{prop}"]', 0, frames, np.asarray(v, dtype=float), held=~motion.valid, group="EMA jaw")
