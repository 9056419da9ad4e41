"""glTF 2.0 binary (.glb) export of a built rig: bake onto a temporary copy, then Blender's own exporter.

What the .glb holds (node names in brackets): the skinned tongue (``tongue``,
armature ``tongue_armature``), the mandible with its object animation
(``mandible``), the static maxilla (``maxilla``) and optionally the coil marker
spheres (``coil <name>``, translation keys); one animation, keyed on every
``frame_step``-th scene frame of the recording, time 0 = its first frame.
Curves, hooks and the jaw pivot are left out: their effect is baked.  What
tongue modifiers after the Armature add (the collision Shrinkwrap) comes as
per-frame morph targets on top of the skin (:mod:`.export_residual`).

Why a copy with two bones per tongue bone: Spline IK leaves the pose matrices
slightly **sheared** (up to ~7 % at the tip on the synthetic speaker), which
neither Blender's loc/rot/scale channels nor glTF's TRS nodes can hold, so a
plain bake is off by up to 1.4 mm (``nla.bake`` with visual keying, the
exporter's own sampling) or 0.6 mm (the exporter with flattened bones).
Every deform bone's pose relative to its rest, ``A = B⁻¹·M``, is split by SVD
into ``(t, U, Σ) · Vᵀ``: a parent bone ``<bone>.shear`` keyed with
translation ``t``, rotation ``U`` and scale ``Σ``, and the deform bone keyed
with rotation ``Vᵀ``; glTF's parent-scale inheritance rebuilds ``A`` exactly
at every key.  The live rig is never changed: the copies live in a temporary
collection and are deleted after the export (also on failure).
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import bpy
import numpy as np

from ...ema_bvh.errors import EmaError, SettingsError
from ..outputs.glb import add_weights_animation
from ..outputs.paths import check_output_path
from ..outputs.trs_split import continuous_quaternions, split_shear
from .anim import new_channels, write_fcurves
from .export_residual import add_residual_keys, extra_modifiers, residual_offsets, skin_weights
from .rig_read import recording_collection_of, sample_frames

__all__ = ["GLTF_OPTIONS", "check_glb_path", "export_frames", "export_gltf", "export_notes", "resolve_rig"]

#: Exporter settings every export uses (5.0 names); the bake already did what sampling would do.
GLTF_OPTIONS: dict[str, Any] = {
    "export_format": "GLB",
    "use_selection": True,
    "export_animations": True,
    "export_animation_mode": "SCENE",  # one animation for the whole rig
    "export_anim_scene_split_object": False,
    "export_anim_slide_to_zero": True,
    "export_force_sampling": True,
    "export_optimize_animation_size": False,
    "export_skins": True,
    "export_all_influences": True,  # the rig's weights use up to 10 bones per vertex
    "export_morph": True,  # the residual of the collision Shrinkwrap (export_residual)
    "export_morph_normal": False,
    "export_morph_animation": False,  # the weights are keyed afterwards (glb.add_weights_animation)
    "export_try_sparse_sk": True,
    "export_def_bones": False,  # the .shear bones carry half of each pose
    "export_hierarchy_flatten_bones": False,
    "export_apply": False,
    "export_yup": True,
    "export_cameras": False,
    "export_lights": False,
    "export_extras": True,
}


def check_glb_path(path: str | os.PathLike) -> Path:
    """The absolute output path; ValueError unless it ends in ``.glb`` in an existing folder."""
    return check_output_path(path, (".glb",), "a .glb file (glTF 2.0 binary)")


# ----------------------------------------------------------------------------- Blender side

def resolve_rig(rig_or_collection: Any) -> Any:
    """A :class:`.rig.Rig` from itself, its rig collection or its recording collection."""
    from .rig import find_rig, recording_of

    if hasattr(rig_or_collection, "armature") and hasattr(rig_or_collection, "tongue"):
        return rig_or_collection
    coll = rig_or_collection
    if isinstance(coll, bpy.types.Collection) and "ema_rig_spec" in coll:
        coll = recording_of(coll)
    rig = find_rig(coll) if isinstance(coll, bpy.types.Collection) else None
    if rig is None or rig.tongue is None or rig.armature is None:
        name = getattr(rig_or_collection, "name", rig_or_collection)
        raise SettingsError(f"{name!r} has no built rig (build one first: ema-rig build / the Build Rig button)")
    return rig


def export_notes(rig_or_collection: Any, residual: bool = True) -> list[str]:
    """What the .glb does with the tongue's modifiers after the Armature (e.g. the collision Shrinkwrap)."""
    rig = resolve_rig(rig_or_collection)
    extra = ", ".join(m.name for m in extra_modifiers(rig.tongue))
    if not extra:
        return []
    if residual:
        return [f"tongue modifier(s) {extra}: baked as morph targets, one per frame where they move the tongue"]
    return [f"tongue modifier(s) {extra}: left out (the .glb holds the skinned tongue alone)"]


