"""``build_rig``: an animated tongue/jaw rig driven by a recording's coil empties.

Layout (all in the child collection ``EMA rig <recording>`` of the recording's collection):

* ``EMA hook <coil>``: one empty per tongue coil copying the coil's location
  only (COPY_LOCATION), so hooked points translate with the coil and never turn
  with its orientation;
* ``EMA jaw hinge``: an empty on the hinge that carries the mandible.  With
  ``jaw="full"`` (default) it is keyed per sample (:func:`..geometry.jaw.jaw_motion`):
  rotation about x by the opening angle and the translation that brings the
  mandible's incisor point onto the jaw coil (condylar glide, lateral shift).
  With ``jaw="hinge"`` it has LOCKED_TRACK (Y at the jaw coil, X locked): a pure
  rotation about the hinge axis, whose angle is ``jaw_angle`` of the coil near
  ±180° (the incisor lies in front of the hinge, +Y points back).  Either way
  the mandible is parented with the inverse of the pivot's bind-frame matrix,
  so only the change moves it, and no Python drivers are involved.  The mandible
  carries the keyed custom properties ``ema_jaw_opening_deg``,
  ``ema_jaw_protrusion_mm`` and ``ema_jaw_lateral_mm`` to plot in the Graph Editor;
* ``EMA tongue curve 1…4`` (``tongue_curve="segments"``: one cubic NURBS per
  gap between through points, ends hooked to the coils) or ``EMA tongue curve``
  (``"single"``), HOOK modifiers with the inverse taken at the bind frame;
* ``EMA tongue rig``: one connected bone chain root → tip, a SPLINE_IK
  constraint on the last bone of each curve's stretch;
* ``EMA tongue`` skinned by vertex groups; ``EMA mandible`` parented to the
  hinge; ``EMA maxilla`` static; ``EMA marker <coil>`` spheres on the coils.

The geometry is computed first (:func:`..plan.rig_plan.plan_rig`, pure numpy, mm);
the Blender data is then made in one pass at the bind frame, in Blender units
(``scale_m_per_mm`` of the recording, one factor applied here).  A build that
fails deletes what it made; a rebuild removes the old rig only once the new one
is complete.  The scene frame, active object and selection are restored.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from typing import Any

import bpy
import numpy as np

from ...ema_bvh.errors import SettingsError
from ...ema_bvh.recording import Recording
from ..geometry.head_frame import HeadCorrection, correct_for_rig
from ..geometry.hinge import HingeFit
from ..geometry.procedural import uv_sphere
from ..geometry.roles import ALL_TONGUE_ROLES
from ..plan.rig_plan import Mesh, RigPlan, plan_rig
from ..plan.spec import RigSpec
from . import parts
from .anim import goto_frame
from .coils import (
    add_recording,
    find_coils,
    recording_collections,
    recording_info,
    rekey_recording,
    remove_collection_tree,
)
from .collision import add_collision
from .jaw_keys import key_jaw_pivot, key_jaw_values
from .rig_read import default_spec, recording_from_collection, sample_frames

__all__ = ["Rig", "build_rig", "find_rig", "recording_of", "remove_rig", "rig_collections"]

_HOOK_ORDER = ("jaw", *ALL_TONGUE_ROLES[::-1])  # jaw first: see add_hooks


@dataclasses.dataclass
class Rig:
    """Handles to a built rig (objects may be None when not built, e.g. no jaw pivot without a jaw coil)."""

    collection: bpy.types.Collection
    armature: bpy.types.Object
    curves: list[bpy.types.Object]
    tongue: bpy.types.Object
    mandible: bpy.types.Object
    maxilla: bpy.types.Object
    jaw_pivot: bpy.types.Object | None
    markers: dict[str, bpy.types.Object]
    spec: RigSpec
    bind_frame: int  # sample index in the recording
    hinge: HingeFit
    hooks: dict[str, bpy.types.Object] = dataclasses.field(default_factory=dict)  # role -> hook empty
    bind_scene_frame: float = 0.0  # the scene frame (with subframe) of the bind sample
    scale: float = 0.001  # Blender units per mm
    notes: list[str] = dataclasses.field(default_factory=list)
    head_correction: HeadCorrection | None = None  # what was done to the recording before rigging
    recording_collection: bpy.types.Collection | None = None  # the recording collection the rig is in
    #: The recording the rig was built from (head-corrected, as the coils hold it); None for a rig found in a
    #: reopened .blend, whose recording :func:`.rig_read.rig_recording` reads back from the collection once.
    recording: Recording | None = None
    frames: np.ndarray | None = None  # scene frame of every sample of ``recording``


def rig_collections(recording_collection: bpy.types.Collection) -> list[bpy.types.Collection]:
    """The rig collections (carrying ``ema_rig_spec``) inside a recording collection."""
    return [c for c in recording_collection.children if "ema_rig_spec" in c]


def recording_of(rig_collection: bpy.types.Collection) -> bpy.types.Collection | None:
    """The recording collection a rig collection sits in (None if it sits in none)."""
    return next((c for c in recording_collections() if rig_collection.name in c.children), None)


def remove_rig(recording_collection: bpy.types.Collection) -> int:
    """Delete the rig(s) of a recording with their objects and data; returns how many were removed."""
    old = rig_collections(recording_collection)
    for c in old:
        remove_collection_tree(c)
    return len(old)


def _view_layer(scene: bpy.types.Scene) -> bpy.types.ViewLayer:
    return bpy.context.view_layer if scene == bpy.context.scene else scene.view_layers[0]


def build_rig(recording_collection: bpy.types.Collection | Recording, spec: RigSpec | None = None, *,
              scene: bpy.types.Scene | None = None, meshes: Mapping[str, Mesh] | None = None,
              recording: Recording | None = None) -> Rig:
    """Build (or rebuild) the rig of a recording collection, or of a Recording (added first).

    ``spec`` None: roles from the coils' ``ema_role`` properties, else detected
    from the coil names and positions.  ``meshes`` optionally gives parts as
    ``(vertices mm, faces)`` arrays (see :func:`..plan.rig_plan.plan_rig`); they are
    not stored in the spec.  ``recording``: the Recording the collection was made
    from (:func:`.scene.build_scene` passes it), so it is not read back from the
    F-curves; without it the collection's coils are read once
    (:func:`.rig_read.recording_from_collection`: a reopened .blend, coils that
    follow an armature).  Raises ValueError (EmaFormatError for mesh files) and
    leaves the scene unchanged on failure.
    """
    scene = scene or bpy.context.scene
    if bpy.context.mode != "OBJECT" and bpy.context.active_object is not None:
        bpy.ops.object.mode_set(mode="OBJECT")
    added = None
    raw: tuple[Recording, np.ndarray, dict] | None = None
    if isinstance(recording_collection, Recording):
        rec = recording_collection
        spec = spec or RigSpec.from_recording(rec)
        rec, hc = correct_for_rig(rec, spec.roles, spec.references, enabled=spec.head_correct)
        plan = plan_rig(rec, spec, meshes)  # fails before anything is created
        coll = added = add_recording(rec, scene=scene, roles={c: r for r, c in plan.roles.items()})
        frames = sample_frames(coll, rec, scene)
    else:
        coll = recording_collection
        info = recording_info(coll)
        if not info:
            raise SettingsError(f"collection {coll.name!r} is not an EMA recording (no 'ema_recording')")
        if recording is not None:
            rec, frames = recording, sample_frames(coll, recording, scene)
        else:
            rec, frames = recording_from_collection(coll, scene, orientations=True)
        spec = spec or default_spec(coll, rec)
        if info.get("head_corrected"):
            hc = HeadCorrection(False, message=str(info.get("head_correction") or "already head-corrected"))
            corrected = rec
        else:
            corrected, hc = correct_for_rig(rec, spec.roles, spec.references, enabled=spec.head_correct)
        plan = plan_rig(corrected, spec, meshes)
        if hc.applied:  # the coils themselves move into the head frame, in place
            raw = (rec, np.asarray(frames, dtype=float), dict(info))
            rekey_recording(coll, corrected, frames)
            rec = corrected
    old = rig_collections(coll)
    created: list[bpy.types.ID] = []
    frames = np.asarray(frames, dtype=float)
    try:
        rig, names = _build(coll, plan, frames, scene, created)
        # before the collision: its safe balls are taken at poses of the recording
        rig.recording_collection, rig.recording, rig.frames = coll, rec, frames
        if spec.collision:  # a modifier and vertex groups on the new tongue: they go with it on failure
            add_collision(rig)
    except BaseException:
        parts.remove_ids(created)
        if added is not None:
            remove_collection_tree(added)
        if raw is not None:  # put the uncorrected keys back
            rekey_recording(coll, raw[0], raw[1])
            coll["ema_recording"] = raw[2]
        raise
    for c in old:  # the old rig goes only once the new one is complete
        remove_collection_tree(c)
    for block, name in names:
        block.name = name
    rig.head_correction = hc
    rig.collection["ema_head_correction"] = hc.message
    return rig


def _build(coll: bpy.types.Collection, plan: RigPlan, frames: np.ndarray, scene: bpy.types.Scene,
           created: list) -> tuple[Rig, list[tuple[bpy.types.ID, str]]]:
    bind_frame = float(frames[plan.bind_frame])
    info = recording_info(coll)
    name = str(info.get("name", coll.name))
    s = float(info.get("scale_m_per_mm", 0.001))
    spec = plan.spec
    coils = find_coils(coll)
    view_layer = _view_layer(scene)
    names: list[tuple[bpy.types.ID, str]] = []

    def named(block: bpy.types.ID, base: str, with_data: bool = True) -> bpy.types.ID:
        """Remember the plain name of a block (and its data) to give it once the old rig is gone."""
        names.append((block, base))
        data = getattr(block, "data", None)
        if with_data and data is not None:
            names.append((data, base))
        return block

    rig_coll = bpy.data.collections.new(f"EMA rig {name}")
    created.append(rig_coll)
    names.append((rig_coll, f"EMA rig {name}"))
    coll.children.link(rig_coll)
    make = _Maker(name, s, rig_coll, created, named)
    old_frame, old_sub = scene.frame_current, scene.frame_subframe
    try:
        hooks, pivot = _hooks_and_pivot(make, plan, coils, frames)
        goto_frame(scene, bind_frame)
        view_layer.update()
        curves, arm_ob, tongue = _tongue(make, plan, {**hooks, **({"jaw": pivot} if pivot else {})}, scene,
                                         view_layer)
        mandible = make.mesh("EMA mandible", "mandible", plan.mandible_vertices_mm, plan.mandible_faces)
        if pivot is not None:
            view_layer.update()
            mandible.parent = pivot
            mandible.matrix_parent_inverse = pivot.matrix_world.inverted()
            if plan.jaw_motion is not None:
                key_jaw_values(mandible, plan, frames, name, created)
        maxilla = make.mesh("EMA maxilla", "maxilla", plan.maxilla_vertices_mm, plan.maxilla_faces)
        markers = _markers(coils, spec, name, s, rig_coll, created, named) if spec.markers else {}
        _store_plan(rig_coll, plan, name, bind_frame)
    finally:
        goto_frame(scene, old_frame + old_sub)
    rig = Rig(rig_coll, arm_ob, curves, tongue, mandible, maxilla, pivot, markers, spec, plan.bind_frame,
              plan.hinge, hooks, bind_frame, s, list(plan.notes))
    return rig, names


@dataclasses.dataclass
class _Maker:
    """What every new part of one rig shares: the recording's name, the scale, the collection, the undo lists."""

    recording: str
    scale: float
    collection: bpy.types.Collection
    created: list
    named: Any

    def empty(self, base: str, part: str, **kwargs: Any) -> bpy.types.Object:
        return self.named(parts.new_empty(base, part, self.recording, self.collection, self.created, **kwargs), base)

    def mesh(self, base: str, part: str, vertices_mm: np.ndarray, faces: np.ndarray) -> bpy.types.Object:
        ob = parts.new_mesh_object(base, part, self.recording, vertices_mm * self.scale, faces, self.collection,
                                   self.created)
        return self.named(ob, base)


