"""Everything the Blender rig needs, computed in numpy before any Blender data exists (no bpy).

:func:`plan_rig` turns a :class:`~ema_rig.ema_bvh.recording.Recording` and a
:class:`~.spec.RigSpec` into a :class:`RigPlan`: the bind frame, the tongue
midline, the NURBS control points with the hooks (target, strength) of each
point, the bone joints, the skinning weights, the hinge and the three meshes,
all in mm and canonical axes (x = subject's left, y = back, z = up).  A bad
mesh path, a missing role or degenerate coils fail here, so the Blender builder
never has to undo half a rig for them.

Hook targets are role names: ``"jaw"`` means the mandible pivot (which rotates
about the hinge), the tongue roles mean the coil's location.  Root points
follow the mandible with ``1 − root_dorsum_share`` and the dorsum coil with
``root_dorsum_share``; with ``root_follows_jaw=False`` only the dorsum share is
kept (the rest of the root stays fixed in the head); without a jaw coil the
root follows the dorsum fully.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import numpy as np

from ...ema_bvh.errors import SettingsError
from ...ema_bvh.recording import Recording
from ..geometry.bind import bind_positions, choose_bind_frame
from ..geometry.envelope import arc_length_weights, envelope_radii_from_mesh, envelope_weights
from ..geometry.hinge import HingeFit, default_hinge, fit_hinge, jaw_angle
from ..geometry.jaw import JawMotion, jaw_motion
from ..geometry.nurbs import eval_nurbs, interpolation_matrix
from ..geometry.placement import TonguePlacement, fit_tongue_placement
from ..geometry.procedural import procedural_mandible, procedural_maxilla, procedural_tongue
from ..geometry.roles import MIN_TONGUE_COILS, check_roles, tongue_roles
from ..geometry.tongue_curve import (
    chain_along_curve,
    hook_weights,
    midline_through,
    segment_bone_counts,
    segment_control_points,
    segmented_chain,
)
from ..mesh.io import load_mesh, subdivide_to_edge
from .spec import RigSpec

__all__ = ["N_ROOT", "CurvePlan", "RigPlan", "plan_rig", "snap_surface", "through_point_hooks"]

#: Extrapolated root points in front of T3 on the midline.
N_ROOT = 2
#: A user's tongue mesh is split until no edge is longer than this (mm).
TONGUE_EDGE_MM = 2.0
#: Envelope radii as a fraction of the bones' cross-section (the value measured best in the numpy model).
ENVELOPE_RADIUS_SCALE = 0.25
#: Upper incisor relative to the tongue tip coil when neither an incisor nor a jaw coil exists (mm).
UPPER_INCISOR_FROM_TIP_MM = np.array([0.0, -11.0, 5.0])
#: Upper incisor relative to the jaw (lower incisor) coil with the jaw closed (mm).
UPPER_FROM_LOWER_INCISOR_MM = np.array([0.0, -2.0, 15.0])

Hooks = dict[str, float]


@dataclasses.dataclass
class CurvePlan:
    """One NURBS curve (order 4, endpoints on, weights 1): control points in mm and their hooks."""

    points_mm: np.ndarray  # (n, 3)
    hooks: list[Hooks]  # per point {target role: strength}, applied jaw first
    n_bones: int  # bones of the Spline IK chain that follows this curve


@dataclasses.dataclass
class RigPlan:
    """The whole rig in mm at the bind frame (see the module docstring)."""

    spec: RigSpec
    roles: dict[str, str]
    bind_frame: int
    bind_mm: dict[str, np.ndarray]  # role -> coil position at the bind frame
    through_mm: np.ndarray  # (N_ROOT + N, 3) root ... back coil ... T1 (the N hooked tongue coils)
    curves: list[CurvePlan]
    joints_mm: np.ndarray  # (B + 1, 3) bone joints root -> tip
    tongue_vertices_mm: np.ndarray
    tongue_faces: np.ndarray
    weights: np.ndarray  # (V, B) float32 skinning weights
    envelope_mm: tuple[np.ndarray, np.ndarray, np.ndarray] | None  # head/tail radius, distance per bone
    mandible_vertices_mm: np.ndarray
    mandible_faces: np.ndarray
    maxilla_vertices_mm: np.ndarray
    maxilla_faces: np.ndarray
    hinge: HingeFit
    has_jaw: bool
    upper_incisor_mm: np.ndarray
    lower_incisor_mm: np.ndarray
    placement: TonguePlacement | None
    notes: list[str] = dataclasses.field(default_factory=list)
    tongue_roles: list[str] = dataclasses.field(default_factory=list)  # hooked tongue roles, tip → back
    jaw_motion: JawMotion | None = None  # per-sample mandible rotation + translation (None: no jaw)

    @property
    def n_bones(self) -> int:
        """Bones in the whole chain."""
        return len(self.joints_mm) - 1


Mesh = tuple[np.ndarray, np.ndarray]


def through_point_hooks(spec: RigSpec, has_jaw: bool, n_root: int = N_ROOT,
                        tongue: list[str] | None = None) -> list[Hooks]:
    """Hooks ``{target: strength}`` of each through point: root points first, then the tongue coils back → tip.

    ``tongue``: the hooked tongue roles tip → back (default tip, blade, dorsum);
    the root shares follow the back coil.
    """
    tongue = list(tongue) if tongue is not None else ["tongue_tip", "tongue_blade", "tongue_dorsum"]
    back = tongue[-1]
    share = spec.root_dorsum_share
    if not has_jaw:
        root: Hooks = {back: 1.0}
    elif spec.root_follows_jaw:
        root = {k if k != "tongue_dorsum" else back: w for k, w in hook_weights({0: "jaw"}, share)[0].items()}
    else:
        root = {back: share} if share > 0 else {}
    return [dict(root) for _ in range(n_root)] + [{r: 1.0} for r in tongue[::-1]]


def _check_bind(rec: Recording, roles: Mapping[str, str], frame: int) -> None:
    if not 0 <= frame < rec.n_frames:
        raise SettingsError(f"bind_frame {frame} is outside the recording (0..{rec.n_frames - 1})")
    bad = [roles[r] for r in tongue_roles(roles) if not rec.valid[frame, rec.index(roles[r])]]
    if bad:
        raise SettingsError(f"bind_frame {frame}: tongue coil(s) {', '.join(bad)} not valid there")


def _hinge(rec: Recording, spec: RigSpec, roles: Mapping[str, str], has_jaw: bool,
           upper: np.ndarray, notes: list[str]) -> HingeFit:
    if not has_jaw:
        centre = np.asarray(spec.hinge_mm, float) if spec.hinge_mm is not None else default_hinge(upper)
        if spec.hinge_mm is None:
            notes.append("no jaw coil: hinge at the anatomical default behind the upper incisor")
        return HingeFit(centre, float(np.linalg.norm(centre - upper)), 0.0, np.zeros(0), 0.0, 0,
                        spec.hinge_mm is None, "no jaw coil")
    c = rec.index(roles["jaw"])
    pos, ok = rec.positions[:, c], rec.valid[:, c]
    if spec.hinge_mm is not None:
        centre = np.asarray(spec.hinge_mm, dtype=float)
        dist = np.linalg.norm(pos[ok, 1:] - centre[1:], axis=1)
        angle = np.full(rec.n_frames, np.nan)
        angle[ok] = jaw_angle(pos[ok], centre)
        arc = float(np.ptp(np.unwrap(np.radians(angle[ok])))) if ok.any() else 0.0
        return HingeFit(centre, float(dist.mean()), float(dist.std()), angle, float(np.degrees(arc)),
                        int(ok.sum()), False, "")
    fit = fit_hinge(pos, ok, reference_mm=upper if "upper_incisor" in roles else None)
    if fit.fallback:
        notes.append(f"hinge fit rejected ({fit.reason}): anatomical default used")
    return fit


def _incisors(rec: Recording, roles: Mapping[str, str], bind: Mapping[str, np.ndarray],
              has_jaw: bool, notes: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """(upper, lower) incisor positions (mm) for procedural meshes and the default hinge."""
    if "upper_incisor" in bind:
        upper = bind["upper_incisor"]
    elif has_jaw:
        c = rec.index(roles["jaw"])
        pos = rec.positions[rec.valid[:, c], c]
        upper = pos[int(np.argmax(pos[:, 2]))] + UPPER_FROM_LOWER_INCISOR_MM  # most closed sample
        notes.append("no upper-incisor coil: upper incisor estimated from the jaw coil")
    else:
        upper = bind[tongue_roles(bind)[0]] + UPPER_INCISOR_FROM_TIP_MM
        notes.append("no upper-incisor or jaw coil: upper incisor estimated from the tongue tip")
    lower = bind["jaw"] if has_jaw else upper - UPPER_FROM_LOWER_INCISOR_MM
    return np.asarray(upper, float), np.asarray(lower, float)


def _median_edge(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Median triangle edge length (mm)."""
    tri = np.asarray(vertices, dtype=float)[np.asarray(faces)]
    return float(np.median(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2)))


