"""Bone envelope weights exactly as Blender computes them, radii that cover a mesh, and a numpy skinning model.

Units are whatever the inputs use (the rig works in mm).  Blender's armature
deform with envelopes blends every bone by its ``distfactor_to_bone`` weight and
divides by the sum of the weights; a vertex whose weights are all zero does not
move at all, hence :func:`envelope_radii_from_mesh` guarantees every vertex a
positive weight.
"""

from __future__ import annotations

import numpy as np

from ...ema_bvh.errors import SettingsError

__all__ = [
    "arc_length_weights",
    "armature_deform",
    "bone_frames",
    "envelope_radii_from_mesh",
    "envelope_weights",
    "segment_distance",
]


def _bones(heads: np.ndarray, tails: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    h = np.asarray(heads, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(tails, dtype=np.float64).reshape(-1, 3)
    if h.shape != t.shape:
        raise SettingsError(f"heads and tails must have the same shape, got {h.shape} and {t.shape}")
    return h, t


def segment_distance(vertices: np.ndarray, heads: np.ndarray, tails: np.ndarray,
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Squared distance ``(V, B)`` from each vertex to each bone and the fraction ``(V, B)`` along it.

    The fraction is ``a / L`` of Blender's projection: < 0 behind the head (distance
    to the head), > 1 beyond the tail (distance to the tail), else perpendicular.
    """
    p = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    h, t = _bones(heads, tails)
    axis = t - h
    length = np.linalg.norm(axis, axis=1)
    unit = axis / np.where(length > 0, length, 1.0)[:, None]
    rel = p[:, None, :] - h[None, :, :]  # (V, B, 3)
    a = np.einsum("vbk,bk->vb", rel, unit)
    d2_head = np.einsum("vbk,vbk->vb", rel, rel)
    rel_t = p[:, None, :] - t[None, :, :]
    d2_tail = np.einsum("vbk,vbk->vb", rel_t, rel_t)
    d2_perp = np.maximum(d2_head - a * a, 0.0)
    d2 = np.where(a < 0, d2_head, np.where(a > length, d2_tail, d2_perp))
    frac = a / np.where(length > 0, length, 1.0)
    return d2, frac


def envelope_weights(vertices: np.ndarray, heads: np.ndarray, tails: np.ndarray,
                     head_radius: np.ndarray, tail_radius: np.ndarray, distance: np.ndarray) -> np.ndarray:
    """Blender's ``distfactor_to_bone`` weights ``(V, B)`` float32 (not normalised across bones).

    Per vertex p and bone (head h, tail t, length L, radii r_h/r_t, envelope distance D):
    a = (p − h)·u; behind the head d = |p − h|, r = r_h; beyond the tail d = |p − t|,
    r = r_t; otherwise d = perpendicular distance, r = r_h + (a/L)(r_t − r_h).
    w = 1 if d < r; 1 − ((d − r)/D)² if r ≤ d < r + D (D > 0); else 0.
    """
    h, t = _bones(heads, tails)
    n_bones = len(h)
    rh = np.broadcast_to(np.asarray(head_radius, dtype=np.float64), (n_bones,))
    rt = np.broadcast_to(np.asarray(tail_radius, dtype=np.float64), (n_bones,))
    dist = np.broadcast_to(np.asarray(distance, dtype=np.float64), (n_bones,))
    d2, frac = segment_distance(vertices, h, t)
    radius = np.where(frac < 0, rh, np.where(frac > 1, rt, rh + frac * (rt - rh)))
    inside = d2 < radius * radius
    d = np.sqrt(d2)
    safe_dist = np.where(dist > 0, dist, 1.0)
    fall = 1.0 - ((d - radius) / safe_dist) ** 2
    in_falloff = (dist > 0) & (d < radius + dist)
    w = np.where(inside, 1.0, np.where(in_falloff, fall, 0.0))
    return w.astype(np.float32)


def envelope_radii_from_mesh(vertices: np.ndarray, heads: np.ndarray, tails: np.ndarray, *,
                             radius_scale: float = 0.5, min_distance: float = 10.0,
                             margin: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-bone ``(head_radius, tail_radius, distance)`` that give every vertex a positive weight.

    A bone's cross-section radius is the median distance to its axis of the
    vertices projecting onto it (its nearest bone's, if none does); a joint's
    radius is ``radius_scale`` × the mean of the two bones meeting there, so that
    connected bones share it (Blender draws a connected bone's head with the
    parent's tail radius).  Each bone's envelope distance is at least
    ``min_distance`` and large enough (plus ``margin``) to reach every vertex for
    which that bone is the closest envelope.  Radii and distances are in the
    units of the inputs (mm in the rig).
    """
    p = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    h, t = _bones(heads, tails)
    if len(p) == 0 or len(h) == 0:
        raise SettingsError("need at least one vertex and one bone")
    d2, frac = segment_distance(p, h, t)
    d = np.sqrt(d2)
    nearest = np.argmin(d, axis=1)
    section = np.empty(len(h))
    for b in range(len(h)):
        on = (frac[:, b] >= 0) & (frac[:, b] <= 1)
        sel = d[on, b] if on.any() else d[nearest == b, b]
        section[b] = float(np.median(sel)) if sel.size else float(np.median(d[:, b]))
    joint = np.empty(len(h) + 1)
    joint[0], joint[-1] = section[0], section[-1]
    joint[1:-1] = 0.5 * (section[:-1] + section[1:])
    joint *= float(radius_scale)
    rh, rt = joint[:-1].copy(), joint[1:].copy()
    radius = np.where(frac < 0, rh, np.where(frac > 1, rt, rh + np.clip(frac, 0, 1) * (rt - rh)))
    excess = d - radius  # > 0: outside the capsule
    best = np.argmin(excess, axis=1)
    need = np.full(len(h), float(min_distance))
    worst = np.zeros(len(h))
    np.maximum.at(worst, best, excess[np.arange(len(p)), best])
    need = np.maximum(need, worst + float(margin))
    return rh, rt, need


def arc_length_weights(vertices: np.ndarray, joints: np.ndarray, *, sigma_bones: float = 0.5,
                       depth_gain: float = 0.5, min_weight: float = 1e-3) -> np.ndarray:
    """Normalised skinning weights ``(V, B)`` float32 that stay local along the chain (for vertex groups).

    Each vertex is projected onto the chain polyline ``joints (B+1, 3)`` (arc
    length s, distance ρ); bone b gets ``exp(−½((s − mid_b)/σ)²)`` with
    ``σ = sigma_bones × mean bone length + depth_gain × ρ``, weights under
    ``min_weight`` dropped, rows normalised.  A surface vertex at a joint is then
    moved almost only by the two bones meeting there, which map that joint
    exactly, while deep vertices blend smoothly over many bones.  Envelope
    weights cannot do both (their capsules must reach the deepest vertex), so
    with them the coil's vertex is averaged over several bones.
    """
    p = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    j = np.asarray(joints, dtype=np.float64)
    h, t = j[:-1], j[1:]
    length = np.linalg.norm(t - h, axis=1)
    if len(length) == 0 or np.any(length <= 0):
        raise SettingsError("joints must form bones of positive length")
    unit = (t - h) / length[:, None]
    a = np.clip(np.einsum("vbk,bk->vb", p[:, None, :] - h[None], unit), 0.0, length)
    closest = h[None] + a[..., None] * unit[None]
    dist = np.linalg.norm(p[:, None, :] - closest, axis=2)
    best = np.argmin(dist, axis=1)
    rows = np.arange(len(p))
    start = np.concatenate([[0.0], np.cumsum(length)])
    s = start[best] + a[rows, best]
    sigma = float(sigma_bones) * float(length.mean()) + float(depth_gain) * dist[rows, best]
    mid = 0.5 * (start[:-1] + start[1:])
    w = np.exp(-0.5 * ((s[:, None] - mid[None]) / sigma[:, None]) ** 2)
    w[w < float(min_weight) * w.max(axis=1, keepdims=True)] = 0.0
    return (w / w.sum(axis=1, keepdims=True)).astype(np.float32)


# ----------------------------------------------------------------------------- numpy skinning model
def bone_frames(joints: np.ndarray, rest_joints: np.ndarray | None = None) -> np.ndarray:
    """4×4 pose matrices ``(F, B, 4, 4)`` of a chain posed from ``rest_joints`` to ``joints (F, B+1, 3)``.

    Each bone turns by the minimal rotation from its rest direction to its posed
    direction, is scaled along its own axis to the posed length (Spline IK,
    ``FIT_CURVE``, no XZ scaling) and moved to the posed head.  Roll is ignored,
    which is exact for a chain bending in one plane.
    """
    jp = np.asarray(joints, dtype=np.float64)
    if jp.ndim == 2:
        jp = jp[None]
    jr = jp[0] if rest_joints is None else np.asarray(rest_joints, dtype=np.float64)
    rest_vec = jr[1:] - jr[:-1]
    rest_len = np.linalg.norm(rest_vec, axis=1)
    u = rest_vec / rest_len[:, None]
    pose_vec = jp[:, 1:] - jp[:, :-1]
    pose_len = np.linalg.norm(pose_vec, axis=2)
    v = pose_vec / pose_len[..., None]
    # minimal rotation u -> v (Rodrigues with k = u × v)
    k = np.cross(u[None], v)
    s = np.linalg.norm(k, axis=2)
    c = np.einsum("bk,fbk->fb", u, v)
    kx = np.zeros((*k.shape, 3))
    kx[..., 0, 1], kx[..., 0, 2], kx[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    kx[..., 1, 0], kx[..., 2, 0], kx[..., 2, 1] = k[..., 2], -k[..., 1], k[..., 0]
    factor = np.where(s > 1e-12, (1 - c) / np.where(s > 1e-12, s * s, 1.0), 0.5)
    rot = np.eye(3) + kx + factor[..., None, None] * (kx @ kx)
    scale = pose_len / rest_len  # along the rest axis u
    stretch = np.eye(3) + (scale[..., None, None] - 1) * np.einsum("bi,bj->bij", u, u)[None]
    lin = rot @ stretch
    out = np.zeros((*lin.shape[:-2], 4, 4))
    out[..., :3, :3] = lin
    out[..., :3, 3] = jp[:, :-1] - np.einsum("fbij,bj->fbi", lin, jr[:-1])
    out[..., 3, 3] = 1.0
    return out


def armature_deform(vertices: np.ndarray, weights: np.ndarray, matrices: np.ndarray) -> np.ndarray:
    """Vertices ``(F, V, 3)`` deformed like Blender's armature modifier: Σ w·(M·p) / Σ w.

    ``weights (V, B)`` (e.g. :func:`envelope_weights`), ``matrices (F, B, 4, 4)``
    from :func:`bone_frames`.  Vertices with total weight ≤ 1e-4 stay at rest.
    """
    p = np.asarray(vertices, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    m = np.asarray(matrices, dtype=np.float64)
    if m.ndim == 3:
        m = m[None]
    total = w.sum(axis=1)
    norm = np.where((total > 1e-4)[:, None], w / np.where(total > 1e-4, total, 1.0)[:, None], 0.0)
    out = np.empty((m.shape[0], len(p), 3))
    step = max(1, int(4e6 // max(1, len(p) * m.shape[1])))  # bound the (chunk, V, 3, 4) temporary
    for f0 in range(0, m.shape[0], step):
        blended = np.einsum("vb,fbij->fvij", norm, m[f0 : f0 + step, :, :3, :])
        out[f0 : f0 + step] = np.einsum("fvij,vj->fvi", blended[..., :3], p) + blended[..., 3]
    out[:, total <= 1e-4] = p[total <= 1e-4]
    return out
