"""Built-in meshes for a rig without user meshes: a tongue on the coils, a jaw and a maxilla sized from them.

All in mm, canonical axes (x = subject's left, y = back, z = up); every mesh is
closed and watertight (each part is a ring stack with two poles, see
:mod:`.sweep`), with outward-facing triangles.
"""

from __future__ import annotations

import numpy as np

from ...ema_bvh.errors import SettingsError
from .nurbs import eval_nurbs, interpolation_matrix
from .sweep import rings_to_mesh, superellipse_ring, tube, uv_sphere
from .tongue_curve import resample_polyline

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
    raise SettingsError("tongue midline folds back on itself; cannot build a procedural tongue around it")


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
        raise SettingsError(f"midline_points must have shape (N >= 2, 3), got {q.shape}")
    if width_mm <= 0 or thickness_mm <= 0:
        raise SettingsError("width_mm and thickness_mm must be positive")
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


#: Per tooth from the midline back (central incisor … second molar): mesiodistal width, crown height,
#: buccolingual thickness (mm), rounded from textbook crown dimensions; upper and lower arch.
UPPER_TEETH_MM = np.array([[8.5, 10.5, 7.0], [6.5, 9.0, 6.0], [7.5, 10.0, 8.0], [7.0, 8.0, 9.0],
                           [6.5, 7.5, 9.0], [10.0, 7.0, 11.0], [9.0, 6.5, 10.0]])
LOWER_TEETH_MM = np.array([[5.0, 9.0, 6.0], [5.5, 9.0, 6.0], [7.0, 10.0, 7.5], [7.0, 8.0, 7.5],
                           [7.0, 7.5, 8.0], [11.0, 7.5, 10.5], [10.5, 7.0, 10.0]])
_N_INCISORS = 2  # per side: these taper to an edge; the others keep a broad occlusal table
#: The lower incisal edge above the lower-incisor (jaw) coil, which sits on the labial gum (mm).
LOWER_EDGE_ABOVE_COIL_MM = 13.0


def _merge(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """One mesh from closed parts (each stays its own connected component)."""
    offsets = np.cumsum([0] + [len(v) for v, _ in parts[:-1]])
    return np.vstack([v for v, _ in parts]), np.vstack([f + o for (_, f), o in zip(parts, offsets, strict=True)])


def _arch(origin: np.ndarray, half_width: float, depth: float, n: int = 400) -> tuple[np.ndarray, np.ndarray]:
    """The +x half of a dental arch: points ``(n, 2)`` (x, y) from the midline back, and their arc length.

    ``x = w sin θ``, ``y = d (1 − cos θ)`` for θ in [0, π/2]: half an ellipse, a rounded front
    whose sides end parallel to the midline, as the molar rows do.
    """
    th = np.linspace(0.0, 0.5 * np.pi, n)
    xy = np.column_stack([origin[0] + half_width * np.sin(th), origin[1] + depth * (1 - np.cos(th))])
    return xy, np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])


def _tooth(base: np.ndarray, out: np.ndarray, along: np.ndarray, width: float, height: float, thick: float,
           incisor: bool, n_around: int = 12, n_rings: int = 7) -> tuple[np.ndarray, np.ndarray]:
    """A closed crown from ``base`` (in the gum) ``height`` mm along ``out``; incisors taper to an edge."""
    side = np.cross(out, along)
    t = np.linspace(0.0, 1.0, n_rings)
    bulge = np.sin(np.pi * (0.25 + 0.6 * t)) ** 0.5  # widest a third of the way out, rounded at the end
    r_md = 0.5 * width * (0.8 + 0.2 * bulge)
    r_bl = 0.5 * thick * ((1.0 - 0.7 * t**1.5) if incisor else (0.75 + 0.25 * bulge))
    centre = base[None] + (0.1 + 0.8 * t)[:, None] * height * out[None]
    rings = superellipse_ring(centre, np.tile(along, (n_rings, 1)), np.tile(side, (n_rings, 1)), r_md, r_bl,
                              n_around, 2.6)
    return rings_to_mesh(rings, base, base + height * out)