def _load(path: str, units, axes) -> Mesh:
    return load_mesh(path, units=units, axes=axes)


def _rigid(placement: TonguePlacement | None, vertices: np.ndarray) -> np.ndarray:
    """A jaw/maxilla from the tongue's model: the tongue's placement without its bend."""
    if placement is None:
        return vertices
    return dataclasses.replace(placement, bend_y=np.zeros(0), bend_z=np.zeros(0)).apply(vertices)


def plan_rig(rec: Recording, spec: RigSpec, meshes: Mapping[str, Mesh] | None = None) -> RigPlan:
    """Compute the rig (see the module docstring); ``meshes`` overrides parts with ``(vertices mm, faces)``.

    ``meshes`` keys: ``"tongue"``, ``"mandible"``, ``"maxilla"``; arrays in mm
    and canonical axes, used instead of ``spec``'s file or the procedural mesh
    (a tongue given this way is still subdivided and placed under the coils).
    User jaw and maxilla meshes are taken to share the user tongue's model frame
    and get the tongue's rigid placement (``spec.maxilla_frame`` /
    ``mandible_frame`` ``"tongue"``, e.g. the parts of one anatomical model);
    with ``"recording"`` (meshes registered into the EMA space) or a procedural
    tongue they are used as they are (already in the recording's head frame).
    Raises ValueError (EmaFormatError for mesh files) on bad input.
    """
    meshes = dict(meshes or {})
    unknown = sorted(set(meshes) - {"tongue", "mandible", "maxilla"})
    if unknown:
        raise SettingsError(f"unknown mesh parts {unknown}; use tongue, mandible, maxilla")
    notes: list[str] = []
    roles = check_roles(spec.roles, rec.coils)
    if "jaw" in roles and not rec.valid[:, rec.index(roles["jaw"])].any():
        notes.append(f"jaw coil {roles['jaw']} is never valid: rig built without a jaw")
        roles.pop("jaw")
    hooked = [r for r in tongue_roles(roles) if r != spec.leave_out]
    if len(hooked) < MIN_TONGUE_COILS:
        raise SettingsError(f"leaving {spec.leave_out} out leaves {len(hooked)} tongue coil(s); the rig needs "
                         f"{MIN_TONGUE_COILS}")
    bind_roles = {r: roles[r] for r in (*tongue_roles(roles), "jaw") if r in roles}
    if spec.bind_frame is None:
        frame = choose_bind_frame(rec, bind_roles)
    else:
        frame = spec.bind_frame
        _check_bind(rec, roles, frame)
    bind = bind_positions(rec, roles, frame)
    has_jaw = "jaw" in bind
    if "jaw" in roles and not has_jaw:
        notes.append(f"jaw coil {roles['jaw']} not valid at the bind frame: rig built without a jaw")
    q = midline_through(np.array([bind[r] for r in hooked]), n_root=N_ROOT, root_length_mm=spec.root_length_mm)
    upper, lower = _incisors(rec, roles, bind, has_jaw, notes)
    hinge = _hinge(rec, spec, roles, has_jaw, upper, notes)
    motion = None
    if has_jaw:
        c = rec.index(roles["jaw"])
        motion = jaw_motion(rec.positions[:, c], rec.valid[:, c], hinge.center_mm, bind["jaw"], mode=spec.jaw)

    hooks = through_point_hooks(spec, has_jaw, tongue=hooked)
    if spec.tongue_curve == "segments":
        segs = segment_control_points(q)
        counts = segment_bone_counts(q, spec.chain_bones)
        curves = [CurvePlan(segs[k], [hooks[k], hooks[k], hooks[k + 1], hooks[k + 1]], int(counts[k]))
                  for k in range(len(segs))]
        joints = segmented_chain(segs, counts, n_samples=2000)
    else:
        points = interpolation_matrix(len(q), 4) @ q
        curves = [CurvePlan(points, hooks, spec.chain_bones)]
        joints = chain_along_curve(eval_nurbs(points, 4, 4000), spec.chain_bones)

    tv, tf, placement = _tongue_mesh(spec, meshes, q)
    weights, envelope = _skin(spec, tv, joints)
    mv, mf, xv, xf = _jaw_meshes(spec, meshes, placement, hinge, upper, lower, has_jaw)
    return RigPlan(spec, roles, frame, bind, q, curves, joints, tv, tf, weights, envelope, mv, mf, xv, xf,
                   hinge, has_jaw, upper, lower, placement, notes, hooked, motion)


