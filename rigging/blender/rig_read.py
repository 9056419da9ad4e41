"""Reading a recording back out of its Blender collection, for building a rig on it.

Coils made by :func:`.coils.add_recording` carry one key per sample:
positions and the validity flag are read straight from the F-curves (exact,
no frame stepping).  Coils driven otherwise (e.g. :func:`.coils.coils_from_armature`,
whose empties follow bones by constraints) are sampled once per scene frame
from ``matrix_world``.  World units are divided by the recording's
``scale_m_per_mm`` (default 0.001: Blender metres) to get mm.
"""

from __future__ import annotations

import math
from typing import Any

import bpy
import numpy as np

from ...ema_bvh.errors import SettingsError
from ...ema_bvh.recording import Recording
from ..geometry import keys
from ..geometry.roles import ROLES, TONGUE_ROLES, coil_medians, default_references, default_roles
from ..plan.spec import RigSpec
from .anim import fcurve_keys
from .coils import VALID_PROP, find_coils, recording_info

__all__ = ["coil_positions", "default_spec", "recording_collection_of", "recording_from_collection", "rig_recording", "sample_frames"]



def _keyed(ob: bpy.types.Object) -> bool:
    return ob.parent is None and not len(ob.constraints) and fcurve_keys(ob, "location", 0) is not None


def sample_frames(coll: bpy.types.Collection, rec: Recording | None = None,
                  scene: bpy.types.Scene | None = None) -> np.ndarray:
    """Scene frame of every sample: the coils' key frames, else from the recording's times.

    Without keyed coils and without ``rec``: the whole frames that
    :func:`recording_from_collection` samples (the source armature's range).
    """
    for ob in find_coils(coll).values():
        if _keyed(ob):
            return fcurve_keys(ob, "location", 0)[:, 0]
    scene = scene or bpy.context.scene
    if rec is None:
        return _stepping_frames(recording_info(coll), scene)
    render = scene.render
    return keys.scene_frames(rec.times, render.fps, render.fps_base)


def _valid_from_keys(ob: bpy.types.Object, frames: np.ndarray) -> np.ndarray:
    k = fcurve_keys(ob, f'["{VALID_PROP}"]', 0)
    if k is None:
        return np.ones(len(frames), bool)
    idx = np.searchsorted(k[:, 0], frames + 1e-4, side="right") - 1  # last change at or before each frame
    return np.where(idx >= 0, k[np.maximum(idx, 0), 1] > 0.5, k[0, 1] > 0.5)


def _stepping_frames(info: dict, scene: bpy.types.Scene) -> np.ndarray:
    """Whole frames to sample: the source armature's action range, else the scene's range."""
    arm = bpy.data.objects.get(str(info.get("armature", ""))) if info.get("armature") else None
    anim = arm.animation_data if arm is not None else None
    if anim is not None and anim.action is not None:
        start, end = anim.action.frame_range
        return np.arange(math.floor(start), math.ceil(end) + 1, dtype=np.float64)
    return np.arange(scene.frame_start, scene.frame_end + 1, dtype=np.float64)


def _axes_from_keys(ob: bpy.types.Object, n: int) -> np.ndarray | None:
    """Coil axes ``(n, 3)`` from the keyed swing quaternions (w, x, y; z = 0) of a coil, or None."""
    cols = [fcurve_keys(ob, "rotation_quaternion", a) for a in range(3)]
    if any(k is None or len(k) != n for k in cols):
        return None
    w, x, y = (k[:, 1] for k in cols)
    axes = np.column_stack([2 * w * y, -2 * w * x, 1 - 2 * (x * x + y * y)])
    return axes / np.linalg.norm(axes, axis=1, keepdims=True)


