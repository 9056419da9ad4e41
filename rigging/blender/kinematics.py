"""Kinematic signals as F-curves on the rig, gesture landmarks as timeline markers.

:func:`add_signal_curves` computes signals (:mod:`ema_rig.ema_bvh.kinematics`)
from a recording collection's coils and writes each column as an animated custom
property of the rig's armature object (named like the CSV column, ``T1.speed
(mm/s)``), keyed at the recording's sample times exactly as the coils are
(:mod:`.coils`), so the Graph Editor plots them under the animation.
Invalid samples hold the last valid value and are JITTER keys, as for the coils.
:func:`add_landmark_markers` finds gestures (:mod:`ema_rig.ema_bvh.landmarks`)
and puts a timeline marker on the frame nearest each landmark (``MAXC p``).
Both compute everything before touching the scene, and undo what they made if
writing fails, so a failure leaves the scene as it was.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import bpy
import numpy as np
from bpy_extras import anim_utils

from ...ema_bvh.errors import SettingsError
from ...ema_bvh.kinematics import Palate, compute_signals, parse_signal, smooth
from ...ema_bvh.labels import Label, read_labels
from ...ema_bvh.landmarks import (
    LANDMARKS,
    Gesture,
    GestureFinder,
    Thresholds,
    gestures_for_labels,
    landmark_signal,
)
from ..geometry import keys
from .anim import new_channels, write_fcurve
from .coils import recording_info
from .labels import add_label_markers, remove_label_markers

__all__ = ["LANDMARK_MARKERS_PROP", "SIGNALS_PROP", "add_landmark_markers", "add_signal_curves", "remove_landmark_markers",
           "remove_signal_curves", "signal_target"]

#: Object property listing the custom properties :func:`add_signal_curves` made.
SIGNALS_PROP = "ema_signals"
#: Scene property listing the ``"frame name"`` of every landmark marker.
LANDMARK_MARKERS_PROP = "ema_landmark_markers"


def signal_target(recording: bpy.types.Collection) -> bpy.types.Object:
    """The object the signals go on: the rig's armature, else the armature the recording came from."""
    from .rig import find_rig

    rig = find_rig(recording)
    if rig is not None and rig.armature is not None:
        return rig.armature
    source = bpy.data.objects.get(str(recording_info(recording).get("armature", "")))
    if source is not None and source.type == "ARMATURE":
        return source
    raise SettingsError(f"{recording.name!r} has no rig: build the rig first (the signals go on its armature)")


def _channelbag(ob: bpy.types.Object, name: str, created: list) -> Any:
    anim = ob.animation_data
    if anim is not None and anim.action is not None:
        slot = getattr(anim, "action_slot", None)
        if slot is None:  # pragma: no cover - Blender < 4.4
            return _LegacyBag(anim.action)
        return anim_utils.action_ensure_channelbag_for_slot(anim.action, slot)
    action = bpy.data.actions.new(f"EMA signals {name}")
    created.append(action)
    return new_channels(ob, action, f"EMA signals {name}")


class _LegacyBag:  # pragma: no cover - Blender < 4.4
    def __init__(self, action: Any) -> None:
        self.fcurves = action.fcurves


def _curves(ob: bpy.types.Object) -> Any:
    anim = ob.animation_data
    if anim is None or anim.action is None:
        return None
    slot = getattr(anim, "action_slot", None)
    bag = anim_utils.action_get_channelbag_for_slot(anim.action, slot) if slot is not None else None
    return bag.fcurves if bag is not None else getattr(anim.action, "fcurves", None)


def remove_signal_curves(ob: bpy.types.Object) -> int:
    """Remove the properties and F-curves an earlier :func:`add_signal_curves` put on ``ob``; how many went."""
    names = list(ob.get(SIGNALS_PROP, []))
    curves = _curves(ob)
    for name in names:
        if curves is not None:
            fc = curves.find(f'["{name}"]')
            if fc is not None:
                curves.remove(fc)
        if name in ob:
            del ob[name]
    if SIGNALS_PROP in ob:
        del ob[SIGNALS_PROP]
    return len(names)


