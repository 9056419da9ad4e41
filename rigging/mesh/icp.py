"""Registration core: trimmed, point-to-plane ICP (rigid or uniform scale) with a global start.

``register_mesh`` aligns a source (mesh, points) onto a target (mesh, points or
a contour polyline).  Correspondences always go from points to a surface: when
only the source is a mesh (e.g. a maxilla onto an EMA palate contour) the
target points are registered to the source surface and the result inverted.
Each iteration keeps the best ``1 − trim`` fraction of the closest-point
pairs, also dropping pairs farther than ``reject`` × their median distance,
and solves a linearised point-to-plane step (Umeyama point-to-point when the
target has no normals).  Without landmarks the start is a coarse global
search: identity and the 24 PCA frame matchings (sign and axis-order
ambiguities) about the centroids, plus — when the source is the smaller set —
three source points pinned onto random target samples; all poses are scored by
a truncated distance, the best ~100 get 3 ICP steps and the best 8 get 15.
``planar=True`` restricts the motion to the midsagittal plane (rotation about
x, translation in y and z) and searches rotations every 15°.  Mesh targets
become dense surface samples in a scipy KD-tree (imported lazily).  Scale is
fitted after a rigid pass (a free scale far from the optimum can collapse the
source onto a patch), at most 5 % per step.  Units mm.
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import Any

import numpy as np

from ...ema_bvh.errors import SettingsError
from .pointsets import apply_matrix, as_geometry, densify_polyline, rotation_matrix, sample_surface, umeyama

#: Distances above this count as outliers when comparing start poses (mm).
SCORE_CUTOFF_MM = 2.0

__all__ = ["Registration", "apply_matrix", "register_mesh"]


@dataclasses.dataclass(frozen=True)
class Registration:
    """Result of a registration: ``matrix`` (4, 4) maps source mm → target mm (``x_t = M @ [x_s, 1]``).

    ``rms_mm`` is the RMS distance of the kept pairs to the surface (or points)
    they were matched to, ``scale`` the uniform scale (1 for rigid), and
    ``inlier_fraction`` the share of points kept by trimming in the last step.
    """

    matrix: np.ndarray
    rms_mm: float
    scale: float
    iterations: int
    inlier_fraction: float

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map source points (N, 3) into the target frame."""
        return apply_matrix(self.matrix, points)

    @property
    def rotation_deg(self) -> float:
        """Angle of the rotation part (degrees)."""
        r = self.matrix[:3, :3] / self.scale
        return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1.0, 1.0))))

    def inverse(self) -> Registration:
        return dataclasses.replace(self, matrix=np.linalg.inv(self.matrix), scale=1.0 / self.scale)


