"""Head correction and occlusal-plane alignment: rigid transforms applied to a Recording.

Pure numpy (no scipy): every frame's transform comes from one batched SVD.
Positions AND coil axes are transformed (docs/formats.md, *Coil axes and head correction*); every function returns
a new Recording and appends what it did to ``meta["processing"]`` (a list of dicts).
"""

from __future__ import annotations

import copy
import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .errors import SettingsError
from .recording import Recording

__all__ = ["align_occlusal", "apply_transform", "head_correct", "occlusal_frame", "rigid_fit"]

#: ``meta["extra"]`` channels derived from the coil axis; stale once axes change, so dropped.
ANGLE_EXTRAS = ("phi", "theta")
#: Second/first singular value of the centred reference configuration below this = collinear.
COLLINEAR_TOL = 0.01

#: At most about this many frames enter the default target's medians.
_MEDIAN_FRAMES = 20000

PointSpec = str | Sequence[float] | np.ndarray


def log_step(meta: dict[str, Any], step: dict[str, Any], *, axes_changed: bool = False) -> dict[str, Any]:
    """Append ``step`` to ``meta["processing"]`` (a copy of ``meta`` is expected); drop stale angle extras."""
    if axes_changed and "extra" in meta:
        dropped = [k for k in ANGLE_EXTRAS if k in meta["extra"]]
        for k in dropped:
            del meta["extra"][k]
        if dropped:
            step["dropped_extra"] = dropped
    meta["processing"] = [*meta.get("processing", []), step]
    return meta


