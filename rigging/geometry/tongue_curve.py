"""The tongue midline: control points through the coils, their hooks, segments and bone joints (curves: :mod:`.nurbs`).

Pure numpy, millimetres, canonical axes (x = subject's left, y = back, z = up).

Control-point schemes (why they look like this)
-----------------------------------------------
The midline runs through *through points* ``Q`` (root points extrapolated by
:func:`midline_points`, then T3, T2, T1: root to tip).  A clamped order-4 NURBS
passes through its end control points only, so control points placed on the
coils would leave the curve mm away from T2 and T3.

* **Single curve** (:func:`tongue_control_points`): control points
  ``P = M @ Q`` (:func:`interpolation_matrix`: uniform clamped knots, Greville
  parameters) make the curve pass exactly through every coil at the bind frame
  and end on T1.  Each control point is hooked (strength 1, inverse taken at
  bind) to the coil of its through point, so it moves by exactly that coil's
  displacement; root points follow the mandible and, better, partly the dorsum
  coil (:func:`hook_weights`).  Away from the bind frame the curve misses T2/T3
  by about a third of the coils' relative displacement.
* **Helper empties** (``exact=True`` in :func:`hooked_control_points`): helpers
  driven by ``P_i = sum_j M_ij Q_j`` (simple driver expressions) keep the curve
  through every coil in every frame, *but* Spline IK keeps each joint at a fixed
  arc-length fraction, so when one stretch of tongue lengthens relative to
  another the bones slide along the curve; this made tracking worse, not better.
* **Segments** (recommended; :func:`segment_control_points`,
  :func:`segment_bone_counts`, :func:`segmented_chain`): one 4-point curve (a
  cubic Bézier) and one Spline IK chain per pair of neighbouring through
  points, end points and the adjacent inner point hooked to the end's coil.
  Every coil is then exactly a curve end and a bone joint in every frame.

Measured with a numpy model of the rig (Spline IK joints at equal arc-length
fractions, checked against Blender; :func:`.envelope.armature_deform`), 10
bones, procedural tongue, root 50 % dorsum: worst per-axis correlation between
a coil and its nearest vertex / mean distance, synthetic speaker (4 seeds) —
single curve + envelope weights ≈ 0.95 / 0.9 mm, helper empties 0.77,
segments + envelope ≥ 0.99 / 0.9 mm, segments + :func:`.envelope.arc_length_weights`
≥ 0.999 / 0.6 mm; real MOCHA fsew0_001 and AG501 sweep 0021: single curve
0.90 / ≤ 2.9 mm, segments + arc-length weights 1.00 / ≤ 0.8 mm.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ...ema_bvh.errors import SettingsError
from .nurbs import clamped_order, eval_nurbs, greville_parameters, interpolation_matrix, nurbs_basis

__all__ = [
    "chain_along_curve",
    "hook_weights",
    "hooked_control_points",
    "midline_points",
    "midline_through",
    "midline_tangents",
    "move_segments",
    "point_displacement",
    "polyline_length",
    "resample_polyline",
    "segment_bone_counts",
    "segment_control_points",
    "segmented_chain",
    "tongue_control_points",
]

TIP, BLADE, DORSUM, JAW = "tongue_tip", "tongue_blade", "tongue_dorsum", "jaw"





# ----------------------------------------------------------------------------- tongue midline
def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    if np.any(n < 1e-9):
        raise SettingsError("degenerate direction: two tongue coils coincide")
    return v / n


def _rotate_about(v: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues rotation of vector ``v`` about unit ``axis`` by ``angle`` rad."""
    return v * np.cos(angle) + np.cross(axis, v) * np.sin(angle) + axis * (axis @ v) * (1 - np.cos(angle))


#: Final direction of the tongue root, as an angle below the tip→dorsum chord (deg).
ROOT_END_ANGLE_DEG = 80.0


def midline_points(tip: np.ndarray, blade: np.ndarray, dorsum: np.ndarray, *, n_root: int = 2,
                   root_length_mm: float | None = None) -> np.ndarray:
    """Through points ``(n_root + 3, 3)`` of the tongue midline, root first, tip (T1) last, mm.

    :func:`midline_through` for the three coils tip, blade, dorsum.
    """
    return midline_through(np.array([tip, blade, dorsum], dtype=float), n_root=n_root,
                           root_length_mm=root_length_mm)