def _hooks_and_pivot(make: _Maker, plan: RigPlan, coils: dict[str, bpy.types.Object],
                     frames: np.ndarray) -> tuple[dict[str, bpy.types.Object], bpy.types.Object | None]:
    """One hook empty per hooked tongue coil (COPY_LOCATION) and the jaw hinge empty (keyed or LOCKED_TRACK)."""
    s = make.scale
    hooks: dict[str, bpy.types.Object] = {}
    for role in plan.tongue_roles:  # a left-out coil keeps its marker but gets no hook
        coil = plan.roles[role]
        ob = make.empty(f"EMA hook {coil}", "hook", size=1.0 * s)
        ob["ema_hook_role"] = role  # not "ema_role": that marks coils
        con = ob.constraints.new("COPY_LOCATION")
        con.target = coils[coil]
        hooks[role] = ob
    if not plan.has_jaw:
        return hooks, None
    pivot = make.empty("EMA jaw hinge", "jaw_pivot", display="ARROWS", size=10.0 * s)
    pivot.location = plan.hinge.center_mm * s
    if plan.spec.jaw == "hinge":
        con = pivot.constraints.new("LOCKED_TRACK")
        con.target = coils[plan.roles["jaw"]]
        con.track_axis, con.lock_axis = "TRACK_Y", "LOCK_X"
    else:
        key_jaw_pivot(pivot, plan, frames, s, make.recording, make.created)
    return hooks, pivot