def rigid_fit(src: np.ndarray, dst: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame proper rigid transform (Kabsch, no scale, det = +1) taking ``src`` onto ``dst``.

    ``src`` (F, K, d) and ``dst`` (K, d) or (F, K, d) points, ``weights`` (F, K) ≥ 0
    (0 = ignore; NaN in ignored points is fine).  Returns ``R`` (F, d, d) and ``t``
    (F, d) with ``dst ≈ R @ src + t``; frames without weight get the identity.
    """
    w = np.asarray(weights, dtype=np.float64)
    src = np.where(w[..., None] > 0, src, 0.0)
    dst = np.where(w[..., None] > 0, np.broadcast_to(dst, src.shape), 0.0)
    wsum = w.sum(axis=1)
    norm = np.where(wsum > 0, wsum, 1.0)[:, None]
    cs = np.einsum("fk,fkd->fd", w, src) / norm
    cd = np.einsum("fk,fkd->fd", w, dst) / norm
    a, b = src - cs[:, None], dst - cd[:, None]
    h = (w[..., None] * a).transpose(0, 2, 1) @ b
    u, _, vt = np.linalg.svd(h)
    v = vt.transpose(0, 2, 1)
    fix = np.ones((len(w), h.shape[1]))
    fix[:, -1] = np.sign(np.linalg.det(v @ u.transpose(0, 2, 1)))
    fix[fix == 0] = 1.0
    rot = (v * fix[:, None, :]) @ u.transpose(0, 2, 1)
    rot[wsum <= 0] = np.eye(h.shape[1])
    return rot, cd - (rot @ cs[..., None])[..., 0]


def _spread(points: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Singular values (F, d), largest first, of each frame's weighted, centred point set."""
    w = weights[..., None]
    pts = np.where(w > 0, points, 0.0)
    c = (w * pts).sum(axis=1) / np.maximum(w.sum(axis=1), 1e-300)
    a = pts - c[:, None]
    eig = np.linalg.eigvalsh((w * a).transpose(0, 2, 1) @ a)  # ascending
    return np.sqrt(np.clip(eig[:, ::-1], 0.0, None))


def _check_config(config: np.ndarray, names: list[str]) -> None:
    """ValueError when the reference configuration (K, d) cannot fix a rotation."""
    spread = _spread(config[None], np.ones((1, len(names))))[0]
    if not spread[0] > 1e-6:
        raise SettingsError(f"reference coils {names} coincide in the target configuration")
    if config.shape[1] == 3 and spread[1] < COLLINEAR_TOL * spread[0]:
        raise SettingsError(f"reference coils {names} are collinear: a rotation about their line is undetermined")


def _intrinsic_basis(config: np.ndarray) -> np.ndarray:
    """Orthonormal rows built from the points themselves (rotation-equivariant): ref 0 → ref 1, then the farthest."""
    e1 = config[1] - config[0]
    e1 = e1 / np.linalg.norm(e1)
    if config.shape[1] == 2:
        return np.array([e1, [-e1[1], e1[0]]])
    rel = config - config[0]
    perp = rel - np.outer(rel @ e1, e1)
    e2 = perp[np.argmax(np.linalg.norm(perp, axis=1))]
    e2 = e2 / np.linalg.norm(e2)
    return np.array([e1, e2, np.cross(e1, e2)])


def _median_target(pts: np.ndarray, ok: np.ndarray, names: list[str]) -> tuple[np.ndarray, int]:
    """Typical reference configuration: pose of the most typical frame, shape = per-coil medians.

    Frames with all references valid (at most ~20,000, evenly spread) are used.  The
    pose frame f0 is the one whose inter-reference distances are nearest the median
    distances (a rigid-motion invariant choice).  All frames are aligned to f0, and
    per-coil medians are taken in a frame built from f0's references, so the target
    moves exactly with the head: head_correct(M·rec) = M_f0 · head_correct(rec).
    """
    full = np.flatnonzero(ok.all(axis=1))
    if len(full) == 0:
        raise SettingsError(f"no frame where all reference coils {names} are valid; pass target=")
    full = full[:: max(1, len(full) // _MEDIAN_FRAMES)]  # evenly spread subset: enough for a median
    diff = pts[full][:, :, None] - pts[full][:, None, :]
    dist = np.linalg.norm(diff, axis=-1)
    f0 = int(full[np.argmin(np.abs(dist - np.median(dist, axis=0)).sum(axis=(1, 2)))])
    _check_config(pts[f0], names)
    rot, t = rigid_fit(pts[full], pts[f0], np.ones((len(full), len(names))))
    aligned = pts[full] @ rot.transpose(0, 2, 1) + t[:, None]
    basis = _intrinsic_basis(pts[f0])
    local = (aligned - pts[f0, 0]) @ basis.T
    return np.median(local, axis=0) @ basis + pts[f0, 0], f0


def _reference_target(rec: Recording, names: list[str], plane: slice,
                      target: Mapping[str, Any] | int | None, pts: np.ndarray, ok: np.ndarray):
    if target is None:
        config, f0 = _median_target(pts, ok, names)
        return config, f"median configuration, pose of frame {f0}"
    if isinstance(target, (int, np.integer)):
        f = int(target)
        if not -rec.n_frames <= f < rec.n_frames:
            raise SettingsError(f"target frame {f} outside 0..{rec.n_frames - 1}")
        if not ok[f].all():
            bad = [n for n, good in zip(names, ok[f], strict=True) if not good]
            raise SettingsError(f"reference coils {bad} are not valid in target frame {f}")
        return pts[f].copy(), f"frame {f % rec.n_frames}"
    missing = [n for n in names if n not in target]
    if missing:
        raise SettingsError(f"target has no position for reference coils {missing}")
    config = np.array([np.asarray(target[n], dtype=np.float64).reshape(-1) for n in names])
    if config.shape[1] == 3:
        config = config[:, plane]
    if config.shape[1] != pts.shape[2] or not np.isfinite(config).all():
        raise SettingsError(f"target positions must be finite (3,) mm vectors, got shape {config.shape}")
    return config, "given"


def head_correct(rec: Recording, reference: Sequence[str] | str,
                 target: Mapping[str, Any] | int | None = None) -> Recording:
    """Remove head motion: per frame, the rigid transform taking the reference coils onto ``target``.

    3-D data need ≥ 3 non-collinear references; 2-D (midsagittal) data are
    corrected in the (y, z) plane from ≥ 2.  Frames with fewer valid references
    (or a degenerate set) become invalid for every coil, positions NaN.  ``target``:
    None (typical configuration, see :func:`_median_target`), a frame index, or a
    dict coil → (3,) mm.  Coil axes are rotated with the head.
    """
    names = [s.strip() for s in reference.split(",")] if isinstance(reference, str) else list(reference)
    unknown = [n for n in names if n not in rec.coils]
    if unknown:
        raise SettingsError(f"unknown reference coils {unknown}; coils are {list(rec.coils)}")
    if len(set(names)) != len(names):
        raise SettingsError(f"reference coils repeated: {names}")
    planar = rec.dimensions == 2
    need = 2 if planar else 3
    if len(names) < need:
        raise SettingsError(f"{rec.dimensions}-D head correction needs at least {need} reference coils, got {names}")
    plane = slice(1, 3) if planar else slice(0, 3)
    idx = [rec.index(n) for n in names]
    pts = rec.positions[:, idx, plane]
    ok = rec.valid[:, idx]
    config, source = _reference_target(rec, names, plane, target, pts, ok)

    _check_config(config, names)

    rot_p, t_p = rigid_fit(pts, config, ok.astype(float))
    sv = _spread(pts, ok.astype(float))
    good = (ok.sum(axis=1) >= need) & (sv[:, 0] > 1e-6)
    if not planar:
        good &= sv[:, 1] >= COLLINEAR_TOL * sv[:, 0]
    fitted = pts @ rot_p.transpose(0, 2, 1) + t_p[:, None]
    resid = np.sqrt(np.nansum(np.where(ok[..., None], (fitted - config) ** 2, 0.0), axis=(1, 2))
                    / np.maximum(ok.sum(axis=1), 1))

    rot = np.broadcast_to(np.eye(3), (rec.n_frames, 3, 3)).copy()
    trans = np.zeros((rec.n_frames, 3))
    rot[:, plane, plane] = rot_p
    trans[:, plane] = t_p
    positions = rec.positions @ rot.transpose(0, 2, 1) + trans[:, None]
    orientations = None
    if rec.orientations is not None:
        orientations = rec.orientations @ rot.transpose(0, 2, 1)
        orientations[~good] = np.nan
    positions[~good] = np.nan
    valid = rec.valid & good[:, None]

    target_3d = np.zeros((len(names), 3))
    target_3d[:, plane] = config
    step = {"step": "head_correct", "reference": names, "target": source,
            "target_mm": {n: [round(float(v), 6) for v in p] for n, p in zip(names, target_3d, strict=True)},
            "planar": planar, "invalid_frames": int((~good).sum()),
            "residual_rms_mm": {"median": float(np.median(resid[good])) if good.any() else None,
                                "max": float(resid[good].max()) if good.any() else None}}
    meta = log_step(copy.deepcopy(rec.meta), step, axes_changed=rec.orientations is not None)
    return rec.replace(positions=positions, orientations=orientations, valid=valid, meta=meta)


def apply_transform(rec: Recording, matrix4: np.ndarray | Sequence[Sequence[float]],
                    *, step: str = "apply_transform") -> Recording:
    """Apply one fixed rigid 4×4 transform (proper rotation + translation, mm) to positions and axes."""
    m = np.asarray(matrix4, dtype=np.float64)
    if m.shape != (4, 4) or not np.isfinite(m).all():
        raise SettingsError(f"transform must be a finite 4x4 matrix, got shape {m.shape}")
    rot, trans = m[:3, :3], m[:3, 3]
    if not np.allclose(m[3], (0, 0, 0, 1)) or not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) \
            or np.linalg.det(rot) < 0:
        raise SettingsError("transform must be rigid: orthonormal rotation with det +1, last row (0, 0, 0, 1)")
    if rec.dimensions == 2 and not (np.allclose(rot[0], (1, 0, 0)) and abs(trans[0]) < 1e-9):
        raise SettingsError("a midsagittal (2-D) recording only takes transforms that keep x (rotation about x)")
    positions = rec.positions @ rot.T + trans
    orientations = None if rec.orientations is None else rec.orientations @ rot.T
    meta = log_step(copy.deepcopy(rec.meta), {"step": step, "matrix": m.tolist()},
                    axes_changed=rec.orientations is not None)
    return rec.replace(positions=positions, orientations=orientations, meta=meta)


def occlusal_frame(front: np.ndarray, left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """4×4 transform into occlusal axes: front point at the origin, plane z = 0, +y back, +x left.

    Back (+y) points from ``front`` to the midpoint of ``left`` and ``right``; up is
    z ∝ (left − right) × back, and x = y × z then points to the left within the plane.
    """
    f, l, r = (np.asarray(p, dtype=np.float64).reshape(3) for p in (front, left, right))
    back = 0.5 * (l + r) - f
    up = np.cross(l - r, back)
    if np.linalg.norm(back) < 1e-6 or np.linalg.norm(up) < 1e-6 * np.linalg.norm(back) * np.linalg.norm(l - r) \
            or np.linalg.norm(l - r) < 1e-6:
        raise SettingsError("occlusal points are collinear or coincide: the plane is undefined")
    y = back / np.linalg.norm(back)
    z = up / np.linalg.norm(up)
    rot = np.array([np.cross(y, z), y, z])
    m = np.eye(4)
    m[:3, :3] = rot
    m[:3, 3] = -rot @ f
    return m


def _point(spec: PointSpec, source: Recording, what: str) -> np.ndarray:
    if isinstance(spec, str):
        if spec not in source.coils:
            raise SettingsError(f"{what}: unknown coil {spec!r}; coils are {list(source.coils)}")
        col = source.index(spec)
        ok = source.valid[:, col]
        if not ok.any():
            raise SettingsError(f"{what}: coil {spec!r} has no valid sample")
        return np.median(source.positions[ok, col], axis=0)
    p = np.asarray(spec, dtype=np.float64).reshape(-1)
    if p.shape != (3,) or not np.isfinite(p).all():
        raise SettingsError(f"{what}: expected a coil name or a finite (3,) position in mm, got {spec!r}")
    return p


def align_occlusal(rec: Recording, points: Sequence[PointSpec] | str | None = None, *,
                   biteplate: Recording | None = None) -> Recording:
    """Rotate/translate into occlusal-plane axes (:func:`occlusal_frame`) from (front, left, right).

    Each point is a coil name (median of its valid positions, taken from
    ``biteplate`` when given, else from ``rec``) or an explicit (3,) position in mm.
    With ``biteplate`` and no ``points``, its three coils are used in order.  The
    4×4 matrix is stored in ``meta["processing"]`` for reuse via :func:`apply_transform`.
    """
    if rec.dimensions == 2:
        raise SettingsError("occlusal-plane alignment needs 3-D data; this recording is midsagittal (2-D)")
    if isinstance(points, str):
        points = [s.strip() for s in points.split(",")]
    if points is None:
        if biteplate is None or biteplate.n_coils != 3:
            raise SettingsError("give points=(front, left, right), or a biteplate recording with exactly 3 coils")
        points = list(biteplate.coils)
    if len(points) != 3:
        raise SettingsError(f"occlusal alignment takes 3 points (front, left, right), got {len(points)}")
    source = biteplate if biteplate is not None else rec
    f, l, r = (_point(p, source, w) for p, w in zip(points, ("front", "left", "right"), strict=True))
    m = occlusal_frame(f, l, r)
    if m[2, 2] < 0:
        warnings.warn("occlusal alignment turns the data upside down: are left and right swapped?", stacklevel=2)
    out = apply_transform(rec, m, step="align_occlusal")
    out.meta["processing"][-1]["points"] = [p if isinstance(p, str) else "given" for p in points]
    out.meta["processing"][-1]["from_biteplate"] = biteplate is not None
    return out