def midline_through(coils: np.ndarray, *, n_root: int = 2, root_length_mm: float | None = None) -> np.ndarray:
    """Through points ``(n_root + N, 3)`` of the midline for ``N >= 2`` coils given tip → back; root first, mm.

    The root is extrapolated behind and below the last (back) coil as a circular arc of
    ``root_length_mm`` (default 0.9 × the path through the coils, clamped to 20–45 mm):
    it leaves the back coil along the direction from its front neighbour and turns, within
    the tongue's own midsagittal plane, until it points 80° below the tip→back chord, i.e.
    down and slightly back towards the hyoid (relative to the chord, so a pitched
    head gives a pitched root).  Root points are spaced evenly along that arc.
    """
    c = np.asarray(coils, dtype=float)
    if c.ndim != 2 or c.shape[1] != 3 or len(c) < 2:
        raise SettingsError(f"need at least 2 tongue coils as (N, 3), got shape {c.shape}")
    if not np.all(np.isfinite(c)):
        raise SettingsError("tongue coil positions must be finite")
    steps = np.linalg.norm(np.diff(c, axis=0), axis=1)
    gaps = [*steps, float(np.linalg.norm(c[-1] - c[0]))]
    if min(gaps) < 1.0:
        raise SettingsError(f"tongue coils coincide (less than 1 mm apart: {min(gaps):.2f} mm)")
    span = float(steps.sum())
    t1, t3 = c[0], c[-1]
    t2 = c[-2]
    if root_length_mm is None:
        root_length_mm = float(np.clip(0.9 * span, 20.0, 45.0))
    if n_root < 0:
        raise SettingsError(f"n_root must be >= 0, got {n_root}")
    chord = _unit(t3 - t1)
    start = _unit(t3 - t2)
    # Rotation axis: the tongue's lateral direction, canonical x made perpendicular to the chord (robust
    # when the coils are collinear); rotating the chord by +90° about it points up (x × y = z).
    lateral = np.array([1.0, 0.0, 0.0]) - chord * chord[0]
    if np.linalg.norm(lateral) < 1e-6:
        raise SettingsError("tongue coils run along the lateral axis; cannot orient the midline")
    lateral = _unit(lateral)
    # target direction: chord turned down by ROOT_END_ANGLE_DEG (about the lateral axis)
    target = _rotate_about(chord, lateral, -np.radians(ROOT_END_ANGLE_DEG))
    # signed turn from the start direction to the target, measured about the lateral axis
    s_plane = start - lateral * (lateral @ start)
    s_plane = s_plane / max(np.linalg.norm(s_plane), 1e-9)
    turn = np.arctan2(lateral @ np.cross(s_plane, target), s_plane @ target)
    if turn > 0:  # the blade→dorsum direction already points below the target: keep going straight
        turn = 0.0
    s = np.linspace(0.0, root_length_mm, n_root + 1)[1:]
    if abs(turn) < 1e-6:
        root = t3 + s[:, None] * s_plane
    else:
        radius = root_length_mm / abs(turn)
        ang = turn * s / root_length_mm  # negative: turning down
        # arc: start at t3 with tangent s_plane, curving about the lateral axis
        normal = np.cross(lateral, s_plane) * np.sign(turn)  # towards the centre of curvature
        root = t3 + radius * (np.sin(np.abs(ang))[:, None] * s_plane
                              + (1 - np.cos(ang))[:, None] * normal)
    return np.vstack([root[::-1], c[::-1]])


def tongue_control_points(tip: np.ndarray, blade: np.ndarray, dorsum: np.ndarray,
                          jaw: np.ndarray | None = None, *, n_root: int = 2,
                          root_length_mm: float | None = None, order: int = 4,
                          ) -> tuple[np.ndarray, dict[int, str]]:
    """Control points ``(n_root + 3, 3)`` of the midline NURBS (root → tip) and their hooks.

    The curve over the returned points (order ``order``, endpoint on) passes exactly
    through the root points, T3, T2 and T1 (see the module docstring).  ``hooks``
    maps control-point index → role: the last three are ``tongue_dorsum``,
    ``tongue_blade``, ``tongue_tip``; the root points are hooked to ``"jaw"`` when
    a jaw position is given (the builder hooks them to the mandible, which
    rotates about the hinge), otherwise they stay fixed in the head.
    """
    q = midline_points(tip, blade, dorsum, n_root=n_root, root_length_mm=root_length_mm)
    points = interpolation_matrix(len(q), order) @ q
    hooks: dict[int, str] = {n_root: DORSUM, n_root + 1: BLADE, n_root + 2: TIP}
    if jaw is not None:
        if not np.all(np.isfinite(np.asarray(jaw, dtype=float))):
            raise SettingsError("jaw position must be finite")
        hooks.update({i: JAW for i in range(n_root)})
    return points, dict(sorted(hooks.items()))