def _dentition(origin: np.ndarray, half_width: float, depth: float, table: np.ndarray, edge_z: float,
               rise_mm: float, out_z: float) -> tuple[list[tuple[np.ndarray, np.ndarray]], np.ndarray]:
    """Both rows of one jaw's crowns along an arch, and the gum line (M, 3) back → front → back.

    ``origin``: the arch's midline point (x, y); ``edge_z``: the incisal edges' height, rising by
    ``rise_mm`` towards the back; crowns point along ``out_z`` (−1 upper teeth, +1 lower).
    """
    xy, s = _arch(origin, half_width, depth)
    widths = table[:, 0] * s[-1] / table[:, 0].sum()  # the crowns fill the arch, neighbours touching
    mids = np.cumsum(widths) - 0.5 * widths
    out = np.array([0.0, 0.0, out_z])
    parts, gum = [], []
    for k, mid in enumerate(mids):
        j = int(np.clip(np.searchsorted(s, mid), 1, len(s) - 1))
        tangent = np.array([*(xy[j] - xy[j - 1]), 0.0])
        tangent /= np.linalg.norm(tangent)
        _, h, b = table[k]
        base = np.array([xy[j, 0], xy[j, 1], edge_z + rise_mm * mid / s[-1] - out_z * h])
        gum.append(base)
        for sg in (1.0, -1.0):
            flip = np.array([sg, 1.0, 1.0])
            pos = np.array([origin[0] + sg * (base[0] - origin[0]), base[1], base[2]])
            parts.append(_tooth(pos, out, tangent * flip * sg, 1.03 * widths[k], h, b, k < _N_INCISORS))
    right = np.array(gum)
    left = right[::-1].copy()
    left[:, 0] = 2 * origin[0] - left[:, 0]
    return parts, np.vstack([left, right[1:]])


def _ellipsoid(centre: np.ndarray, radii: tuple[float, float, float], n: int = 14) -> tuple[np.ndarray, np.ndarray]:
    v, f = uv_sphere(1.0, n)
    return v * np.asarray(radii, dtype=float) + np.asarray(centre, dtype=float), f