class _Target:
    """Closest-point oracle: KD-tree on points (dense surface samples with normals, or plain points)."""

    def __init__(self, points: np.ndarray, normals: np.ndarray | None):
        from scipy.spatial import cKDTree

        self.points, self.normals = points, normals
        self.tree = cKDTree(points)
        nn = self.tree.query(points[:: max(1, len(points) // 2000)], k=2)[0][:, 1]
        self.spacing = float(np.median(nn)) if len(nn) else 1.0

    def query(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.tree.query(p)

    def score(self, p: np.ndarray) -> float:
        """Robust pose score (mm²): mean squared distance, truncated at SCORE_CUTOFF_MM (outliers constant).

        The bounded query prunes the KD-tree search, so far poses are cheap.
        """
        d = self.tree.query(p, distance_upper_bound=SCORE_CUTOFF_MM)[0]
        return float(np.mean(np.minimum(d, SCORE_CUTOFF_MM) ** 2))


def _keep(d: np.ndarray, trim: float, reject: float | None, floor: float) -> np.ndarray:
    """Indices of the kept pairs: the best (1 − trim) share, then those within reject × median."""
    n = len(d)
    k = max(3, int(np.ceil((1.0 - trim) * n)))
    idx = np.argpartition(d, k - 1)[:k] if k < n else np.arange(n)
    if reject is not None:
        cut = max(reject * float(np.median(d[idx])), floor)
        idx = idx[d[idx] <= cut]
        if len(idx) < 3:
            idx = np.argsort(d)[:3]
    return idx


def _step(p: np.ndarray, q: np.ndarray, n: np.ndarray | None, w: np.ndarray, scale: bool,
          planar: bool) -> np.ndarray:
    """Incremental 4×4 transform moving points ``p`` towards ``q`` (point-to-plane along ``n``), weights ``w``."""
    c = (w[:, None] * p).sum(axis=0) / w.sum()
    pc = p - c
    if n is None:
        dims = slice(1, 3) if planar else slice(0, 3)
        r, s, t = umeyama(pc[:, dims], (q - c)[:, dims], scale, w)
        m = s * np.eye(3)
        m[dims, dims] = s * r
        t = np.array([0.0, *t]) if planar else t
    else:
        cross = np.cross(pc, n)
        cols = [cross[:, :1], n[:, 1:]] if planar else [cross, n]
        if scale:
            cols.append(np.einsum("ij,ij->i", pc, n)[:, None])
        a = np.hstack(cols)
        b = np.einsum("ij,ij->i", q - p, n)
        ata = (a * w[:, None]).T @ a
        ata += np.eye(len(ata)) * (1e-9 * np.trace(ata) / len(ata) + 1e-12)
        x = np.linalg.solve(ata, (a * w[:, None]).T @ b)
        if planar:
            omega, t = np.array([x[0], 0.0, 0.0]), np.array([0.0, x[1], x[2]])
        else:
            omega, t = x[:3], x[3:6]
        s = float(np.exp(np.clip(x[-1], -0.05, 0.05))) if scale else 1.0  # at most 5 % per step
        m = s * rotation_matrix(omega)
    out = np.eye(4)
    out[:3, :3] = m
    out[:3, 3] = c - m @ c + t
    return out


def _residuals(p: np.ndarray, tgt: _Target, idx: np.ndarray, d: np.ndarray) -> np.ndarray:
    if tgt.normals is None:
        return d
    return np.abs(np.einsum("ij,ij->i", p - tgt.points[idx], tgt.normals[idx]))


def _icp(src: np.ndarray, tgt: _Target, t0: np.ndarray, *, scale: bool, planar: bool, trim: float,
         reject: float | None, max_iter: int, anchors: tuple[np.ndarray, np.ndarray, float] | None = None,
         tol_mm: float = 1e-5) -> tuple[np.ndarray, float, int, float]:
    """Trimmed ICP from ``t0``; returns (matrix, rms of kept residuals, iterations, inlier fraction).

    ``anchors`` = (source points, target points, share): landmark pairs held as
    point-to-point terms carrying ``share`` of the total weight.
    """
    t = t0.copy()
    floor = 2.0 * tgt.spacing
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007 - the count is returned
        p = apply_matrix(t, src)
        d, idx = tgt.query(p)
        keep = _keep(d, trim, reject, floor)
        pk, qk = p[keep], tgt.points[idx[keep]]
        nk = None if tgt.normals is None else tgt.normals[idx[keep]]
        wk = np.ones(len(keep))
        if anchors is not None and anchors[2] > 0:
            ls, lt, share = anchors
            la = apply_matrix(t, ls)
            w_l = share / (1 - share) * len(keep) / len(ls)
            if nk is None:
                pk, qk, wk = np.vstack([pk, la]), np.vstack([qk, lt]), np.concatenate([wk, np.full(len(la), w_l)])
            else:
                pk = np.vstack([pk, np.repeat(la, 3, axis=0)])
                qk = np.vstack([qk, np.repeat(lt, 3, axis=0)])
                nk = np.vstack([nk, np.tile(np.eye(3), (len(la), 1))])
                wk = np.concatenate([wk, np.full(3 * len(la), w_l)])
        dt = _step(pk, qk, nk, wk, scale, planar)
        t = dt @ t
        moved = apply_matrix(dt, p[keep]) - p[keep]
        if np.sqrt(np.mean(np.sum(moved**2, axis=1))) < tol_mm:
            break
    p = apply_matrix(t, src)
    d, idx = tgt.query(p)
    keep = _keep(d, trim, reject, floor)
    r = _residuals(p[keep], tgt, idx[keep], d[keep])
    return t, float(np.sqrt(np.mean(r**2))), it, len(keep) / len(src)


def _cube_rotations() -> list[np.ndarray]:
    """The 24 proper rotations mapping coordinate axes onto (signed) coordinate axes."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            m = np.zeros((3, 3))
            m[range(3), perm] = signs
            if np.linalg.det(m) > 0:
                out.append(m)
    return out


def _pca_frame(p: np.ndarray) -> np.ndarray:
    _, vecs = np.linalg.eigh(np.cov((p - p.mean(axis=0)).T))
    vecs = vecs[:, ::-1]
    if np.linalg.det(vecs) < 0:
        vecs[:, 2] *= -1
    return vecs


def _start_poses(src: np.ndarray, tgt: _Target, *, planar: bool, scale: bool, x_offset: float,
                 landmarks: tuple[np.ndarray, np.ndarray] | None, rng: np.random.Generator,
                 ) -> tuple[list[np.ndarray], int]:
    """Candidate initial source→target matrices for the global search."""
    cs = src.mean(axis=0)
    if landmarks is not None:
        ls, lt = landmarks
        if len(ls) >= 3 and not planar:
            r, s, t = umeyama(ls, lt, scale)
            m = np.eye(4)
            m[:3, :3], m[:3, 3] = s * r, t
            return [m], 1
        anchors_src, anchors_tgt = [ls.mean(axis=0)], [lt.mean(axis=0)]
    else:
        anchors_src, anchors_tgt = [cs], [tgt.points.mean(axis=0)]
        span_s, span_t = np.ptp(src, axis=0).max(), np.ptp(tgt.points, axis=0).max()
        if span_s < 0.8 * span_t or planar:  # partial source: pin source points onto target samples too
            pts = tgt.points
            if planar:
                pts = pts[np.abs(pts[:, 0] - (cs[0] + x_offset)) < max(3.0, 2 * tgt.spacing)]
            pick = rng.choice(len(pts), size=min(len(pts), 40 if planar else 16), replace=False)
            # source points at the 25/50/75 % quantiles of the main axis (one of them is an inlier)
            axis = _pca_frame(src)[:, 0]
            along = (src - cs) @ axis
            pins = [src[int(np.argmin(np.abs(along - np.quantile(along, q))))] for q in (0.25, 0.5, 0.75)]
            for pin in pins:
                anchors_src += [pin] * len(pick)
                anchors_tgt += [pts[i] for i in pick]
    if planar:
        rots = [rotation_matrix(np.array([a, 0.0, 0.0])) for a in np.radians(np.arange(-180, 180, 15))]
    else:
        rots = [np.eye(3)]
        if landmarks is None:
            fs, ft = _pca_frame(src), _pca_frame(tgt.points)
            rots += [ft @ g @ fs.T for g in _cube_rotations()]
        else:
            rots += [rotation_matrix(np.radians(30) * ax) for ax in np.vstack([np.eye(3), -np.eye(3)])]
    s0 = 1.0
    if scale and landmarks is None and len(anchors_tgt) == 1:  # similar extents: match RMS radii
        s0 = float(np.sqrt(np.mean(np.sum((tgt.points - tgt.points.mean(axis=0)) ** 2, axis=1))
                           / np.mean(np.sum((src - cs) ** 2, axis=1))))
    poses = []
    for a_s, a_t in zip(anchors_src, anchors_tgt, strict=True):
        for r in rots:
            m = np.eye(4)
            m[:3, :3] = s0 * r
            m[:3, 3] = a_t - s0 * r @ a_s
            if planar and landmarks is None:
                m[0, 3] = x_offset
            poses.append(m)
    return poses, len(rots)


def _global(src: np.ndarray, tgt: _Target, poses: list[np.ndarray], *, scale: bool, planar: bool,
            trim: float, reject: float | None, rng: np.random.Generator, n_rotations: int,
            anchors: tuple[np.ndarray, np.ndarray, float] | None) -> np.ndarray:
    """Score every pose; 3 ICP steps for the best 96 and the best per start rotation; 15 for the top 8.

    Runs on 200 source points against at most 4000 target points (far KD-tree
    queries are slow); the winner has the lowest truncated-distance score.
    """
    sub = src[rng.choice(len(src), size=min(len(src), 200), replace=False)]
    if len(tgt.points) > 4000:
        pick = rng.choice(len(tgt.points), size=4000, replace=False)
        tgt = _Target(tgt.points[pick], None if tgt.normals is None else tgt.normals[pick])
    screen = sub[: min(len(sub), 64)]
    stack = np.asarray(poses)
    moved = np.einsum("pij,nj->pni", stack[:, :3, :3], screen) + stack[:, None, :3, 3]
    d = tgt.tree.query(moved.reshape(-1, 3), distance_upper_bound=SCORE_CUTOFF_MM)[0]
    scores = np.mean(np.minimum(d, SCORE_CUTOFF_MM).reshape(len(poses), -1) ** 2, axis=1)
    per_rot = scores.reshape(-1, n_rotations)  # poses are anchor-major, rotation-minor
    chosen = set(np.argsort(scores)[:96].tolist())
    chosen |= {int(a) * n_rotations + r for r, a in enumerate(np.argmin(per_rot, axis=0))}
    stage: list[tuple[float, np.ndarray]] = []
    for max_iter in (3, 15):  # quick look at many, then a longer look at the best few
        starts = [poses[i] for i in sorted(chosen)] if not stage else [m for _, m in stage[:8]]
        stage = []
        for m0 in starts:
            m, _, _, _ = _icp(sub, tgt, m0, scale=scale, planar=planar, trim=trim, reject=reject,
                              max_iter=max_iter, anchors=anchors)
            stage.append((tgt.score(apply_matrix(m, sub)), m))
        stage.sort(key=lambda item: item[0])
    return stage[0][1]


def register_mesh(source: Any, target: Any, *, scale: bool = False,
                  landmarks: tuple[np.ndarray, np.ndarray] | np.ndarray | None = None,
                  trim: float = 0.1, max_iter: int = 100, init: str | np.ndarray = "auto",
                  planar: bool = False, reject: float | None = 4.0, sample_mm: float = 0.5,
                  source_polyline: bool = False, target_polyline: bool = False,
                  landmark_weight: float = 0.2, seed: int = 0) -> Registration:
    """Align ``source`` onto ``target``: a :class:`Registration` whose matrix maps source → target mm.

    ``source``/``target``: a trimesh, ``(vertices, faces)`` or points (N, 3);
    ``*_polyline=True`` marks ordered points as a curve (densified to
    ``sample_mm`` when it is the side matched against).  ``landmarks``:
    ``(source_points (K, 3), target_points (K, 3))``; K ≥ 3 gives the start
    directly, fewer fix the start translation; during ICP they stay tied
    together with ``landmark_weight`` of the total weight (0 = start only).  ``init``: "auto" (landmarks or
    global search), "identity", or a 4×4 start matrix.  ``trim``: share of
    the worst pairs dropped each step; ``reject``: also drop pairs beyond
    this many median distances (None = off).  ``planar``: rotation about x
    and translation in y, z only (x offset from the start).
    """
    if not 0.0 <= trim < 0.9:
        raise SettingsError(f"trim must be in [0, 0.9), got {trim!r}")
    src_pts, src_faces = as_geometry(source, "source")
    tgt_pts, tgt_faces = as_geometry(target, "target")
    lm = None
    if landmarks is not None:
        ls, lt = (np.asarray(a, dtype=float).reshape(-1, 3) for a in landmarks)
        if len(ls) != len(lt) or len(ls) == 0:
            raise SettingsError("landmarks must be two equal-length lists of 3-D points (source, target)")
        lm = (ls, lt)
    start = None if isinstance(init, str) else np.asarray(init, dtype=float)
    if isinstance(init, str) and init not in ("auto", "identity"):
        raise SettingsError(f"init must be 'auto', 'identity' or a 4x4 matrix, got {init!r}")
    if start is not None and start.shape != (4, 4):
        raise SettingsError(f"init matrix must be 4x4, got {start.shape}")
    if tgt_faces is None and src_faces is not None:  # points → surface, then invert
        inv = register_mesh(target, source, scale=scale, trim=trim, max_iter=max_iter,
                            landmarks=None if lm is None else (lm[1], lm[0]),
                            init=init if start is None else np.linalg.inv(start), planar=planar, reject=reject,
                            sample_mm=sample_mm, source_polyline=target_polyline,
                            target_polyline=source_polyline, landmark_weight=landmark_weight, seed=seed)
        return inv.inverse()
    rng = np.random.default_rng(seed)
    if tgt_faces is not None:
        pts, normals = sample_surface(tgt_pts, tgt_faces, sample_mm, rng)
        tgt = _Target(pts, normals)
    else:
        tgt = _Target(densify_polyline(tgt_pts, sample_mm) if target_polyline else tgt_pts, None)
    src = src_pts
    if len(src) > 20000:
        src = src[rng.choice(len(src), 20000, replace=False)]
    if not 0.0 <= landmark_weight < 1.0:
        raise SettingsError(f"landmark_weight must be in [0, 1), got {landmark_weight!r}")
    anchors = None if lm is None or landmark_weight == 0 else (lm[0], lm[1], float(landmark_weight))
    if start is None and init == "identity":
        start = np.eye(4)
    if start is None:
        x_off = 0.0 if lm is None else float(lm[1][:, 0].mean() - lm[0][:, 0].mean())
        poses, n_rot = _start_poses(src, tgt, planar=planar, scale=scale, x_offset=x_off, landmarks=lm,
                                    rng=rng)
        start = poses[0] if len(poses) == 1 else _global(src, tgt, poses, scale=False, planar=planar,
                                                         trim=trim, reject=reject, rng=rng, n_rotations=n_rot,
                                                         anchors=anchors)
    # rigid first: a free scale far from the optimum can shrink the source onto a patch of the target
    m, rms, its, inl = _icp(src, tgt, start, scale=False, planar=planar, trim=trim, reject=reject,
                            max_iter=max_iter, anchors=anchors)
    if scale:
        m, rms, its2, inl = _icp(src, tgt, m, scale=True, planar=planar, trim=trim, reject=reject,
                                 max_iter=max_iter, anchors=anchors)
        its += its2
    s = float(np.cbrt(np.linalg.det(m[:3, :3])))
    return Registration(m, rms, s, its, inl)
