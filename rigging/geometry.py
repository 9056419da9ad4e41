"""The pure (bpy-free) rig geometry in one namespace, plus the choice of the bind frame.

The implementations live in :mod:`.tongue_curve` (NURBS midline, bone joints),
:mod:`.envelope` (Blender's envelope weights, skinning model), :mod:`.hinge`
(jaw hinge fit), :mod:`.meshes` (mesh loading), :mod:`.placement` (tongue mesh
placement) and :mod:`.procedural` (built-in meshes).  Units: mm, canonical axes.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ..ema_bvh.recording import Recording
from .envelope import (
    arc_length_weights,
    armature_deform,
    bone_frames,
    envelope_radii_from_mesh,
    envelope_weights,
)
from .hinge import DEFAULT_HINGE_OFFSET_MM, HingeFit, default_hinge, fit_hinge, jaw_angle, rotate_about_hinge
from .meshes import load_mesh, subdivide_to_edge
from .placement import TonguePlacement, fit_tongue_placement, place_tongue_mesh
from .procedural import procedural_mandible, procedural_maxilla, procedural_tongue, uv_sphere
from .roles import MIN_TONGUE_COILS, tongue_roles
from .tongue_curve import (
    blender_sample_count,
    chain_along_curve,
    eval_nurbs,
    hook_weights,
    hooked_control_points,
    interpolation_matrix,
    midline_points,
    move_segments,
    point_displacement,
    segment_bone_counts,
    segment_control_points,
    segmented_chain,
    tongue_control_points,
)

__all__ = [
    "DEFAULT_HINGE_OFFSET_MM",
    "HingeFit",
    "TonguePlacement",
    "arc_length_weights",
    "armature_deform",
    "bind_positions",
    "blender_sample_count",
    "bone_frames",
    "chain_along_curve",
    "choose_bind_frame",
    "default_hinge",
    "envelope_radii_from_mesh",
    "envelope_weights",
    "eval_nurbs",
    "fit_hinge",
    "fit_tongue_placement",
    "hook_weights",
    "hooked_control_points",
    "interpolation_matrix",
    "jaw_angle",
    "load_mesh",
    "midline_points",
    "move_segments",
    "place_tongue_mesh",
    "point_displacement",
    "procedural_mandible",
    "procedural_maxilla",
    "procedural_tongue",
    "rotate_about_hinge",
    "segment_bone_counts",
    "segment_control_points",
    "segmented_chain",
    "subdivide_to_edge",
    "tongue_control_points",
    "uv_sphere",
]


def _bind_columns(rec: Recording, roles: Mapping[str, str]) -> list[int]:
    tongue = tongue_roles(roles)
    if len(tongue) < MIN_TONGUE_COILS:
        raise ValueError(f"at least {MIN_TONGUE_COILS} tongue roles are needed to choose a bind frame; "
                         f"roles given: {sorted(roles)}")
    names = [roles[r] for r in tongue] + ([roles["jaw"]] if "jaw" in roles else [])
    return [rec.index(n) for n in names]


def choose_bind_frame(rec: Recording, roles: Mapping[str, str]) -> int:
    """The frame nearest (sum of squared distances, mm²) to the per-coil median configuration.

    Only frames where every tongue coil (and the jaw coil, if it has a role) is
    valid are candidates; the medians are taken over those frames, per coil and
    axis.  Raises ValueError when no frame has all of them valid.
    """
    cols = _bind_columns(rec, roles)
    ok = rec.valid[:, cols].all(axis=1)
    if not ok.any():
        raise ValueError(f"no frame where all of {[rec.coils[c] for c in cols]} are valid: cannot bind the rig")
    frames = np.flatnonzero(ok)
    pos = rec.positions[frames][:, cols]  # (K, C, 3)
    median = np.median(pos, axis=0)
    cost = ((pos - median) ** 2).sum(axis=(1, 2))
    return int(frames[int(np.argmin(cost))])


def bind_positions(rec: Recording, roles: Mapping[str, str], frame: int) -> dict[str, np.ndarray]:
    """``{role: (3,) position in mm}`` at ``frame`` for every role whose coil is valid there."""
    out: dict[str, np.ndarray] = {}
    for role, coil in roles.items():
        c = rec.index(coil)
        if rec.valid[frame, c]:
            out[role] = rec.positions[frame, c].copy()
    return out