def hook_weights(hooks: Mapping[int, str], root_dorsum_share: float = 0.5) -> dict[int, dict[str, float]]:
    """Hook strengths per control point: coils follow their coil fully; root points are shared.

    A root point (role ``"jaw"``) follows the mandible with strength
    ``1 − root_dorsum_share`` and the dorsum coil with ``root_dorsum_share``: the
    tongue root moves with the tongue body as well as with the jaw, which keeps
    the root segment from stretching and the Spline IK bones from sliding.
    In Blender: one HOOK modifier per (target, strength), applied in index order.
    """
    share = float(root_dorsum_share)
    if not 0.0 <= share <= 1.0:
        raise SettingsError(f"root_dorsum_share must be in 0..1, got {root_dorsum_share}")
    out: dict[int, dict[str, float]] = {}
    for i, role in sorted(hooks.items()):
        out[i] = {JAW: 1.0 - share, DORSUM: share} if role == JAW else {role: 1.0}
        out[i] = {r: w for r, w in out[i].items() if w > 0}
    return out


def point_displacement(n_points: int, weights: Mapping[int, Mapping[str, float]],
                       displacement: Mapping[str, np.ndarray]) -> np.ndarray:
    """Per-frame displacement ``(F, N, 3)`` of hooked points: Σ strength × role displacement.

    ``displacement[role]`` is ``(F, 3)`` mm relative to the bind frame, or
    ``(F, K, 3)`` with one row per point using that role, in index order (e.g.
    the mandible's rotation evaluated at each root point).  Roles missing from
    ``displacement`` (and unhooked points) do not move.
    """
    n_frames = next((np.shape(d)[0] for d in displacement.values()), 1)
    out = np.zeros((n_frames, int(n_points), 3))
    users: dict[str, list[int]] = {}
    for i in sorted(weights):
        for role in weights[i]:
            users.setdefault(role, []).append(i)
    for role, idx in users.items():
        if role not in displacement:
            continue
        d = np.asarray(displacement[role], dtype=float)
        for k, i in enumerate(idx):
            out[:, i] += weights[i][role] * (d[:, k] if d.ndim == 3 else d)
    return out


def hooked_control_points(control_points: np.ndarray, through_points: np.ndarray,
                          hooks: Mapping[int, str] | Mapping[int, Mapping[str, float]],
                          displacement: Mapping[str, np.ndarray], *, exact: bool = False,
                          order: int = 4) -> np.ndarray:
    """Control points per frame ``(F, N, 3)`` of the single midline curve when the hooks move.

    ``hooks`` as from :func:`tongue_control_points` (strength 1) or
    :func:`hook_weights`.  ``exact=False`` models plain hooks (``P_i + d_i``);
    ``exact=True`` the helper-empty scheme (``M @ (Q + d)``), whose curve passes
    through every moved through point.
    """
    p = np.asarray(control_points, dtype=float)
    q = np.asarray(through_points, dtype=float)
    weights = {i: ({h: 1.0} if isinstance(h, str) else dict(h)) for i, h in hooks.items()}
    moves = point_displacement(len(p), weights, displacement)
    if exact:
        return np.einsum("ij,fjk->fik", interpolation_matrix(len(q), order), q[None] + moves)
    return p[None] + moves


# ----------------------------------------------------------------------------- segmented midline
def midline_tangents(through_points: np.ndarray, order: int = 4) -> np.ndarray:
    """Unit tangents ``(N, 3)`` (root → tip) of the interpolating midline curve at its through points."""
    q = np.asarray(through_points, dtype=float)
    k = clamped_order(len(q), order)
    p = interpolation_matrix(len(q), k) @ q
    g = greville_parameters(len(q), k)
    hi = float(len(q) - k + 1)
    eps = 1e-4 * hi
    d = nurbs_basis(len(q), k, np.clip(g + eps, 0, hi)) @ p - nurbs_basis(len(q), k, np.clip(g - eps, 0, hi)) @ p
    return _unit(d)


