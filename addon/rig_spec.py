"""One ``RigSpec`` (plus mesh arrays) from the panel's properties; the CLI builds the same spec from flags.

Meshes picked as scene objects do not go into the spec (a RigSpec names mesh
files and must stay JSON-serialisable, because the rig stores it): they are
read from the object (its evaluated mesh in world space, in mm) and handed to
``build_rig(..., meshes=)`` as arrays.  The spec stored with such a rig shows
that part as built-in; rebuilding from the panel reads the object again.
"""

from __future__ import annotations

from typing import Any

import bpy
import numpy as np

from ..ema_bvh.errors import SettingsError
from ..rigging.blender.coils import recording_info
from ..rigging.blender.parts import object_mesh_mm
from ..rigging.geometry.roles import REFERENCE_PRESETS, default_references, default_roles
from ..rigging.plan.spec import RigSpec
from .props_rig import EMA_PG_mesh, EMA_PG_rig, set_roles, table_roles

__all__ = ["detect_roles", "detected_roles", "mesh_arrays_from_props", "spec_from_props"]

_UNITS = {"AUTO": None, "MM": "mm", "CM": "cm", "M": "m"}
_PARTS = ("tongue", "maxilla", "mandible")


def detected_roles(collection: bpy.types.Collection, *, require_tongue: bool = True) -> dict[str, str]:
    """Roles as ``build_rig`` would pick them: the coils' ``ema_role``, else from names and median positions
    (stored with the collection: no F-curve is read on a change of the recording)."""
    from ..rigging.blender.rig_read import coil_positions, default_spec

    try:
        return dict(default_spec(collection).roles)
    except ValueError:
        if require_tongue:
            raise
    return default_roles(*coil_positions(collection), require_tongue=False)


def detect_roles(rig: EMA_PG_rig, collection: bpy.types.Collection) -> dict[str, str]:
    """Fill the role table with :func:`detected_roles` (partial if the tongue coils are not all found)."""
    roles = detected_roles(collection, require_tongue=False) if recording_info(collection) else {}
    set_roles(rig, roles)
    return roles



def _mesh_fields(part: str, mesh: EMA_PG_mesh) -> dict[str, Any]:
    """The ``<part>_mesh/_units/_axes`` RigSpec fields of a file mesh picker (none for the others)."""
    if mesh.source != "FILE":
        return {}
    if not mesh.filepath:
        raise SettingsError(f"{part} mesh: no file chosen (pick a file or use the built-in mesh)")
    return {f"{part}_mesh": bpy.path.abspath(mesh.filepath), f"{part}_units": _UNITS[mesh.units],
            f"{part}_axes": mesh.axes.lower()}


#: Custom property of a mesh object that *Register to EMA* has moved into the recording's frame.
REGISTERED_PROP = "ema_registered"


def _frame_fields(props: EMA_PG_rig) -> dict[str, str]:
    """``<part>_frame = "recording"`` for scene-object jaw/maxilla meshes that were registered to the EMA."""
    out = {}
    for part in ("maxilla", "mandible"):
        mesh = getattr(props, part)
        if mesh.source == "OBJECT" and mesh.object is not None and mesh.object.get(REGISTERED_PROP):
            out[f"{part}_frame"] = "recording"
    return out


def mesh_arrays_from_props(props: EMA_PG_rig, recording_collection: bpy.types.Collection,
                           ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{part: (vertices mm, faces)}`` of the parts picked as scene objects (``build_rig(meshes=)``)."""
    scale = float(recording_info(recording_collection).get("scale_m_per_mm", 0.001)) or 0.001
    out = {}
    for part in _PARTS:
        mesh = getattr(props, part)
        if mesh.source != "OBJECT":
            continue
        if mesh.object is None:
            raise SettingsError(f"{part} mesh: no object chosen (pick a mesh object or use the built-in mesh)")
        out[part] = object_mesh_mm(mesh.object, scale_m_per_mm=scale)
    return out


def _references(props: EMA_PG_rig, coils: list[str]) -> tuple[str, ...]:
    """Head references: the chosen preset's (e.g. ag501-reidy's glasses), else recognised by name."""
    preset = REFERENCE_PRESETS.get(str(props.role_preset).lower())
    if preset:
        found = tuple(c for c in preset if c in coils)
        if found:
            return found
    return default_references(coils)


def spec_from_props(props: EMA_PG_rig, recording_collection: bpy.types.Collection) -> RigSpec:
    """The RigSpec the panel describes for ``recording_collection`` (scene-object meshes not included).

    An empty role table means :func:`detected_roles`.  ValueError on settings
    that do not make a spec (unknown role, no file chosen, …).
    """
    info = recording_info(recording_collection)
    if not info:
        raise SettingsError(f"{getattr(recording_collection, 'name', recording_collection)!r} is not an EMA recording")
    coils = [str(c) for c in info.get("coils", [])]
    roles = table_roles(props) or detected_roles(recording_collection)
    fields: dict[str, Any] = {
        "roles": roles,
        "references": _references(props, coils),
        "bind_frame": None if props.bind_frame < 0 else int(props.bind_frame),
        "chain_bones": int(props.chain_bones),
        "root_follows_jaw": bool(props.root_follows_jaw),
        "volume_preserve": bool(props.volume_preserve),
        "hinge_mm": tuple(props.hinge_mm) if props.hinge_mode == "GIVEN" else None,
        "markers": bool(props.markers),
        "marker_radius_mm": float(props.marker_radius_mm),
        "tongue_curve": props.tongue_curve.lower(),
        "skin_weights": "arc" if props.skin_weights == "ARC" else "envelope",
        "collision": bool(props.collision),
        "jaw": "hinge" if props.jaw_mode == "HINGE" else "full",
        "head_correct": bool(props.head_correct),
        "name": f"EMA {info.get('name') or recording_collection.name}",
    }
    for part in _PARTS:
        fields.update(_mesh_fields(part, getattr(props, part)))
    fields.update(_frame_fields(props))
    return RigSpec(**fields)


def remember_roles(props: EMA_PG_rig, spec: RigSpec) -> None:
    """Show the roles a build used in the table (when it was empty and they were detected)."""
    if not table_roles(props):
        set_roles(props, spec.roles)