def _tongue_mesh(spec: RigSpec, meshes: Mapping[str, Mesh], q: np.ndarray,
                 ) -> tuple[np.ndarray, np.ndarray, TonguePlacement | None]:
    """The tongue mesh under the through points ``q``: the user's (subdivided if coarse, placed) or built in."""
    if "tongue" not in meshes and not spec.tongue_mesh:
        tv, tf = procedural_tongue(q)
        return tv, tf, None
    tv, tf = meshes["tongue"] if "tongue" in meshes else _load(spec.tongue_mesh, spec.tongue_units, spec.tongue_axes)
    if _median_edge(tv, tf) > TONGUE_EDGE_MM:  # coarse: split to ~2 mm edges (a fine mesh is kept)
        tv, tf = subdivide_to_edge(tv, tf, TONGUE_EDGE_MM)
    placement = fit_tongue_placement(tv, q, tf)
    return placement.apply(tv), tf, placement


def _skin(spec: RigSpec, tv: np.ndarray, joints: np.ndarray) -> tuple[np.ndarray, tuple | None]:
    """Skinning weights of the tongue vertices to the bones (arc length or envelopes) and the envelopes."""
    envelope = None
    if spec.skin_weights == "arc":
        weights = arc_length_weights(tv, joints)
    else:
        envelope = envelope_radii_from_mesh(tv, joints[:-1], joints[1:], radius_scale=ENVELOPE_RADIUS_SCALE,
                                            min_distance=spec.envelope_distance_mm)
        weights = envelope_weights(tv, joints[:-1], joints[1:], *envelope)
    if not np.all(weights.sum(axis=1) > 1e-4):  # a vertex without weight would not move
        raise SettingsError("some tongue vertices get no skinning weight")
    return weights, envelope


