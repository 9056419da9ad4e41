"""How deep points lie inside a triangle mesh (the maxilla), in numpy (no bpy).

:class:`MeshDistance` finds, for each query point, the exact closest point on
the mesh and tells the side by the angle-weighted pseudo-normal of the closest
feature (face, edge or vertex; Bærentzen & Aanæs 2005), which gives the right
sign for any closed, consistently wound mesh.  A point is *inside* when it lies
behind that pseudo-normal; its penetration depth is then its distance to the
surface (mm), else 0.

Open surfaces (the ArtiSynth maxilla is cut open at the top of the skull):
"inside" means on the wrong side of the surface, judged at the nearest point as
above, except that a point whose nearest point lies on a boundary edge or vertex
is outside (it is beyond the cut, not behind the surface).  A mesh made of
several overlapping closed parts (the procedural arch + palate) is handled part
by part (connected components); a point's depth is the largest over the parts.
Points farther than ``max_distance_mm`` from a part are taken to be outside it,
so deeper penetrations go unseen; a point that has passed right through a thin
shell (out of its other side) is outside as well.

Search: the surface is sampled so that every surface point is within
``resolution_mm`` of a sample; the nearest sample at distance ``d`` bounds the
true distance to ``[d − h, d]``, and every triangle closer than ``d`` has a
sample within ``d + h``: the k nearest samples are looked up, k growing until
they cover that ball, and their triangles tested exactly, so the result is
exact.  Cost grows with the distance (use ``max_distance_mm``, and
:class:`PenetrationTracker` for moving points).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import numpy as np

from ...ema_bvh.errors import SettingsError

__all__ = ["MeshDistance", "Nearest", "PenetrationTracker", "closest_points_on_triangles", "face_components", "feature_of", "penetration_summary"]

#: ``nearest(part_index, points (N, 3)) -> (closest (N, 3), triangle (N,) or -1)``: an outside nearest search.
Nearest = Callable[[int, np.ndarray], tuple[np.ndarray, np.ndarray]]
FACE, EDGE_AB, EDGE_BC, EDGE_CA, VERT_A, VERT_B, VERT_C = range(7)
_K = 16  # samples looked up per point at first (then 4x more where that cannot be exact)
_PAIR_CHUNK = 400_000  # point-triangle pairs evaluated at once (bounded temporaries)


def closest_points_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray,
                                ) -> tuple[np.ndarray, np.ndarray]:
    """Closest point on triangle (a, b, c) to p, row by row: ``(points (N, 3), feature (N,))``.

    ``feature``: 0 face interior, 1–3 edges ab, bc, ca, 4–6 vertices a, b, c
    (the Voronoi regions of Ericson's *Real-Time Collision Detection* §5.1.5).
    """
    p, a, b, c = (np.asarray(x, dtype=np.float64) for x in (p, a, b, c))
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    n = len(p)
    out = np.empty((n, 3))
    feat = np.full(n, -1, dtype=np.int8)
    todo = np.ones(n, dtype=bool)

    def put(mask: np.ndarray, value: np.ndarray, code: int) -> None:
        m = mask & todo
        out[m] = value[m] if value.ndim == 2 else value
        feat[m] = code
        todo[m] = False

    with np.errstate(divide="ignore", invalid="ignore"):
        put((d1 <= 0) & (d2 <= 0), a, VERT_A)
        put((d3 >= 0) & (d4 <= d3), b, VERT_B)
        put((d6 >= 0) & (d5 <= d6), c, VERT_C)
        t = d1 / (d1 - d3)
        put((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + t[:, None] * ab, EDGE_AB)
        t = d2 / (d2 - d6)
        put((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + t[:, None] * ac, EDGE_CA)
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        put((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), b + t[:, None] * (c - b), EDGE_BC)
        denom = 1.0 / (va + vb + vc)
        v, w = vb * denom, vc * denom
        put(np.ones(n, dtype=bool), a + v[:, None] * ab + w[:, None] * ac, FACE)
    bad = ~np.all(np.isfinite(out), axis=1)  # degenerate triangles: nearest of the three vertices
    if bad.any():
        corners = np.stack([a[bad], b[bad], c[bad]], axis=1)
        k = np.argmin(np.linalg.norm(corners - p[bad][:, None], axis=2), axis=1)
        out[bad] = corners[np.arange(len(k)), k]
        feat[bad] = VERT_A + k
    return out, feat


def feature_of(tri: np.ndarray, closest: np.ndarray, eps: float = 1e-4) -> np.ndarray:
    """Feature code (as :func:`closest_points_on_triangles`) of points known to lie on triangles ``(N, 3, 3)``.

    From the barycentric coordinates: a coordinate below ``eps`` puts the point
    on the opposite edge, two below on the remaining vertex (a point found by
    another search, e.g. in float32, is never exactly on an edge).
    """
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    v0, v1, v2 = b - a, c - a, np.asarray(closest, dtype=np.float64) - a
    d00, d01, d11 = (np.einsum("ij,ij->i", x, y) for x, y in ((v0, v0), (v0, v1), (v1, v1)))
    d20, d21 = np.einsum("ij,ij->i", v2, v0), np.einsum("ij,ij->i", v2, v1)
    den = d00 * d11 - d01 * d01
    with np.errstate(divide="ignore", invalid="ignore"):
        v = (d11 * d20 - d01 * d21) / den
        w = (d00 * d21 - d01 * d20) / den
    bary = np.nan_to_num(np.stack([1.0 - v - w, v, w], axis=1), nan=1.0 / 3.0)
    small = bary < eps
    feat = np.zeros(len(tri), dtype=np.int64)
    one = small.sum(axis=1) == 1
    # coordinate k ~ 0: on the edge opposite corner k (a: bc, b: ca, c: ab)
    feat[one] = np.array([EDGE_BC, EDGE_CA, EDGE_AB])[np.argmax(small[one], axis=1)]
    two = small.sum(axis=1) >= 2
    feat[two] = VERT_A + np.argmax(bary[two], axis=1)
    return feat


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.divide(v, n, out=np.zeros_like(v), where=n > 0)


def face_components(n_vertices: int, faces: np.ndarray) -> np.ndarray:
    """Connected-component label of each face (faces sharing a vertex are connected).

    Numpy label propagation (each vertex takes the smallest label among its
    faces' vertices until nothing changes, with pointer jumping), so it runs in
    Blender's Python, which has no scipy.
    """
    faces = np.asarray(faces, dtype=np.int64)
    label = np.arange(n_vertices, dtype=np.int64)
    if len(faces) == 0:
        return np.zeros(0, dtype=np.int64)
    while True:
        face_min = label[faces].min(axis=1)
        new = label.copy()
        for k in range(3):
            np.minimum.at(new, faces[:, k], face_min)
        new = new[new]  # pointer jumping: follow labels to their roots
        if np.array_equal(new, label):
            break
        label = new
    return label[faces[:, 0]]


@dataclasses.dataclass
class _Part:
    """One connected component: triangles, pseudo-normals, boundary flags; the sample tree on first use."""

    vertices: np.ndarray  # (V, 3) of this part only
    faces: np.ndarray  # (T, 3) into ``vertices``
    tri: np.ndarray  # (T, 3, 3)
    feature_normal: np.ndarray  # (T, 7, 3): face, edges ab bc ca, vertices a b c
    feature_open: np.ndarray  # (T, 7) bool: the feature lies on the mesh boundary
    resolution: float  # every surface point is within this of a sample
    lo: np.ndarray
    hi: np.ndarray

    @functools.cached_property
    def _samples(self) -> tuple:
        """A barycentric grid per triangle fine enough that every point is within ``resolution`` of a sample.

        Only the built-in exact search needs it (an external ``nearest`` does not).
        """
        tri, h = self.tri, self.resolution
        longest = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
        steps = np.maximum(1, np.ceil(longest / (h * np.sqrt(3.0)))).astype(int)  # circumradius <= L/√3
        pts, owner = [], []
        for n in np.unique(steps):
            idx = np.flatnonzero(steps == n)
            i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
            keep = (i + j) <= n
            u, v = i[keep] / n, j[keep] / n
            w = np.stack([1 - u - v, u, v], axis=1)  # (G, 3)
            pts.append(np.einsum("gk,tkd->tgd", w, tri[idx]).reshape(-1, 3))
            owner.append(np.repeat(idx, len(w)))
        from scipy.spatial import cKDTree

        return cKDTree(np.concatenate(pts)), np.concatenate(owner)

    @property
    def tree(self):  # a scipy cKDTree
        return self._samples[0]

    @property
    def sample_tri(self) -> np.ndarray:
        """(S,) triangle of each sample."""
        return self._samples[1]


def _part(all_vertices: np.ndarray, all_faces: np.ndarray, h: float) -> _Part:
    used, faces = np.unique(all_faces, return_inverse=True)
    faces = faces.reshape(-1, 3)
    vertices = all_vertices[used]
    tri = vertices[faces]
    raw = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn = _unit(raw)
    # vertex pseudo-normals: face normals weighted by the corner angle
    vn = np.zeros_like(vertices)
    for k in range(3):
        e1 = _unit(tri[:, (k + 1) % 3] - tri[:, k])
        e2 = _unit(tri[:, (k + 2) % 3] - tri[:, k])
        ang = np.arccos(np.clip(np.einsum("ij,ij->i", e1, e2), -1.0, 1.0))
        np.add.at(vn, faces[:, k], fn * ang[:, None])
    vn = _unit(vn)
    # edge pseudo-normals: sum of the adjacent face normals; edges used once lie on the boundary
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = np.sort(edges, axis=1)
    _, inv, count = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    en = np.zeros((count.size, 3))
    np.add.at(en, inv, np.tile(fn, (3, 1)))
    en = _unit(en)
    open_edge = (count == 1)[inv].reshape(3, -1).T  # (T, 3): ab, bc, ca
    open_vertex = np.zeros(len(vertices), dtype=bool)
    open_vertex[edges[(count == 1)[inv]].ravel()] = True
    t = len(faces)
    normal = np.concatenate([fn[:, None], en[inv].reshape(3, t, 3).transpose(1, 0, 2), vn[faces]], axis=1)
    opened = np.concatenate([np.zeros((t, 1), bool), open_edge, open_vertex[faces]], axis=1)
    flat = tri.reshape(-1, 3)
    return _Part(vertices, faces, tri, normal, opened, h, flat.min(axis=0), flat.max(axis=0))


class MeshDistance:
    """Exact closest points and signed distances to a static triangle mesh (units of the vertices)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, *, resolution_mm: float = 1.0,
                 max_distance_mm: float = 25.0) -> None:
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or not len(f):
            raise SettingsError(f"need vertices (V, 3) and faces (T >= 1, 3), got {v.shape} and {f.shape}")
        if f.min() < 0 or f.max() >= len(v):
            raise SettingsError("face indices out of range")
        if not np.all(np.isfinite(v)):
            raise SettingsError("vertices must be finite")
        if not resolution_mm > 0 or not max_distance_mm > 0:
            raise SettingsError("resolution_mm and max_distance_mm must be positive")
        self.resolution = float(resolution_mm)
        self.max_distance = float(max_distance_mm)
        label = face_components(len(v), f)
        self.parts = [_part(v, f[label == k], self.resolution) for k in np.unique(label)]
        self.closed = [not p.feature_open.any() for p in self.parts]

    def closest(self, part_index: int, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Exact nearest points of one part to the ``points`` within ``max_distance_mm`` of it.

        Returns ``(rows, closest (R, 3), triangle (R,), feature (R,))`` for the
        points ``rows`` that have one (triangles index ``parts[part_index].faces``).
        """
        part = self.parts[part_index]
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        reach = self.max_distance + self.resolution
        near = np.flatnonzero(np.all((p >= part.lo - reach) & (p <= part.hi + reach), axis=1))
        best = np.full(len(near), np.inf)
        best_pt = np.zeros((len(near), 3))
        best_code = np.zeros(len(near), dtype=np.int64)  # triangle * 7 + feature
        # every triangle nearer than `best` has a sample within best + h: the result is exact once the
        # k samples found include every sample in that ball (the k-th is farther, or missing)
        todo = np.arange(len(near))
        k, n_samples = _K, len(part.sample_tri)
        while len(todo):
            k = min(k, n_samples)
            dk, ik = part.tree.query(p[near[todo]], k=k, distance_upper_bound=reach)
            dk, ik = dk.reshape(len(todo), -1), ik.reshape(len(todo), -1)
            rows, cols = np.nonzero(np.isfinite(dk))
            key = np.unique(todo[rows] * len(part.tri) + part.sample_tri[ik[rows, cols]])
            self._update(part, p[near], key // len(part.tri), key % len(part.tri), best, best_pt, best_code)
            if k == n_samples:
                break
            todo = todo[np.isfinite(dk[:, -1]) & (dk[:, -1] <= best[todo] + self.resolution)]
            k *= 4
        found = best <= self.max_distance
        return near[found], best_pt[found], best_code[found] // 7, best_code[found] % 7

    @staticmethod
    def _update(part: _Part, q: np.ndarray, pi: np.ndarray, ti: np.ndarray, best: np.ndarray,
                best_pt: np.ndarray, best_code: np.ndarray) -> None:
        """Evaluate the (point, triangle) pairs and keep, per point, the nearest so far (in place)."""
        for s in range(0, len(pi), _PAIR_CHUNK):
            a, t = pi[s:s + _PAIR_CHUNK], ti[s:s + _PAIR_CHUNK]
            tri = part.tri[t]
            cp, feat = closest_points_on_triangles(q[a], tri[:, 0], tri[:, 1], tri[:, 2])
            d = np.linalg.norm(q[a] - cp, axis=1)
            order = np.lexsort((d, a))  # per point, its nearest pair first
            first = order[np.r_[True, a[order][1:] != a[order][:-1]]]
            better = d[first] < best[a[first]]
            w, f = a[first][better], first[better]
            best[w] = d[f]
            best_pt[w] = cp[f]
            best_code[w] = t[f] * 7 + feat[f]

    def signed_distance(self, points: np.ndarray, nearest: Nearest | None = None) -> np.ndarray:
        """Signed distance ``(N,)`` to the surface: negative inside, +inf beyond ``max_distance_mm``.

        Inside an open part only where the nearest point is not on its boundary
        (see the module docstring); for overlapping parts the deepest inside
        wins.  ``nearest(part_index, points) -> (closest (N, 3), triangle (N,))``,
        triangle −1 beyond ``max_distance_mm``, replaces the built-in exact search
        (e.g. by Blender's BVH tree over ``parts[i].vertices/faces``).
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        deepest = np.zeros(len(p))
        nearest_d = np.full(len(p), np.inf)
        for i, part in enumerate(self.parts):
            if nearest is None:
                rows, cp, tri, feat = self.closest(i, p)
            else:
                cp, tri = nearest(i, p)
                rows = np.flatnonzero(np.asarray(tri) >= 0)
                cp, tri = np.asarray(cp, dtype=np.float64)[rows], np.asarray(tri, dtype=np.int64)[rows]
                feat = feature_of(part.tri[tri], cp)
            if not len(rows):
                continue
            d = np.linalg.norm(p[rows] - cp, axis=1)
            side = np.einsum("ij,ij->i", p[rows] - cp, part.feature_normal[tri, feat])
            inside = (side < 0) & ~part.feature_open[tri, feat]
            deepest[rows] = np.where(inside, np.maximum(deepest[rows], d), deepest[rows])
            nearest_d[rows] = np.minimum(nearest_d[rows], d)
        return np.where(deepest > 0, -deepest, nearest_d)

    def depth(self, points: np.ndarray, nearest: Nearest | None = None) -> np.ndarray:
        """Penetration depth ``(N,)``: distance to the surface for points inside, 0 outside (mm)."""
        return np.maximum(-self.signed_distance(points, nearest), 0.0)


def penetration_summary(per_frame_max_mm: np.ndarray, tolerance_mm: float = 1e-3) -> dict[str, float]:
    """Share of frames whose deepest vertex is deeper than ``tolerance_mm``, and the deepest of all (mm)."""
    d = np.asarray(per_frame_max_mm, dtype=np.float64).ravel()
    if not len(d):
        return {"frames_with_penetration_share": 0.0, "max_depth_mm": 0.0, "frames": 0}
    return {"frames_with_penetration_share": float(np.mean(d > tolerance_mm)), "max_depth_mm": float(d.max()),
            "frames": len(d)}


class PenetrationTracker:
    """Depths of a moving point set, frame after frame, re-evaluating only points that may have changed side.

    A point outside at distance ``d`` cannot get inside before it has moved
    ``d``: each point keeps ``d`` minus the distance it has travelled since, and
    is looked up again only once that margin is used up (or while it is inside).
    Points beyond ``max_distance_mm`` count as outside with margin
    ``max_distance_mm``.  Results equal :meth:`MeshDistance.depth` on every frame.
    """

    def __init__(self, mesh: MeshDistance, nearest: Nearest | None = None) -> None:
        self.mesh = mesh
        self.nearest = nearest
        self._last: np.ndarray | None = None
        self._margin: np.ndarray | None = None
        self.evaluated = 0  # points looked up so far (for reports)

    def depth(self, points: np.ndarray) -> np.ndarray:
        """Penetration depth ``(N,)`` (mm) of this frame's points."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if self._last is None or len(self._last) != len(p):
            self._last, self._margin = p.copy(), np.full(len(p), -1.0)
        self._margin -= np.linalg.norm(p - self._last, axis=1)
        self._last = p.copy()
        out = np.zeros(len(p))
        todo = np.flatnonzero(self._margin <= 0)
        if len(todo):
            sd = self.mesh.signed_distance(p[todo], self.nearest)
            self.evaluated += len(todo)
            out[todo] = np.maximum(-sd, 0.0)
            self._margin[todo] = np.where(sd > 0, np.minimum(sd, self.mesh.max_distance), -1.0)
        return out