def export_frames(rig: Any, frame_step: float | None = None) -> np.ndarray:
    """Whole scene frames from the recording's first to its last sample, every ``frame_step`` (default 1)."""
    step = 1 if frame_step is None else int(frame_step)
    if step < 1 or (frame_step is not None and step != frame_step):
        raise SettingsError(f"frame step must be a whole number >= 1, got {frame_step!r}")
    frames = sample_frames(recording_collection_of(rig))
    if not len(frames):
        raise SettingsError("the recording has no samples to export")
    first, last = math.ceil(frames[0] - 1e-6), max(math.ceil(frames[0] - 1e-6), math.floor(frames[-1] + 1e-6))
    out = np.arange(first, last + 1, step, dtype=np.int64)
    return out if out[-1] == last else np.append(out, last)


def _channels(ob: bpy.types.Object, created: list) -> Any:
    action = bpy.data.actions.new(ob.name)
    created.append(action)
    return new_channels(ob, action)


def _key_object(ob: bpy.types.Object, frames: np.ndarray, worlds: np.ndarray, created: list,
                location_only: bool = False) -> None:
    """Key an unparented object with the world matrices ``(F, 4, 4)``: location (+ quaternion, scale)."""
    from mathutils import Matrix

    parts = [Matrix(m.tolist()).decompose() for m in worlds]
    ob.rotation_mode = "QUATERNION"
    ob.location, ob.rotation_quaternion, ob.scale = parts[0]
    bag = _channels(ob, created)
    loc = np.array([p[0][:] for p in parts])
    write_fcurves(bag, "location", frames, loc, group=ob.name)
    if location_only:
        return
    quat = continuous_quaternions(np.array([p[1][:] for p in parts]))
    write_fcurves(bag, "rotation_quaternion", frames, quat, group=ob.name)
    write_fcurves(bag, "scale", frames, np.array([p[2][:] for p in parts]), group=ob.name)


def _clean_copy(ob: bpy.types.Object, name: str, part: str, coll: bpy.types.Collection,
                created: list) -> bpy.types.Object:
    """An unparented, unconstrained copy of ``ob`` (sharing its data) named ``name`` in ``coll``."""
    copy = ob.copy()
    created.append(copy)
    copy.name = name
    for key in list(copy.keys()):
        del copy[key]
    copy["ema_part"] = part
    copy.animation_data_clear()
    copy.constraints.clear()
    copy.parent = None
    copy.matrix_world = ob.matrix_world.copy()
    coll.objects.link(copy)
    return copy


def _sample(rig: Any, scene: bpy.types.Scene, frames: np.ndarray) -> dict[str, np.ndarray]:
    """Pose bone matrices (armature space) and part world matrices at every frame."""
    pose_bones = rig.armature.pose.bones
    n_bones = len(pose_bones)
    buf = np.empty(n_bones * 16, dtype=np.float32)
    out = {"pose": np.empty((len(frames), n_bones, 4, 4)), "mandible": np.empty((len(frames), 4, 4))}
    markers = dict(rig.markers)
    for coil in markers:
        out[f"marker {coil}"] = np.empty((len(frames), 4, 4))
    for k, f in enumerate(frames):
        scene.frame_set(int(f))
        pose_bones.foreach_get("matrix", buf)
        out["pose"][k] = buf.reshape(n_bones, 4, 4).transpose(0, 2, 1)  # foreach_get is column-major
        out["mandible"][k] = np.array(rig.mandible.matrix_world)
        for coil, ob in markers.items():
            out[f"marker {coil}"][k] = np.array(ob.matrix_world)
    return out


