"""``RigSpec``: everything ``build_rig`` needs to know besides the recording.

Built from the panel's properties, CLI flags or :meth:`RigSpec.from_recording`;
stored in a .blend (as a JSON string custom property) or a JSON file through
:meth:`RigSpec.to_dict` / :meth:`RigSpec.from_dict`.  Lengths in mm.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ...ema_bvh.errors import SettingsError
from ...ema_bvh.recording import Recording
from ..geometry.axes import axes_matrix
from ..geometry.roles import (
    ALL_TONGUE_ROLES,
    ROLES,
    coil_medians,
    default_references,
    default_roles,
    role_key,
)

__all__ = ["SPEC_VERSION", "RigSpec"]

SPEC_VERSION = 1

Axes = str | tuple[tuple[float, float, float], ...] | None
Units = str | float | None


def _path(value: Any) -> str | None:
    return None if value in (None, "") else os.fspath(value)


def _axes(value: Any) -> Axes:
    """A preset name (checked), None, or a 3x3 matrix as nested tuples."""
    if value is None or isinstance(value, str):
        if value is not None:
            axes_matrix(value)  # raises ValueError for an unknown preset
        return value
    return tuple(tuple(float(x) for x in row) for row in axes_matrix(value))


def _units(value: Any, field: str) -> Units:
    if value is None or isinstance(value, str):
        if isinstance(value, str) and value.strip().lower() not in ("m", "cm", "mm"):
            raise SettingsError(f"{field}: units must be 'm', 'cm', 'mm', a number (mm per unit) or None")
        return value
    v = float(value)
    if not np.isfinite(v) or v <= 0:
        raise SettingsError(f"{field}: units must be positive (mm per unit), got {value!r}")
    return v


@dataclasses.dataclass
class RigSpec:
    """The rig description: coil roles, meshes, bind frame, chain, hinge and display options."""

    roles: dict[str, str]
    references: tuple[str, ...] = ()
    tongue_mesh: str | None = None  # None: the built-in procedural tongue
    tongue_units: Units = None  # None: detect from the extent
    tongue_axes: Axes = None  # preset name ("artisynth", "artimate", …), 3x3 rows, or None = canonical
    maxilla_mesh: str | None = None  # None: procedural
    maxilla_units: Units = None
    maxilla_axes: Axes = None
    maxilla_frame: str = "tongue"  # "tongue": shares the user tongue's model frame; "recording": already registered
    mandible_mesh: str | None = None  # None: procedural
    mandible_units: Units = None
    mandible_axes: Axes = None
    mandible_frame: str = "tongue"  # as maxilla_frame (a registered mandible sits at the bind pose)
    bind_frame: int | None = None  # None: the frame nearest the median tongue configuration
    chain_bones: int = 10
    root_follows_jaw: bool = True
    volume_preserve: bool = False  # Spline IK xz_scale_mode VOLUME_PRESERVE instead of NONE
    hinge_mm: tuple[float, float, float] | None = None  # None: fit to the jaw coil
    markers: bool = True
    marker_radius_mm: float = 1.5
    envelope_distance_mm: float = 10.0  # minimum envelope fall-off distance per bone
    root_length_mm: float | None = None  # None: 0.9 × the T1–T2–T3 path, 20–45 mm
    root_dorsum_share: float = 0.5  # root hooks: this share follows the dorsum coil, the rest the mandible
    tongue_curve: str = "segments"  # "segments": one curve + Spline IK chain per coil gap; "single": one curve
    skin_weights: str = "arc"  # "arc": arc_length_weights as vertex groups; "envelope": Blender envelopes
    collision: bool = True  # a Geometry Nodes stage after the Armature keeps the tongue out of the maxilla
    jaw: str = "full"  # "full": rotation about the hinge + translation (incisor follows the coil); "hinge": rotation only
    head_correct: bool = True  # remove head motion (and align to the occlusal frame) when there are references
    leave_out: str | None = None  # a tongue role whose coil is shown but not hooked (leave-one-coil-out evaluation)
    name: str = "EMA rig"

    def __post_init__(self) -> None:
        roles = {str(k): str(v) for k, v in dict(self.roles).items()}
        unknown = [r for r in roles if r not in ROLES]
        if unknown:
            raise SettingsError(f"unknown roles {unknown}; roles are {', '.join(ROLES)}")
        self.roles = roles
        self.references = tuple(str(r) for r in self.references)
        for f in ("tongue_mesh", "maxilla_mesh", "mandible_mesh"):
            setattr(self, f, _path(getattr(self, f)))
        for part in ("tongue", "maxilla", "mandible"):
            setattr(self, f"{part}_units", _units(getattr(self, f"{part}_units"), f"{part}_units"))
            setattr(self, f"{part}_axes", _axes(getattr(self, f"{part}_axes")))
        if self.bind_frame is not None:
            if int(self.bind_frame) != self.bind_frame or self.bind_frame < 0:
                raise SettingsError(f"bind_frame must be a frame index >= 0 or None, got {self.bind_frame!r}")
            self.bind_frame = int(self.bind_frame)
        if int(self.chain_bones) != self.chain_bones or not 2 <= self.chain_bones <= 64:
            raise SettingsError(f"chain_bones must be an integer in 2..64, got {self.chain_bones!r}")
        self.chain_bones = int(self.chain_bones)
        if self.hinge_mm is not None:
            h = tuple(float(v) for v in self.hinge_mm)
            if len(h) != 3 or not np.all(np.isfinite(h)):
                raise SettingsError(f"hinge_mm must be three finite numbers or None, got {self.hinge_mm!r}")
            self.hinge_mm = h
        for f in ("marker_radius_mm", "envelope_distance_mm"):
            v = float(getattr(self, f))
            if not np.isfinite(v) or v <= 0:
                raise SettingsError(f"{f} must be positive, got {getattr(self, f)!r}")
            setattr(self, f, v)
        if self.root_length_mm is not None:
            v = float(self.root_length_mm)
            if not np.isfinite(v) or v <= 0:
                raise SettingsError(f"root_length_mm must be positive or None, got {self.root_length_mm!r}")
            self.root_length_mm = v
        share = float(self.root_dorsum_share)
        if not 0.0 <= share <= 1.0:
            raise SettingsError(f"root_dorsum_share must be in 0..1, got {self.root_dorsum_share!r}")
        self.root_dorsum_share = share
        if self.tongue_curve not in ("segments", "single"):
            raise SettingsError(f"tongue_curve must be 'segments' or 'single', got {self.tongue_curve!r}")
        if self.skin_weights not in ("arc", "envelope"):
            raise SettingsError(f"skin_weights must be 'arc' or 'envelope', got {self.skin_weights!r}")
        self.root_follows_jaw = bool(self.root_follows_jaw)
        self.volume_preserve = bool(self.volume_preserve)
        self.markers = bool(self.markers)
        self.collision = bool(self.collision)
        for f in ("maxilla_frame", "mandible_frame"):
            if getattr(self, f) not in ("tongue", "recording"):
                raise SettingsError(f"{f} must be 'tongue' or 'recording', got {getattr(self, f)!r}")
        if self.jaw not in ("full", "hinge"):
            raise SettingsError(f"jaw must be 'full' (rotation + translation) or 'hinge', got {self.jaw!r}")
        self.head_correct = bool(self.head_correct)
        if self.leave_out in ("", None):
            self.leave_out = None
        else:
            self.leave_out = role_key(str(self.leave_out), "leave_out")
            if self.leave_out not in ALL_TONGUE_ROLES:
                raise SettingsError(f"leave_out must be a tongue role ({', '.join(ALL_TONGUE_ROLES)}), got {self.leave_out!r}")
            if self.leave_out not in self.roles:
                raise SettingsError(f"leave_out {self.leave_out!r} has no coil in the role map")
        self.name = str(self.name) or "EMA rig"

    @classmethod
    def from_recording(cls, rec: Recording, **overrides: Any) -> RigSpec:
        """A spec with roles and references detected from ``rec``'s coil names (and positions)."""
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(overrides) - fields)
        if unknown:
            raise TypeError(f"unknown RigSpec fields {unknown}")
        if "roles" not in overrides:
            overrides["roles"] = default_roles(rec.coils, coil_medians(rec))
        overrides.setdefault("references", default_references(rec.coils))
        if "name" not in overrides:
            stem = rec.meta.get("name") or (Path(rec.meta["path"]).stem if rec.meta.get("path") else "")
            overrides["name"] = f"EMA {stem}" if stem else "EMA rig"
        return cls(**overrides)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (tuples as lists) with a ``version`` key."""
        out: dict[str, Any] = {"version": SPEC_VERSION}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, tuple):
                v = [list(x) if isinstance(x, tuple) else x for x in v]
            elif isinstance(v, dict):
                v = dict(v)
            out[f.name] = v
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RigSpec:
        """Inverse of :meth:`to_dict`; unknown keys (from a newer version) are ignored."""
        if "roles" not in data:
            raise SettingsError("rig spec has no 'roles'")
        version = data.get("version", SPEC_VERSION)
        if not isinstance(version, int) or version > SPEC_VERSION:
            raise SettingsError(f"rig spec version {version!r} is newer than this program ({SPEC_VERSION})")
        fields = {f.name for f in dataclasses.fields(cls)}
        kwargs = {k: v for k, v in data.items() if k in fields}
        for key in ("references", "hinge_mm"):
            if kwargs.get(key) is not None:
                kwargs[key] = tuple(kwargs[key])
        for key in ("tongue_axes", "maxilla_axes", "mandible_axes"):
            if isinstance(kwargs.get(key), list):
                kwargs[key] = tuple(tuple(row) for row in kwargs[key])
        return cls(**kwargs)