def _tongue(make: _Maker, plan: RigPlan, targets: dict[str, bpy.types.Object], scene: bpy.types.Scene,
            view_layer: bpy.types.ViewLayer) -> tuple[list[bpy.types.Object], bpy.types.Object, bpy.types.Object]:
    """The hooked midline curve(s), the Spline-IK bone chain on them and the tongue mesh skinned to it."""
    s, spec = make.scale, plan.spec
    curves = []
    single = len(plan.curves) == 1
    for k, cp in enumerate(plan.curves):
        base = "EMA tongue curve" if single else f"EMA tongue curve {k + 1}"
        ob = make.named(parts.new_curve(base, make.recording, cp.points_mm * s, make.collection, make.created), base)
        ob["ema_segment"] = k
        parts.add_hooks(ob, cp.hooks, targets, _HOOK_ORDER)
        curves.append(ob)
    envelope = None if plan.envelope_mm is None else tuple(np.asarray(e) * s for e in plan.envelope_mm)
    arm_ob = make.named(parts.new_chain("EMA tongue rig", make.recording, plan.joints_mm * s, make.collection,
                                        make.created, scene, view_layer, envelope=envelope), "EMA tongue rig")
    bones = [b.name for b in arm_ob.data.bones]
    first = 0
    for cp, curve in zip(plan.curves, curves, strict=True):
        parts.spline_ik(arm_ob, bones[first + cp.n_bones - 1], curve, cp.n_bones, spec.volume_preserve)
        first += cp.n_bones
    tongue = make.mesh("EMA tongue", "tongue", plan.tongue_vertices_mm, plan.tongue_faces)
    parts.write_vertex_groups(tongue, bones, plan.weights)
    mod = tongue.modifiers.new("EMA tongue rig", "ARMATURE")
    mod.object = arm_ob
    mod.use_vertex_groups, mod.use_bone_envelopes = True, False
    return curves, arm_ob, tongue