def add_signal_curves(recording: bpy.types.Collection, signals: Sequence[str] | str, *,
                      scene: bpy.types.Scene | None = None, filter_hz: float | None = 20.0,
                      palate: Palate | np.ndarray | None = None, replace: bool = True) -> list[str]:
    """Signals as animated custom properties of :func:`signal_target`; returns the property names.

    ``signals`` as for :func:`~ema_rig.ema_bvh.kinematics.compute_signals` (``"T1.speed,UL-LL"``);
    positions are low-passed at ``filter_hz`` first.  ``replace`` removes the
    signals of an earlier call first.
    """
    from .rig_read import recording_from_collection

    scene = scene or bpy.context.scene
    ob = signal_target(recording)
    rec, frames = recording_from_collection(recording, scene)
    columns = [c for s in compute_signals(rec, signals, filter_hz=filter_hz, palate=palate) for c in s.columns()]
    if not columns:  # pragma: no cover - compute_signals refuses an empty list
        raise SettingsError("no signals")
    values = np.column_stack([c[1] for c in columns])
    ok = np.isfinite(values)
    dead = [name for (name, _), any_ok in zip(columns, ok.any(axis=0), strict=True) if not any_ok]
    if dead:
        raise SettingsError(f"no valid sample for {', '.join(dead)}")
    held = keys.hold_invalid(values[:, :, None], ok)[:, :, 0]
    if replace:
        remove_signal_curves(ob)
    created: list[Any] = []
    names = [name for name, _ in columns]
    made: list[str] = []
    try:
        bag = _channelbag(ob, recording.name, created)
        for k, name in enumerate(names):
            ob[name] = float(held[0, k])
            made.append(name)
            ob.id_properties_ui(name).update(description=f"EMA signal {name}, keyed at the sample times")
            write_fcurve(bag, f'["{name}"]', 0, frames, held[:, k], held=~ok[:, k], group="EMA signals")
        ob[SIGNALS_PROP] = sorted(set(ob.get(SIGNALS_PROP, [])) | set(made))
    except BaseException:
        ob[SIGNALS_PROP] = made
        remove_signal_curves(ob)
        for block in created:
            if ob.animation_data is not None and ob.animation_data.action == block:
                ob.animation_data.action = None
            bpy.data.actions.remove(block)
        raise
    return names


# ----------------------------------------------------------------------------- markers
def remove_landmark_markers(scene: bpy.types.Scene) -> int:
    """Delete the markers an earlier :func:`add_landmark_markers` made; returns how many went."""
    return remove_label_markers(scene, LANDMARK_MARKERS_PROP)


def add_landmark_markers(recording: bpy.types.Collection, signal: str, *, scene: bpy.types.Scene | None = None,
                         windows: Sequence[tuple[float, float]] | None = None,
                         labels: Sequence[Label] | str | os.PathLike | None = None, tier: str | None = None,
                         label_match: str | None = None, pad_s: float = 0.1, offset_s: float = 0.0,
                         thresholds: Thresholds | None = None, filter_hz: float | None = 20.0,
                         replace: bool = True) -> list[Gesture]:
    """Gestures of ``signal`` in ``windows`` (EMA seconds) or label intervals, as timeline markers.

    One marker per landmark on the scene frame nearest its sample time, named
    ``<LANDMARK> <label>`` (``GONS p``).  Returns every gesture, found or not.
    """
    from .rig_read import recording_from_collection

    scene = scene or bpy.context.scene
    if (windows is None) == (labels is None):
        raise SettingsError("give either windows or labels")
    rec, frames = recording_from_collection(recording, scene)
    spec = parse_signal(signal, rec.coils)
    if isinstance(labels, (str, os.PathLike)):
        labels = read_labels(labels, tier=tier)
    finder = GestureFinder(landmark_signal(smooth(rec, filter_hz), spec), thresholds)
    if labels is not None:
        gestures = gestures_for_labels(finder, labels, match=label_match, pad_s=pad_s, offset_s=offset_s)
    else:
        gestures = [finder.find(w) for w in windows]
    points = [Label(g.time[k], g.time[k], f"{k.upper()} {g.label}".strip())
              for g in gestures for k in LANDMARKS if k in g.time]
    add_label_markers(scene, points, t0_s=float(rec.times[0]) if rec.n_frames else 0.0,
                      frame_start=float(frames[0]) if len(frames) else 1.0, replace=replace,
                      prop=LANDMARK_MARKERS_PROP)
    return gestures
