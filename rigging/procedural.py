"""Built-in meshes for a rig without user meshes: a tongue on the coils, a jaw and a maxilla sized from them.

All in mm, canonical axes (x = subject's left, y = back, z = up); every mesh is
closed and watertight (each part is a ring stack with two poles, see
:mod:`.sweep`), with outward-facing triangles.
"""

from __future__ import annotations

import numpy as np

from .sweep import rings_to_mesh, superellipse_ring, tube, uv_sphere
from .tongue_curve import eval_nurbs, interpolation_matrix, resample_polyline

__all__ = ["procedural_mandible", "procedural_maxilla", "procedural_tongue", "uv_sphere"]

_X = np.array([1.0, 0.0, 0.0])


def _smooth_profile(s: np.ndarray, knots: list[float], values: list[float]) -> np.ndarray:
    """Raised-cosine interpolation of ``values`` at ``knots`` (both increasing in ``s``)."""
    k = np.asarray(knots, dtype=float)
    v = np.asarray(values, dtype=float)
    j = np.clip(np.searchsorted(k, s, side="right") - 1, 0, len(k) - 2)
    f = np.clip((s - k[j]) / (k[j + 1] - k[j]), 0.0, 1.0)
    w = 0.5 - 0.5 * np.cos(np.pi * f)
    return v[j] * (1 - w) + v[j + 1] * w