def procedural_mandible(hinge_mm: np.ndarray, incisor_mm: np.ndarray, *, n_path: int = 120,
                        n_around: int = 24, teeth: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """A mandible: U-shaped body and rami up to the condyles on the hinge axis, alveolar ridge and teeth.

    ``incisor_mm``: the lower-incisor (jaw) coil at the bind frame, on the labial gum below the
    lower incisors (the body's chin top); ``hinge_mm``: a point on the hinge axis (parallel to x).
    Proportions scale with the incisor–hinge distance (about 80 mm in adults): condyles ±48 mm
    apart from the midline, body 28 mm high, 10 mm thick; 14 crowns whose incisal edges lie
    :data:`LOWER_EDGE_ABOVE_COIL_MM` above the coil.  Closed parts (body, two condyle heads,
    ridge, crowns), each watertight; ``teeth=False`` gives the body alone.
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
    body = _landmark_tube(points, thin, wide, np.array([x0, h[1], 0.0]), n_path, n_around)
    if not teeth:
        return body
    parts = [body]
    for sg in (1.0, -1.0):  # condyle heads: wide across, short front to back
        parts.append(_ellipsoid([x0 + sg * 48 * k, h[1], h[2] + 2 * k], (10 * k, 5 * k, 5 * k)))
    edge = i[2] + LOWER_EDGE_ABOVE_COIL_MM
    crowns, gum = _dentition(np.array([x0, i[1] + 3.5]), 22 * k, 38 * k, LOWER_TEETH_MM, edge, 0.0, 1.0)
    ridge = gum[:: max(1, len(gum) // 7)]
    ridge = np.vstack([gum[:1], ridge[1:-1], gum[-1:]]) - np.array([0.0, 0.0, 1.5])
    n = len(ridge)
    parts.append(_landmark_tube(ridge, np.full(n, 4.5), np.full(n, 5.5),
                                np.array([x0, i[1] + 25 * k, 0.0]), n_path, 16))
    return _merge(parts + crowns)


def _velum(start: np.ndarray, x0: float, palate_mm: np.ndarray | None, length_mm: float,
           n_path: int = 24, n_around: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """The soft palate: a tapering flap from the back of the hard palate, down and back, ending in the uvula.

    ``start``: the posterior nasal spine at the vault's oral surface.  It leaves level and turns to
    50° below the horizontal; where a palate contour reaches that far, the flap's oral surface follows it.
    """
    u = np.linspace(0.0, 1.0, n_path)
    ang = np.radians(10.0 + 40.0 * u)  # below horizontal, turning down
    step = length_mm / (n_path - 1)
    dy = np.concatenate([[0.0], np.cumsum(np.cos(ang[1:]) * step)])
    dz = -np.concatenate([[0.0], np.cumsum(np.sin(ang[1:]) * step)])
    thick = 4.5 * (1.0 - 0.35 * u)  # half thickness, mm
    oral = np.column_stack([np.full(n_path, x0), start[1] + dy, start[2] + dz])
    if palate_mm is not None:
        pal = np.asarray(palate_mm, dtype=float)
        order = np.argsort(pal[:, 1])
        reach = oral[:, 1] <= pal[order, 1].max()
        oral[reach, 2] = np.maximum(oral[reach, 2], np.interp(oral[reach, 1], pal[order, 1], pal[order, 2]))
    normal = np.column_stack([np.zeros(n_path), np.sin(ang), np.cos(ang)])  # up and forward of the path
    path = oral + thick[:, None] * normal
    width = 16.0 * (1.0 - 0.7 * u**1.5)  # lateral half width, mm: 16 at the spine, 5 at the uvula
    return tube(path, normal, thick, width, n_around=n_around, exponent=2.4)


def _toothed_arch(origin: np.ndarray, half_width: float, depth: float, table: np.ndarray, edge_z: float,
                  rise_mm: float, n_around: int, gum_mm: float = 12.0,
                  notch_mm: float = 1.6) -> tuple[np.ndarray, np.ndarray]:
    """The upper teeth and alveolar ridge as one closed tube along the arch (one part, as the collision
    wants): each section reaches from ``gum_mm`` above the incisal edges (the ridge) down to its crown's
    edge, as thick as its crown, with ``notch_mm`` deep notches between the crowns on the labial side."""
    xy, s = _arch(origin, half_width, depth)
    widths = table[:, 0] * s[-1] / table[:, 0].sum()
    ends = np.concatenate([[0.0], np.cumsum(widths)])
    n_side = 14 * len(table)
    si = np.linspace(0.0, s[-1], n_side)
    k = np.clip(np.searchsorted(ends, si, side="right") - 1, 0, len(table) - 1)
    f = (si - ends[k]) / widths[k]  # 0..1 across each crown
    notch = np.clip(1.0 - np.sin(np.pi * f), 0.0, 1.0) ** 3  # 1 between crowns, 0 mid-crown
    height = table[k, 1]
    bottom = edge_z + rise_mm * si / s[-1]
    top = bottom + np.maximum(height + 1.5, gum_mm)
    # the notches between crowns cut the labial side only: the lingual side, which the tongue
    # touches, stays smooth (a concave lingual surface lets the collision's Shrinkwrap miss)
    cut = 0.5 * notch_mm * notch
    thick = np.minimum(0.5 * table[k, 2], 4.5) - cut
    pts = np.column_stack([np.interp(si, s, xy[:, 0]), np.interp(si, s, xy[:, 1])])
    normal = np.gradient(pts, axis=0)[:, ::-1] * np.array([1.0, -1.0])  # the +x side's outward normal
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    pts = pts - cut[:, None] * normal  # half the notch inwards, half the thickness less: lingual face fixed
    right = np.column_stack([pts, 0.5 * (top + bottom)])
    left = right[::-1].copy()
    left[:, 0] = 2 * origin[0] - left[:, 0]
    path = np.vstack([left, right[1:]])
    half_h = np.concatenate([(0.5 * (top - bottom))[::-1], 0.5 * (top - bottom)[1:]])
    half_t = np.concatenate([thick[::-1], thick[1:]])
    outward = path - np.array([origin[0], origin[1] + 0.6 * depth, 0.0])
    outward[:, 2] = 0.0
    return tube(path, outward, half_t, half_h, n_around=n_around, exponent=2.0)


def procedural_maxilla(incisor_mm: np.ndarray, palate_mm: np.ndarray | None = None, *,
                       arch_half_width_mm: float = 25.0, arch_depth_mm: float = 45.0,
                       palate_height_mm: float = 15.0, n_path: int = 90, n_around: int = 20,
                       teeth: bool = False, velum: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The upper jaw: a dental arch with 14 crowns on the alveolar ridge, the hard-palate vault and the velum.

    ``incisor_mm``: the upper incisal edge, labial side (e.g. the ``upper_incisor`` coil or the
    head-frame origin of mngu0-like data); ``palate_mm (M, 3)``: an optional midsagittal palate
    contour, front to back (e.g. a palate trace), which the vault's oral (lower) surface follows
    (and the velum's, as far back as it reaches), else a vault ``palate_height_mm`` above the
    incisor.  The crowns' incisal and occlusal edges run from the incisor's height (front) to 2 mm
    above it (molars).  Each part is watertight; they overlap where they join.  By default
    (``teeth=False``, ``velum=False``) the crowns are a plain U-shaped tube over the ridge and there
    is no velum: the simple shape the collision tests lower into the tongue; the rig's built-in
    maxilla asks for both (:func:`..plan.rig_plan.plan_rig`).
    """
    i = np.asarray(incisor_mm, dtype=float).reshape(3)
    w, d = float(arch_half_width_mm), float(arch_depth_mm)
    x0 = i[0]
    origin = np.array([x0, i[1] + 3.0])  # the arch runs through the crowns, the labial face at the incisor
    arch_xy, _ = _arch(origin, w, d - 3.0)
    if teeth:
        v_arch, f_arch = _toothed_arch(origin, w, d - 3.0, UPPER_TEETH_MM, i[2], 2.0, n_around)
    else:
        ridge = np.array([[x0 + w, i[1] + d, i[2] + 6], [x0 + 0.8 * w, i[1] + 0.5 * d, i[2] + 5],
                          [x0 + 0.6 * w, i[1] + 0.18 * d, i[2] + 5], [x0, i[1], i[2] + 5],
                          [x0 - 0.6 * w, i[1] + 0.18 * d, i[2] + 5], [x0 - 0.8 * w, i[1] + 0.5 * d, i[2] + 5],
                          [x0 - w, i[1] + d, i[2] + 6]])
        v_arch, f_arch = _landmark_tube(ridge, np.full(7, 5.0), np.full(7, 7.0),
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
    half = (np.interp(ys, arch_xy[:, 1], np.abs(arch_xy[:, 0] - x0)) if teeth else
            np.interp(ys, ridge[3:, 1], np.abs(ridge[3:, 0] - x0))) - 3.0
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
    parts = [(v_arch, f_arch), rings_to_mesh(rings, front, back)]
    if velum:
        spine = np.array([x0, ys[-1] - 2.0, bottom[-1, len(u) // 2 - 1, 2]])
        parts.append(_velum(spine, x0, palate_mm, 0.55 * d))
    return _merge(parts)