def _baked_armature(rig: Any, coll: bpy.types.Collection, frames: np.ndarray, pose: np.ndarray,
                    scene: bpy.types.Scene, created: list) -> bpy.types.Object:
    """The armature copy: per bone a ``.shear`` parent (T·U·Σ keys) and the deform bone (Vᵀ keys)."""
    src = rig.armature
    bones = list(src.data.bones)
    rest = np.array([np.array(b.matrix_local) for b in bones])
    loc, q_parent, scale, q_child = split_shear(np.linalg.inv(rest)[None] @ pose)
    arm = bpy.data.armatures.new("tongue_armature")
    created.append(arm)
    ob = bpy.data.objects.new("tongue_armature", arm)
    created.append(ob)
    ob["ema_part"] = "armature"
    ob.matrix_world = src.matrix_world.copy()
    coll.objects.link(ob)
    view_layer = bpy.context.view_layer
    view_layer.objects.active = ob
    ob.select_set(True)
    with bpy.context.temp_override(scene=scene, view_layer=view_layer, active_object=ob, object=ob):
        bpy.ops.object.mode_set(mode="EDIT")
        try:
            for b in bones:
                parent = arm.edit_bones.new(f"{b.name}.shear")
                child = arm.edit_bones.new(b.name)
                for eb in (parent, child):
                    eb.head, eb.tail = b.head_local, b.tail_local
                    eb.matrix = b.matrix_local
                child.parent, child.use_connect = parent, False
                child.inherit_scale = "FULL"
                parent.use_deform, child.use_deform = False, True
        finally:
            bpy.ops.object.mode_set(mode="OBJECT")
    bag = _channels(ob, created)
    for i, b in enumerate(bones):
        shear, name = f"{b.name}.shear", b.name
        ob.pose.bones[shear].rotation_mode = ob.pose.bones[name].rotation_mode = "QUATERNION"
        base = f'pose.bones["{shear}"]'
        write_fcurves(bag, f"{base}.location", frames, loc[:, i], group=shear)
        write_fcurves(bag, f"{base}.scale", frames, scale[:, i], group=shear)
        write_fcurves(bag, f"{base}.rotation_quaternion", frames, q_parent[:, i], group=shear)
        write_fcurves(bag, f'pose.bones["{name}"].rotation_quaternion', frames, q_child[:, i], group=name)
    return ob


def _bake(rig: Any, scene: bpy.types.Scene, frames: np.ndarray, coll: bpy.types.Collection, created: list,
          markers: bool, residual: bool, morph: list) -> list[bpy.types.Object]:
    """The baked copies of the rig's parts in ``coll`` (keys at ``frames``); the live rig is only read.

    ``morph`` receives the residual morph weights ``(F, K)`` (or None) to key in the .glb.
    """
    samples = _sample(rig, scene, frames)
    arm = _baked_armature(rig, coll, frames, samples["pose"], scene, created)
    tongue = _clean_copy(rig.tongue, "tongue", "tongue", coll, created)
    tongue.modifiers.clear()
    mod = tongue.modifiers.new("tongue_armature", "ARMATURE")
    mod.object = arm
    mod.use_vertex_groups, mod.use_bone_envelopes = True, False
    out = [arm, tongue]
    if residual and extra_modifiers(rig.tongue):
        tongue.data = rig.tongue.data.copy()  # shape keys go on a mesh of its own
        created.append(tongue.data)
        tongue.data.name = "tongue"
        bones = [b.name for b in rig.armature.data.bones]
        rest_inv = np.linalg.inv(np.array([np.array(b.matrix_local) for b in rig.armature.data.bones]))
        to_arm = np.linalg.inv(np.array(rig.armature.matrix_world)) @ np.array(rig.tongue.matrix_world)
        deform = np.linalg.inv(to_arm) @ (samples["pose"] @ rest_inv) @ to_arm  # (F, B, 4, 4), tongue space
        which, offsets = residual_offsets(rig.tongue, tongue, scene, frames, deform,
                                          skin_weights(rig.tongue, bones), rig.scale)
        morph[:] = [add_residual_keys(tongue, frames, which, offsets)]
    if rig.mandible is not None:
        mandible = _clean_copy(rig.mandible, "mandible", "mandible", coll, created)
        _key_object(mandible, frames, samples["mandible"], created)
        out.append(mandible)
    if rig.maxilla is not None:
        out.append(_clean_copy(rig.maxilla, "maxilla", "maxilla", coll, created))
    if markers:
        for coil, ob in rig.markers.items():
            copy = _clean_copy(ob, f"coil {coil}", "coil", coll, created)
            copy["ema_coil"] = coil
            _key_object(copy, frames, samples[f"marker {coil}"], created, location_only=True)
            out.append(copy)
    return out


class _QuietExporter(logging.Filter):
    """Keep the exporter's warnings and errors, drop its progress lines and the parenting remark.

    The remark ("Armature must be the parent of skinned mesh") is deliberate:
    the skinned tongue stays a root node, as glTF recommends (a skinned mesh
    ignores its parents' transforms).
    """

    def filter(self, record: logging.LogRecord) -> bool:
        return record.levelno >= logging.WARNING and "parent of skinned mesh" not in record.getMessage()


@contextlib.contextmanager
def _scene_state(scene: bpy.types.Scene) -> Iterator[None]:
    """Restore frame, frame range, selection and active object afterwards."""
    view_layer = bpy.context.view_layer
    frame = (scene.frame_current, scene.frame_subframe)
    span = (scene.frame_start, scene.frame_end, scene.frame_step)
    active = view_layer.objects.active
    selected = [o for o in view_layer.objects if o.select_get()]
    try:
        yield
    finally:
        scene.frame_start, scene.frame_end, scene.frame_step = span
        scene.frame_set(frame[0], subframe=frame[1])
        for o in view_layer.objects:
            o.select_set(False)
        for o in selected:
            with contextlib.suppress(ReferenceError, RuntimeError):
                o.select_set(True)
        with contextlib.suppress(ReferenceError):
            view_layer.objects.active = active