def _moving_average(values: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average with edge padding (keeps the ends, never exceeds the input's range)."""
    pad = window // 2
    padded = np.pad(values, pad, mode="edge")
    kernel = np.ones(2 * pad + 1) / (2 * pad + 1)
    return np.convolve(padded, kernel, mode="valid")


def _smooth_path(points: np.ndarray, n: int) -> np.ndarray:
    """``n`` points at equal arc length on the cubic B-spline interpolating ``points`` (root → tip)."""
    q = np.asarray(points, dtype=float)
    dense = eval_nurbs(interpolation_matrix(len(q), 4) @ q, 4, max(40 * len(q), 400))
    return resample_polyline(dense, np.linspace(0.0, 1.0, n))


def _pencil_centre(mid: np.ndarray, depth: float) -> np.ndarray:
    """A point below the midline from which the midline's direction turns monotonically (root → tip)."""
    yz = mid[:, 1:]
    centre = np.array([np.mean(mid[:, 0]), 0.5 * (yz[:, 0].min() + yz[:, 0].max()), yz[:, 1].min() - 1.5 * depth])
    for _ in range(8):
        rel = yz - centre[1:]
        ang = np.unwrap(np.arctan2(rel[:, 1], rel[:, 0]))
        step = np.diff(ang)
        if np.all(step > 0) or np.all(step < 0):
            return centre
        centre[2] -= depth
    raise ValueError("tongue midline folds back on itself; cannot build a procedural tongue around it")


def procedural_tongue(midline_points: np.ndarray, width_mm: float = 45.0, thickness_mm: float = 30.0,
                      target_vertices: int = 4000, *, tip_margin_mm: float = 4.0,
                      exponent: float = 2.6) -> tuple[np.ndarray, np.ndarray]:
    """A smooth closed tongue ``(verts (V, 3), faces (T, 3))`` whose upper midline runs through the points.

    ``midline_points (N, 3)`` run from the root to the tip coil (e.g. from
    :func:`.tongue_curve.midline_points`); the cubic spline through them is the
    top of every cross-section, so the upper surface touches each coil.  Each
    section hangs below the midline along the ray towards a lateral axis under
    the tongue body (sections are half-planes of one pencil, so they never
    cross), ``thickness_mm`` deep in the body (thinner towards the tip, at most
    90 % of the way to that axis) and ``width_mm`` wide (narrower at tip and root).
    The tip is rounded off ``tip_margin_mm`` beyond the last point.
    """
    q = np.asarray(midline_points, dtype=float)
    if q.ndim != 2 or q.shape[1] != 3 or len(q) < 2:
        raise ValueError(f"midline_points must have shape (N >= 2, 3), got {q.shape}")
    if width_mm <= 0 or thickness_mm <= 0:
        raise ValueError("width_mm and thickness_mm must be positive")
    coarse = _smooth_path(q, 200)
    length = float(np.linalg.norm(np.diff(coarse, axis=0), axis=1).sum())
    perimeter = np.pi * (0.5 * width_mm + 0.5 * thickness_mm)
    n_around = int(np.clip(2 * round(0.5 * np.sqrt(target_vertices * perimeter / length)), 16, 160))
    n_cap = 5
    n_body = max(8, int(target_vertices // n_around) - 2 * n_cap)
    mid = _smooth_path(q, n_body)
    s = np.linspace(0.0, 1.0, n_body)  # 0 root, 1 tip
    width = 0.5 * width_mm * _smooth_profile(s, [0.0, 0.3, 0.65, 0.9, 1.0], [0.6, 1.0, 1.0, 0.8, 0.6])
    depth = thickness_mm * _smooth_profile(s, [0.0, 0.25, 0.6, 0.9, 1.0], [0.85, 1.0, 0.9, 0.45, 0.3])

    centre = _pencil_centre(mid, thickness_mm)
    to_axis = centre - mid
    to_axis[:, 0] = 0.0  # the pencil axis is parallel to x through `centre`
    dist = np.linalg.norm(to_axis, axis=1)
    inward = to_axis / dist[:, None]
    depth = _moving_average(np.minimum(depth, 0.9 * dist), max(3, n_body // 8))
    # section frame: a = from the ring centre up to the midline, b = lateral (x)
    ring_centre = mid + 0.5 * depth[:, None] * inward
    rings = superellipse_ring(ring_centre, -inward, np.tile(_X, (n_body, 1)), 0.5 * depth, width,
                              n_around, exponent)

    tangent = np.gradient(mid, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    caps = []
    for end, sign, cap_len in ((0, -1.0, 0.5 * depth[0]), (-1, 1.0, float(tip_margin_mm))):
        phi = np.linspace(0.0, np.pi / 2, n_cap + 2)[1:-1]
        c = ring_centre[end] + sign * cap_len * np.sin(phi)[:, None] * tangent[end]
        sc = np.cos(phi)
        caps.append((superellipse_ring(c, np.repeat(-inward[end][None], n_cap, 0), np.tile(_X, (n_cap, 1)),
                                       0.5 * depth[end] * sc, width[end] * sc, n_around, exponent),
                     ring_centre[end] + sign * cap_len * tangent[end]))
    (root_caps, root_pole), (tip_caps, tip_pole) = caps
    stack = np.concatenate([root_caps[::-1], rings, tip_caps], axis=0)
    return rings_to_mesh(stack, root_pole, tip_pole)


def _landmark_tube(points: np.ndarray, thin_radius: np.ndarray, wide_radius: np.ndarray, thin_ref: np.ndarray,
                   n_path: int, n_around: int) -> tuple[np.ndarray, np.ndarray]:
    """Tube through landmark points with radii interpolated along arc length."""
    path = _smooth_path(points, n_path)
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s_land = np.concatenate([[0.0], np.cumsum(seg)]) / seg.sum()
    s_path = np.linspace(0.0, 1.0, n_path)
    rt = np.interp(s_path, s_land, thin_radius)
    rw = np.interp(s_path, s_land, wide_radius)
    outward = path - thin_ref
    outward[:, 2] = 0.0
    return tube(path, outward, rt, rw, n_around=n_around, exponent=2.4)


def procedural_mandible(hinge_mm: np.ndarray, incisor_mm: np.ndarray, *, n_path: int = 120,
                        n_around: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """A U-shaped mandible (body + rami up to the condyles on the hinge axis) as one closed tube.

    ``incisor_mm``: the lower-incisor (jaw) coil at the bind frame, taken as the
    top of the chin; ``hinge_mm``: a point on the hinge axis (parallel to x).
    Proportions scale with the incisor–hinge distance (about 80 mm in adults):
    condyles ±48 mm apart from the midline, body 28 mm high, 10 mm thick.
    """
    h = np.asarray(hinge_mm, dtype=float).reshape(3)
    i = np.asarray(incisor_mm, dtype=float).reshape(3)
    k = max(float(np.hypot(h[1] - i[1], h[2] - i[2])) / 80.0, 0.3)
    x0 = i[0]
    side = []
    for sg in (1.0, -1.0):
        side.append(np.array([
            [x0 + sg * 48 * k, h[1], h[2]],                       # condyle
            [x0 + sg * 47 * k, h[1] - 4 * k, 0.5 * (h[2] + i[2]) - 6 * k],  # ramus
            [x0 + sg * 45 * k, h[1] - 2 * k, i[2] - 16 * k],      # gonial angle
            [x0 + sg * 38 * k, i[1] + 45 * k, i[2] - 15 * k],     # molars
            [x0 + sg * 20 * k, i[1] + 12 * k, i[2] - 15 * k],     # canine
        ]))
    chin = np.array([[x0, i[1] + 3 * k, i[2] - 14 * k]])
    points = np.vstack([side[0], chin, side[1][::-1]])
    thin = k * np.array([6, 4, 5, 6, 6, 7, 6, 6, 5, 4, 6])
    wide = k * np.array([8, 15, 12, 14, 14, 15, 14, 14, 12, 15, 8])
    return _landmark_tube(points, thin, wide, np.array([x0, h[1], 0.0]), n_path, n_around)


def procedural_maxilla(incisor_mm: np.ndarray, palate_mm: np.ndarray | None = None, *,
                       arch_half_width_mm: float = 25.0, arch_depth_mm: float = 45.0,
                       palate_height_mm: float = 15.0, n_path: int = 90, n_around: int = 20,
                       ) -> tuple[np.ndarray, np.ndarray]:
    """An upper dental arch (a U-shaped tube) and a palate vault (a closed thin shell), as one mesh.

    ``incisor_mm``: the upper incisor (e.g. the ``upper_incisor`` coil or the
    head-frame origin of mngu0-like data); ``palate_mm (M, 3)``: an optional
    midsagittal palate contour, front to back (e.g. a palate trace), which the
    vault's oral (lower) surface follows, else a vault ``palate_height_mm``
    above the incisor.  The two parts are each
    watertight; they overlap along the alveolar ridge.
    """
    i = np.asarray(incisor_mm, dtype=float).reshape(3)
    w, d = float(arch_half_width_mm), float(arch_depth_mm)
    x0 = i[0]
    arch = np.array([[x0 + w, i[1] + d, i[2] + 6], [x0 + 0.8 * w, i[1] + 0.5 * d, i[2] + 5],
                     [x0 + 0.6 * w, i[1] + 0.18 * d, i[2] + 5], [x0, i[1], i[2] + 5],
                     [x0 - 0.6 * w, i[1] + 0.18 * d, i[2] + 5], [x0 - 0.8 * w, i[1] + 0.5 * d, i[2] + 5],
                     [x0 - w, i[1] + d, i[2] + 6]])
    v_arch, f_arch = _landmark_tube(arch, np.full(7, 5.0), np.full(7, 7.0),
                                    np.array([x0, i[1] + 0.6 * d, 0.0]), n_path, n_around)

    # palate: sections across x at stations along y, each a closed thin loop under the vault
    ys = np.linspace(i[1] + 0.12 * d, i[1] + d, 24)
    if palate_mm is not None:
        pal = np.asarray(palate_mm, dtype=float)
        order = np.argsort(pal[:, 1])
        vault_z = np.interp(ys, pal[order, 1], pal[order, 2])
    else:
        rise = np.clip((ys - i[1]) / (0.5 * d), 0.0, 1.0)
        vault_z = i[2] + 6 + palate_height_mm * np.sin(0.5 * np.pi * rise)
    crest_z = i[2] + 10.0
    half = np.interp(ys, arch[3:, 1], np.abs(arch[3:, 0] - x0)) - 3.0
    u = np.linspace(-1.0, 1.0, 16)
    top = np.empty((len(ys), len(u), 3))
    top[..., 0] = x0 + half[:, None] * u[None]
    top[..., 1] = ys[:, None]
    bump = np.clip(1.0 - u**2, 0.0, 1.0) ** 0.7
    top[..., 2] = crest_z + (np.maximum(vault_z, crest_z + 1.0) - crest_z)[:, None] * bump[None]
    thick = 2.5 * bump + 0.5  # mm: 3 at the midline, 0.5 at the alveolar crest
    if palate_mm is not None:  # a traced contour is the oral surface: the bone lies above it
        top[..., 2] += thick[None]
    bottom = top[:, ::-1].copy()
    bottom[..., 2] -= thick[None, ::-1]
    rings = np.concatenate([top, bottom[:, 1:-1]], axis=1)
    front = rings[0].mean(axis=0) - np.array([0.0, 3.0, 0.0])
    back = rings[-1].mean(axis=0) + np.array([0.0, 3.0, 0.0])
    v_pal, f_pal = rings_to_mesh(rings, front, back)
    return np.vstack([v_arch, v_pal]), np.vstack([f_arch, f_pal + len(v_arch)])