def segment_control_points(through_points: np.ndarray, order: int = 4) -> np.ndarray:
    """One cubic curve per pair of neighbouring through points: ``(N − 1, 4, 3)`` control points.

    Segment k runs from ``Q_k`` to ``Q_k+1``; its inner points lie a third of the
    chord along the midline tangents, so the segments join smoothly at the bind
    frame.  A 4-point order-4 endpoint NURBS is exactly this cubic Bézier.  In the
    rig, points 0 and 1 of segment k are hooked to ``Q_k``'s target(s) and points 2
    and 3 to ``Q_k+1``'s, so every coil stays exactly on the curve ends and at a
    bone joint, whatever the other coils do (the tangents keep their bind direction).
    """
    q = np.asarray(through_points, dtype=float)
    t = midline_tangents(q, order)
    third = np.linalg.norm(np.diff(q, axis=0), axis=1)[:, None] / 3.0
    return np.stack([q[:-1], q[:-1] + third * t[:-1], q[1:] - third * t[1:], q[1:]], axis=1)


def segment_bone_counts(through_points: np.ndarray, n_bones: int) -> np.ndarray:
    """Bones per segment ``(N − 1,)`` in proportion to its chord length, each ≥ 1, summing to ``n_bones``."""
    seg = np.linalg.norm(np.diff(np.asarray(through_points, dtype=float), axis=0), axis=1)
    if int(n_bones) < len(seg):
        raise SettingsError(f"need at least one bone per segment: {len(seg)} segments, {n_bones} bones")
    share = (int(n_bones) - len(seg)) * seg / seg.sum()
    counts = 1 + np.floor(share).astype(int)
    rest = int(n_bones) - int(counts.sum())
    counts[np.argsort(-(share - np.floor(share)), kind="stable")[:rest]] += 1
    return counts


def segmented_chain(segments: np.ndarray, counts: np.ndarray, n_samples: int = 200) -> np.ndarray:
    """Joints ``(sum(counts) + 1, 3)``: each segment's curve divided into equal arc-length bones."""
    joints = []
    for k, (seg, n) in enumerate(zip(np.asarray(segments, dtype=float), counts, strict=True)):
        j = chain_along_curve(eval_nurbs(seg, 4, n_samples), int(n))
        joints.append(j if k == len(counts) - 1 else j[:-1])
    return np.vstack(joints)


def move_segments(segments: np.ndarray, through_displacement: np.ndarray) -> np.ndarray:
    """Segment control points per frame ``(F, S, 4, 3)`` given the through points' displacement ``(F, S+1, 3)``."""
    seg = np.asarray(segments, dtype=float)
    d = np.asarray(through_displacement, dtype=float)
    out = np.repeat(seg[None], d.shape[0], axis=0)
    out[:, :, :2] += d[:, :-1, None]
    out[:, :, 2:] += d[:, 1:, None]
    return out


# ----------------------------------------------------------------------------- polylines, chain
def polyline_length(samples: np.ndarray) -> np.ndarray:
    """Cumulative arc length ``(M,)`` along ``samples (M, 3)`` (0 at the first sample)."""
    seg = np.linalg.norm(np.diff(np.asarray(samples, dtype=float), axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def resample_polyline(samples: np.ndarray, fractions: np.ndarray) -> np.ndarray:
    """Points at arc-length ``fractions`` (0 … 1) along a polyline ``(M, 3)``."""
    pts = np.asarray(samples, dtype=float)
    s = polyline_length(pts)
    if s[-1] <= 0:
        raise SettingsError("curve has zero length")
    target = np.clip(np.asarray(fractions, dtype=float), 0.0, 1.0) * s[-1]
    return np.column_stack([np.interp(target, s, pts[:, k]) for k in range(3)])


def chain_along_curve(curve_samples: np.ndarray, n_bones: int) -> np.ndarray:
    """Joints ``(n_bones + 1, 3)`` at equal arc-length steps along the curve, root (first sample) to tip.

    Equal bone lengths make Spline IK (``y_scale_mode='FIT_CURVE'``) keep every joint
    at the same arc-length fraction of the curve in every frame.
    """
    if int(n_bones) < 1:
        raise SettingsError(f"n_bones must be >= 1, got {n_bones}")
    pts = np.asarray(curve_samples, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2:
        raise SettingsError(f"curve_samples must have shape (M >= 2, 3), got {pts.shape}")
    return resample_polyline(pts, np.linspace(0.0, 1.0, int(n_bones) + 1))