def _jaw_meshes(spec: RigSpec, meshes: Mapping[str, Mesh], placement: TonguePlacement | None, hinge: HingeFit,
                upper: np.ndarray, lower: np.ndarray, has_jaw: bool) -> tuple[np.ndarray, ...]:
    """Mandible and maxilla ``(mv, mf, xv, xf)``: the user's (with the tongue's rigid placement) or built in."""
    if "mandible" in meshes or spec.mandible_mesh:
        mv, mf = meshes["mandible"] if "mandible" in meshes else _load(spec.mandible_mesh, spec.mandible_units,
                                                                      spec.mandible_axes)
        mv = _rigid(placement if spec.mandible_frame == "tongue" else None, mv)
    else:
        mv, mf = procedural_mandible(hinge.center_mm, lower)
        if has_jaw:
            mv = snap_surface(mv, lower)
    if "maxilla" in meshes or spec.maxilla_mesh:
        xv, xf = meshes["maxilla"] if "maxilla" in meshes else _load(spec.maxilla_mesh, spec.maxilla_units,
                                                                    spec.maxilla_axes)
        xv = _rigid(placement if spec.maxilla_frame == "tongue" else None, xv)
    else:
        xv, xf = procedural_maxilla(upper, teeth=True, velum=True)  # the anatomical default
    return mv, mf, xv, xf


#: Radius (mm) of the smooth pull that puts the procedural mandible's surface through the jaw coil.
SNAP_RADIUS_MM = 6.0


def snap_surface(vertices: np.ndarray, point: np.ndarray, radius_mm: float = SNAP_RADIUS_MM) -> np.ndarray:
    """Vertices moved so that the one nearest ``point`` lands on it, neighbours with a smooth fall-off.

    The built-in mandible is a tube shaped around the incisor coil, whose surface
    passes a millimetre or two from the coil; the coil is glued to the gum, so the
    vertex nearest it is pulled onto it (weight ``(1 - (d/radius)^2)^2`` of the
    distance to that vertex), and the jaw's tracking is measured at the coil.
    """
    v = np.asarray(vertices, dtype=float).copy()
    p = np.asarray(point, dtype=float).reshape(3)
    d_all = np.linalg.norm(v - p, axis=1)
    k = int(np.argmin(d_all))
    shift = p - v[k]
    d = np.linalg.norm(v - v[k], axis=1)
    w = np.clip(1.0 - (d / radius_mm) ** 2, 0.0, None) ** 2
    return v + w[:, None] * shift
