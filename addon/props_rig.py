"""Rig settings of the panel: role table, meshes and options, nested in ``Scene.ema_rig.rig``.

:func:`ema_rig.addon.rig_spec.spec_from_props` turns these into one ``RigSpec``.
Coils are stored by name (a string), and picked through an enum whose items
are the coils of the active recording, so a stored choice never shifts when the
recording changes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import bpy
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    FloatVectorProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from ..rigging.geometry.roles import ALL_TONGUE_ROLES, ROLE_PRESETS, ROLES

#: ``role_preset`` items: detection from coil names, then every preset of :data:`ROLE_PRESETS`.
PRESET_ITEMS = (
    ("AUTO", "From Coil Names", "Detect roles from the coil names (T1/tt/tip …) and their positions"),
    *((key, key, f"The {key} coil names") for key in ROLE_PRESETS),
)
UNIT_ITEMS = (
    ("AUTO", "Auto", "Detect from the mesh size (a vocal-tract part is 30–120 mm)"),
    ("MM", "mm", "Millimetres"),
    ("CM", "cm", "Centimetres"),
    ("M", "m", "Metres"),
)
AXES_ITEMS = (
    ("CANONICAL", "Canonical", "x = subject's left, y = back of the head, z = up (Blender's convention)"),
    ("ARTISYNTH", "ArtiSynth", "ArtiSynth models: x = back, y = lateral, z = up"),
    ("ARTIMATE", "artimate", "artimate's model.blend and Tongue.ply: x = front, y = left, z = up"),
)
SOURCE_ITEMS = (
    ("BUILTIN", "Built-in", "Procedural mesh shaped to the recording's coils"),
    ("FILE", "File", "A mesh file (PLY, OBJ, STL, OFF, glTF)"),
    ("OBJECT", "Object", "A mesh object of this scene (its evaluated mesh in world space)"),
)
_NONE = "NONE"
#: Dynamic enum items must stay referenced while Blender shows them (a known bpy pitfall).
_ITEM_CACHE: dict[tuple[str, ...], list[tuple]] = {}


def role_label(role: str) -> str:
    """``"tongue_tip"`` → ``"Tongue tip"``."""
    return role.replace("_", " ").capitalize()


def recording_coils(collection: bpy.types.Collection | None) -> tuple[str, ...]:
    """Coil names of a recording collection, in recording order (empty for None)."""
    from ..rigging.blender.coils import recording_info

    return tuple(str(c) for c in recording_info(collection).get("coils", []))


def scene_coils(scene: bpy.types.Scene | None) -> tuple[str, ...]:
    """Coil names of the scene's active recording (empty without one)."""
    from .props import active_recording

    return recording_coils(active_recording(scene)) if scene is not None else ()


# --------------------------------------------------------------------- one role row
def _coil_items(self: EMA_PG_role, context: bpy.types.Context | None) -> list[tuple]:
    scene = self.id_data if isinstance(self.id_data, bpy.types.Scene) else getattr(context, "scene", None)
    coils = scene_coils(scene)
    extra = (self.coil,) if self.coil and self.coil not in coils else ()
    key = (*coils, "|", *extra)
    if key not in _ITEM_CACHE:
        items = [(_NONE, "—", "No coil: the role is left out", "BLANK1", 0)]
        items += [(c, c, f"Coil {c}", "EMPTY_SINGLE_ARROW", i + 1) for i, c in enumerate(coils)]
        items += [(c, f"{c} (not in recording)", "This coil is not in the active recording", "ERROR",
                   len(coils) + 1) for c in extra]
        _ITEM_CACHE[key] = items
    return _ITEM_CACHE[key]


def _get_coil(self: EMA_PG_role) -> int:
    if not self.coil:
        return 0
    return next((item[4] for item in _coil_items(self, None) if item[0] == self.coil), 0)


def _set_coil(self: EMA_PG_role, value: int) -> None:
    ident = next((item[0] for item in _coil_items(self, None) if item[4] == value), _NONE)
    self.coil = "" if ident == _NONE else ident


class EMA_PG_role(bpy.types.PropertyGroup):
    """One row of the role table: an articulatory role and the coil that plays it."""

    role: StringProperty(name="Role", description="Articulatory role (tongue_tip, jaw, …)")
    coil: StringProperty(name="Coil", description="Name of the coil playing this role (empty: none)")
    coil_choice: EnumProperty(
        name="Coil",
        description="Coil of the active recording that plays this role",
        items=_coil_items,
        get=_get_coil,
        set=_set_coil,
    )


# --------------------------------------------------------------------- one mesh
def _is_plain_mesh(_self: bpy.types.PropertyGroup, ob: bpy.types.Object) -> bool:
    """Meshes the user made or imported (not those of a built rig)."""
    return ob.type == "MESH" and "ema_rig_part" not in ob


class EMA_PG_mesh(bpy.types.PropertyGroup):
    """Where one anatomical mesh comes from: built-in, a file (with units and axes) or a scene object."""

    source: EnumProperty(name="Source", description="Where the mesh comes from", items=SOURCE_ITEMS)
    filepath: StringProperty(name="File", description="Mesh file (PLY, OBJ, STL, OFF, glTF)",
                             subtype="FILE_PATH")
    object: PointerProperty(name="Object", description="Mesh object of this scene", type=bpy.types.Object,
                            poll=_is_plain_mesh)
    units: EnumProperty(name="Units", description="Unit of the coordinates in the file", items=UNIT_ITEMS)
    axes: EnumProperty(name="Axes", description="Axis convention of the file", items=AXES_ITEMS)