def _store_plan(rig_coll: bpy.types.Collection, plan: RigPlan, name: str, bind_frame: float) -> None:
    """What :func:`find_rig` reads back from a saved .blend: the spec, the bind sample, the hinge, the notes."""
    rig_coll["ema_rig_part"] = "rig"
    rig_coll["ema_recording"] = name
    rig_coll["ema_rig_spec"] = json.dumps(plan.spec.to_dict())
    rig_coll["ema_bind_frame"] = int(plan.bind_frame)
    rig_coll["ema_bind_scene_frame"] = float(bind_frame)
    rig_coll["ema_hinge_mm"] = [float(v) for v in plan.hinge.center_mm]
    rig_coll["ema_hinge_fallback"] = bool(plan.hinge.fallback)
    rig_coll["ema_hinge_reason"] = plan.hinge.reason
    rig_coll["ema_rig_notes"] = "\n".join(plan.notes)
    rig_coll["ema_jaw_mode"] = plan.spec.jaw
    rig_coll["ema_tongue_roles"] = list(plan.tongue_roles)


def _markers(coils: dict[str, bpy.types.Object], spec: RigSpec, name: str, s: float,
             rig_coll: bpy.types.Collection, created: list, named: Any) -> dict[str, bpy.types.Object]:
    """A small sphere per tracked coil, all sharing one mesh, parented to the coil empty."""
    v, f = uv_sphere(spec.marker_radius_mm * s, 12)
    data = None
    out = {}
    for coil, coil_ob in coils.items():
        if coil_ob.get("ema_never_valid"):
            continue
        base = f"EMA marker {coil}"
        ob = parts.new_mesh_object(base, "marker", name, v, f, rig_coll, created, data=data)
        if data is None:
            data = ob.data
            named(data, "EMA marker")
        named(ob, base, with_data=False)
        ob["ema_marker_coil"] = coil  # not "ema_coil": find_coils must find only the coils
        ob.parent = coil_ob
        ob.matrix_parent_inverse = parts.scale_free_parent_inverse(coil_ob)
        out[coil] = ob
    return out