def recording_from_collection(coll: bpy.types.Collection, scene: bpy.types.Scene | None = None,
                              *, orientations: bool = False) -> tuple[Recording, np.ndarray]:
    """``(Recording in mm, scene frame of each sample)`` of a recording collection.

    Orientations are left out unless ``orientations`` is True and every live coil has keyed axes.
    """
    scene = scene or bpy.context.scene
    info = recording_info(coll)
    coil_obs = find_coils(coll)
    ori = None
    names = [c for c in info.get("coils", list(coil_obs)) if c in coil_obs]
    if not names:
        raise SettingsError(f"recording {coll.name!r} has no coil objects")
    s = float(info.get("scale_m_per_mm", 0.001))
    live = [c for c in names if not coil_obs[c].get("ema_never_valid", False)]
    if live and all(_keyed(coil_obs[c]) for c in live):
        frames = fcurve_keys(coil_obs[live[0]], "location", 0)[:, 0]
        pos = np.full((len(frames), len(names), 3), np.nan)
        valid = np.zeros((len(frames), len(names)), bool)
        for i, c in enumerate(names):
            if c not in live:
                continue
            cols = [fcurve_keys(coil_obs[c], "location", a) for a in range(3)]
            if any(len(k) != len(frames) for k in cols):
                raise SettingsError(f"coil {c!r} has {len(cols[0])} keys, expected {len(frames)}")
            pos[:, i] = np.column_stack([k[:, 1] for k in cols]) / s
            valid[:, i] = _valid_from_keys(coil_obs[c], frames)
        rate = float(info.get("sample_rate_hz") or 0.0)
        if orientations:
            axes = np.full_like(pos, np.nan)
            for i, c in enumerate(names):
                got = _axes_from_keys(coil_obs[c], len(frames)) if c in live else np.zeros((len(frames), 3))
                if got is None:
                    axes = None
                    break
                axes[:, i] = got
            ori = None if axes is None else np.where(valid[..., None], axes, np.nan)
    else:
        frames = _stepping_frames(info, scene)
        pos = np.full((len(frames), len(names), 3), np.nan)
        valid = np.zeros((len(frames), len(names)), bool)
        old = (scene.frame_current, scene.frame_subframe)
        obs = [coil_obs[c] for c in names]
        try:
            for k, f in enumerate(frames):
                scene.frame_set(int(f))
                pos[k] = [ob.matrix_world.translation[:] for ob in obs]
        finally:
            scene.frame_set(old[0], subframe=old[1])
        pos /= s
        valid[:] = [c in live for c in names]
        rate = 0.0
    render = scene.render
    fps = render.fps / render.fps_base
    if rate <= 0 and len(frames) > 1:
        rate = float((len(frames) - 1) / (frames[-1] - frames[0]) * fps)
    times = float(info.get("time_start_s", 0.0)) + (frames - frames[0]) / fps
    rec = Recording(coils=tuple(names), times=times, positions=np.where(valid[..., None], pos, np.nan),
                    orientations=ori, valid=valid, sample_rate=rate or fps, source=str(info.get("source", "blender")),
                    meta={"name": str(info.get("name", coll.name))})
    return rec, frames


def coil_positions(coll: bpy.types.Collection) -> tuple[list[str], np.ndarray]:
    """``(coil names, median position (C, 3) mm)`` of a recording collection, for choosing roles.

    From the ``median_mm`` the collection was made with; a collection without it
    (coils that follow an armature, an older .blend) is read once.
    """
    info = recording_info(coll)
    present = find_coils(coll)
    names = [c for c in info.get("coils", []) if c in present]
    stored = info.get("median_mm")
    if names and stored is not None and len(stored) == len(info.get("coils", [])):
        by_name = dict(zip(info["coils"], np.asarray(stored, dtype=float).reshape(-1, 3), strict=True))
        return names, np.array([by_name[c] for c in names]).reshape(-1, 3)
    rec, _ = recording_from_collection(coll)
    return list(rec.coils), coil_medians(rec)


def default_spec(coll: bpy.types.Collection, rec: Recording | None = None) -> RigSpec:
    """A spec for a collection: roles from the coils' ``ema_role`` properties, else from names and positions
    (of ``rec``, or the collection's stored medians: :func:`coil_positions`)."""
    roles = {}
    for c, ob in find_coils(coll).items():
        role = str(ob.get("ema_role", ""))
        if role in ROLES:
            roles[role] = c
    coils, med = (list(rec.coils), coil_medians(rec)) if rec is not None else coil_positions(coll)
    if not all(r in roles for r in TONGUE_ROLES):
        detected = default_roles(coils, med, require_tongue=False)
        taken = set(roles.values())
        for r, c in detected.items():
            if r not in roles and c not in taken:
                roles[r] = c
                taken.add(c)
    name = str(recording_info(coll).get("name", coll.name))
    return RigSpec(roles=roles, references=default_references(coils), name=f"EMA {name}")


def recording_collection_of(rig: Any) -> bpy.types.Collection:
    """The recording collection a :class:`.rig.Rig` sits in; ValueError when it sits in none."""
    if rig.recording_collection is None:
        raise SettingsError(f"rig {rig.collection.name!r} is not inside a recording collection")
    return rig.recording_collection


def rig_recording(rig: Any, scene: bpy.types.Scene | None = None) -> tuple[Recording, np.ndarray]:
    """``(Recording, scene frame of every sample)`` of a rig: the one it was built from when it has it,
    else read once from its recording collection (a reopened .blend) and kept on the rig."""
    if rig.recording is None or rig.frames is None:
        rig.recording, rig.frames = recording_from_collection(recording_collection_of(rig), scene)
    return rig.recording, rig.frames