# --------------------------------------------------------------------- the rig settings
class EMA_PG_rig(bpy.types.PropertyGroup):
    """Everything the Build button turns into a RigSpec (lengths in mm)."""

    roles: CollectionProperty(type=EMA_PG_role, name="Roles")
    role_preset: EnumProperty(name="Preset", description="Role assignment to apply", items=PRESET_ITEMS)
    tongue: PointerProperty(type=EMA_PG_mesh, name="Tongue")
    maxilla: PointerProperty(type=EMA_PG_mesh, name="Maxilla")
    mandible: PointerProperty(type=EMA_PG_mesh, name="Mandible")
    bind_frame: IntProperty(
        name="Bind Sample",
        description="Recording sample (0-based) at which the rig is bound; −1: the sample nearest the "
        "median tongue shape",
        default=-1,
        min=-1,
    )
    chain_bones: IntProperty(name="Chain Bones", description="Bones in the Spline IK tongue chain",
                             default=10, min=2, max=64)
    root_follows_jaw: BoolProperty(name="Root Follows Jaw", default=True,
                                   description="The tongue root is carried by the mandible")
    volume_preserve: BoolProperty(name="Preserve Volume", default=False,
                                  description="Spline IK thickens the tongue where it is compressed")
    hinge_mode: EnumProperty(
        name="Hinge",
        description="Jaw hinge position",
        items=(("AUTO", "Fit", "Fit the hinge to the jaw coil's path"),
               ("GIVEN", "Given", "Use the hinge position below (mm, head axes)")),
    )
    hinge_mm: FloatVectorProperty(name="Hinge (mm)", description="Jaw hinge in head axes, mm", size=3,
                                  default=(0.0, 80.0, -20.0))
    markers: BoolProperty(name="Coil Markers", default=True, description="Show a small sphere at each coil")
    marker_radius_mm: FloatProperty(name="Marker Radius (mm)", default=1.5, min=0.01, soft_max=10.0,
                                    description="Radius of the coil markers")
    tongue_curve: EnumProperty(
        name="Tongue Curve",
        description="How the tongue midline is built",
        items=(("SEGMENTS", "Segments", "One curve and Spline IK chain per coil gap"),
               ("SINGLE", "Single", "One curve through all tongue coils")),
    )
    skin_weights: EnumProperty(
        name="Skin Weights",
        description="How the tongue mesh is weighted to the chain",
        items=(("ARC", "Arc Length", "Weights by position along the midline (vertex groups)"),
               ("ENVELOPE", "Envelope", "Blender bone envelopes")),
    )
    collision: BoolProperty(name="Palate Collision", default=True,
                            description="A Geometry Nodes stage after the armature keeps the tongue outside the maxilla")
    jaw_mode: EnumProperty(
        name="Jaw",
        description="How the mandible follows the jaw coil",
        items=(("FULL", "Rotate + Translate", "Rotation about the hinge plus the glide and lateral shift that "
                "bring the incisor onto the jaw coil"),
               ("HINGE", "Hinge Only", "Rotation about the hinge axis only (Locked Track)")),
    )
    head_correct: BoolProperty(name="Head Correction", default=True,
                               description="Remove head motion with the head reference coils (and align to the "
                                           "occlusal frame) before building, when the recording has them")
    eval_leave_out: EnumProperty(
        name="Leave Out",
        description="Evaluate a rig built without this tongue coil hooked: how well the mesh predicts it, "
                    "against interpolation between its neighbours",
        items=(("NONE", "None", "Evaluate the rig as built"),
               *((r, r.replace("_", " ").capitalize(), f"Leave the {r.replace('_', ' ')} coil out")
                 for r in ALL_TONGUE_ROLES)),
    )


def ensure_role_rows(rig: EMA_PG_rig) -> None:
    """Give the role table one row per role of :data:`ROLES`, in that order (existing rows kept)."""
    present = {item.role for item in rig.roles}
    for role in ROLES:
        if role not in present:
            rig.roles.add().role = role
    for target, role in enumerate(ROLES):
        current = next(i for i, item in enumerate(rig.roles) if item.role == role)
        if current != target:
            rig.roles.move(current, target)


def set_roles(rig: EMA_PG_rig, roles: Mapping[str, str]) -> None:
    """Fill the table from ``{role: coil}``; roles not given become blank."""
    ensure_role_rows(rig)
    for item in rig.roles:
        item.coil = str(roles.get(item.role, ""))


def table_roles(rig: EMA_PG_rig) -> dict[str, str]:
    """The table as ``{role: coil}`` (blank rows left out)."""
    return {item.role: item.coil for item in rig.roles if item.coil and item.role in ROLES}


def roles_fit(rig: EMA_PG_rig, coils: Sequence[str]) -> bool:
    """True when the table assigns something and every assigned coil is one of ``coils``."""
    assigned = table_roles(rig)
    return bool(assigned) and all(c in coils for c in assigned.values())


CLASSES = (EMA_PG_role, EMA_PG_mesh, EMA_PG_rig)