def find_rig(recording_collection: bpy.types.Collection) -> Rig | None:
    """The rig built for a recording collection, found by the parts' ``ema_rig_part`` (None if none)."""
    found = rig_collections(recording_collection)
    if not found:
        return None
    coll = found[0]
    by_part: dict[str, list[bpy.types.Object]] = {}
    for ob in coll.objects:
        by_part.setdefault(ob.get("ema_rig_part", ""), []).append(ob)
    spec = RigSpec.from_dict(json.loads(coll["ema_rig_spec"]))
    hinge_mm = np.array(coll.get("ema_hinge_mm", [0.0, 0.0, 0.0]), dtype=float)
    hinge = HingeFit(hinge_mm, float("nan"), float("nan"), np.zeros(0), float("nan"), 0,
                     bool(coll.get("ema_hinge_fallback", False)), str(coll.get("ema_hinge_reason", "")))

    def one(part: str) -> bpy.types.Object | None:
        obs = by_part.get(part, [])
        return obs[0] if obs else None

    curves = sorted(by_part.get("tongue_curve", []), key=lambda o: int(o.get("ema_segment", 0)))
    info = recording_info(recording_collection)
    return Rig(coll, one("armature"), curves, one("tongue"), one("mandible"), one("maxilla"), one("jaw_pivot"),
               {o["ema_marker_coil"]: o for o in by_part.get("marker", [])}, spec, int(coll.get("ema_bind_frame", 0)),
               hinge, {o["ema_hook_role"]: o for o in by_part.get("hook", [])},
               float(coll.get("ema_bind_scene_frame", 0.0)), float(info.get("scale_m_per_mm", 0.001)),
               str(coll.get("ema_rig_notes", "")).split("\n") if coll.get("ema_rig_notes") else [],
               recording_collection=recording_collection)