@contextlib.contextmanager
def _only(view_layer: bpy.types.ViewLayer, coll: bpy.types.Collection) -> Iterator[None]:
    """Exclude the scene's other collections while the exporter samples: it steps the whole scene, and
    the baked copies need nothing of the live rig (its Spline IK and Shrinkwrap made export 3x slower)."""
    excluded = [lc for lc in view_layer.layer_collection.children if lc.collection != coll and not lc.exclude]
    selected = [o for o in coll.objects if o.select_get(view_layer=view_layer)]
    active = view_layer.objects.active
    try:
        for lc in excluded:
            lc.exclude = True
        for o in selected:  # excluding collections may touch selection: keep the copies selected
            o.select_set(True, view_layer=view_layer)
        view_layer.objects.active = active
        yield
    finally:
        for lc in excluded:
            lc.exclude = False


def _remove(created: Sequence[bpy.types.ID]) -> None:
    pools = {bpy.types.Object: "objects", bpy.types.Armature: "armatures", bpy.types.Action: "actions",
             bpy.types.Mesh: "meshes", bpy.types.Collection: "collections"}
    for kind in (bpy.types.Object, bpy.types.Action, bpy.types.Armature, bpy.types.Mesh, bpy.types.Collection):
        for block in created:
            with contextlib.suppress(ReferenceError):
                if isinstance(block, kind):
                    getattr(bpy.data, pools[kind]).remove(block)


def export_gltf(rig: Any, out_path: str | os.PathLike, *, frame_step: int | None = None, markers: bool = True,
                residual: bool = True, scene: bpy.types.Scene | None = None) -> Path:
    """Write the rig's animation as a glTF 2.0 binary to ``out_path``; returns the path.

    ``rig`` is a :class:`.rig.Rig` or its (recording) collection.  Keys
    every ``frame_step`` scene frames (default 1) from the recording's first to
    last sample.  ``residual``: what tongue modifiers after the Armature add
    (the collision Shrinkwrap) goes in as per-frame morph targets
    (:mod:`.export_residual`); off, the .glb holds the skin alone.
    Written through a temporary name and renamed, so a failed
    export leaves no file; the live rig, scene frame and selection are unchanged.
    Raises ValueError on bad input, RuntimeError if Blender's exporter fails.
    """
    out = check_glb_path(out_path)
    rig = resolve_rig(rig)
    scene = scene or bpy.context.scene
    if scene != bpy.context.scene:
        raise SettingsError("export_gltf works on the active scene")
    frames = export_frames(rig, frame_step)
    if bpy.context.mode != "OBJECT" and bpy.context.active_object is not None:
        bpy.ops.object.mode_set(mode="OBJECT")
    tmp = out.with_name(f".{out.stem}.{os.getpid()}.tmp.glb")
    created: list[bpy.types.ID] = []
    try:
        with _scene_state(scene):
            coll = bpy.data.collections.new("EMA glTF export")
            created.append(coll)
            scene.collection.children.link(coll)
            morph: list = [None]
            objects = _bake(rig, scene, frames, coll, created, markers, residual, morph)
            view_layer = bpy.context.view_layer
            for o in view_layer.objects:
                o.select_set(False)
            for o in objects:
                o.select_set(True)
            view_layer.objects.active = objects[0]
            scene.frame_start, scene.frame_end = int(frames[0]), int(frames[-1])
            scene.frame_step = int(frames[1] - frames[0]) if len(frames) > 1 else 1
            options = dict(GLTF_OPTIONS, export_frame_step=scene.frame_step)
            quiet, logger = _QuietExporter(), logging.getLogger("glTFImporter")  # the exporter's logger
            logger.addFilter(quiet)
            try:
                with _only(view_layer, coll):
                    result = bpy.ops.export_scene.gltf(filepath=str(tmp), **options)
            except RuntimeError as exc:
                raise EmaError(f"{out}: Blender's glTF exporter failed: {exc}") from None
            finally:
                logger.removeFilter(quiet)
            if result != {"FINISHED"} or not tmp.is_file():
                raise EmaError(f"{out}: Blender's glTF exporter did not write the file ({', '.join(result)})")
            if morph[0] is not None:
                fps = scene.render.fps / scene.render.fps_base
                add_weights_animation(tmp, "tongue", (frames - frames[0]) / fps, morph[0])
        os.replace(tmp, out)
    finally:
        _remove(created)
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
    return out
