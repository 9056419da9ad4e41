"""The cross-modal registration chain: maxilla onto the EMA palate contour, mandible, MRI palate.

Frames: *EMA* (canonical head frame of the recording, mm), *maxilla* (the
anatomical model's frame, e.g. an ArtiSynth mesh loaded with
``axes="artisynth"``) and *MRI* (the volume's frame).  Each function returns a
:class:`~.icp.Registration` whose ``matrix`` maps the first argument's frame
into the second's; chain them by matrix products, e.g. the MRI tongue into EMA
space is ``maxilla_to_ema.matrix @ mri_to_maxilla.matrix``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ...ema_bvh.errors import SettingsError
from .icp import Registration, register_mesh
from .pointsets import apply_matrix, as_geometry, sample_surface

__all__ = ["LARGE_TURN_DEG", "Registration", "apply_matrix", "lower_incisor_point", "midsagittal_x", "oral_faces",
           "place_mandible", "register_maxilla_to_palate_contour", "register_mesh", "register_mri_palate",
           "turn_warning"]

#: A maxilla-to-contour fit that turns the mesh more than this (degrees) is reported as suspect.
LARGE_TURN_DEG = 30.0


def turn_warning(reg: Registration) -> str | None:
    """Why a maxilla-to-contour registration looks wrong (a turn > :data:`LARGE_TURN_DEG`), or None.

    A mesh given in the right axes should need only a small turn; a large one
    usually means the contour does not cover enough of the palate to fix the
    pose (a tongue hull from a short recording lies below the palate).
    """
    if reg.rotation_deg <= LARGE_TURN_DEG:
        return None
    return (f"the fit turned the maxilla by {reg.rotation_deg:.0f}°; if its axes were already right, the contour "
            "may not cover enough of the palate to fix the pose (a tongue hull from a short recording lies below "
            "the palate): check it, or use a palate trace")


def oral_faces(vertices: np.ndarray, faces: np.ndarray, min_down: float = 0.2) -> np.ndarray:
    """Faces of a maxilla whose outward normal points down (z < −min_down): the oral side of the palate.

    Assumes consistently wound faces with normals out of the bone (into the
    mouth under the palate), as in the ArtiSynth maxilla; if under 10 % of the
    area qualifies, every face is returned.
    """
    tri = np.asarray(vertices, dtype=float)[np.asarray(faces)]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = np.linalg.norm(n, axis=1)
    down = n[:, 2] < -min_down * area
    if area[down].sum() < 0.1 * area.sum():
        return np.asarray(faces)
    return np.asarray(faces)[down]


def midsagittal_x(vertices: np.ndarray, faces: np.ndarray, search_mm: float = 10.0) -> float:
    """x (mm) of the plane x = const about which a roughly mirror-symmetric mesh is most symmetric.

    Minimises the median distance from the mirrored vertices to the surface,
    searched within ``search_mm`` of the x-range centre (0.5 mm grid, then 0.05).
    """
    from scipy.spatial import cKDTree

    v = np.asarray(vertices, dtype=float)
    pts, _ = sample_surface(v, faces, 1.0)
    tree = cKDTree(pts)
    sub = v[:: max(1, len(v) // 3000)]

    def cost(x0: float) -> float:
        mirrored = sub.copy()
        mirrored[:, 0] = 2 * x0 - mirrored[:, 0]
        return float(np.median(tree.query(mirrored)[0]))

    centre = 0.5 * (v[:, 0].min() + v[:, 0].max())
    for step in (0.5, 0.05):
        grid = centre + np.arange(-search_mm, search_mm + step / 2, step)
        centre = float(grid[int(np.argmin([cost(x) for x in grid]))])
        search_mm = 2 * step
    return centre


def register_maxilla_to_palate_contour(maxilla: Any, contour: np.ndarray, *, planar: bool = True,
                                       landmarks: tuple[np.ndarray, np.ndarray] | None = None,
                                       midline_x: float | None = None, oral_side: bool = True,
                                       trim: float = 0.1, **options: Any) -> Registration:
    """Maxilla → EMA frame, by fitting the EMA palate contour (N, 3) onto the maxilla's palate surface.

    Curve-to-surface ICP: the contour points are matched to the maxilla (its
    downward-facing faces when ``oral_side``) and the result inverted, so the
    maxilla moves onto the contour.  ``planar`` (default): the contour's plane
    (x = its median x) is taken as the midsagittal plane and put on the
    maxilla's (x = ``midline_x``, default :func:`midsagittal_x`); only a
    rotation about x and a y/z translation are then fitted (a single curve
    barely constrains roll and lateral slide).  ``landmarks``: (maxilla points,
    EMA points), e.g. the incisal point ↔ the upper-incisor reference coil.
    Further options go to :func:`register_mesh` (``reject``, ``max_iter``, …).
    """
    v, f = as_geometry(maxilla, "maxilla")
    if f is None:
        raise SettingsError("maxilla must be a mesh (trimesh or (vertices, faces))")
    c = np.asarray(contour, dtype=float)
    if c.ndim != 2 or c.shape[1] != 3:
        raise SettingsError(f"contour must be (N, 3) points, got shape {c.shape}")
    c = c[np.all(np.isfinite(c), axis=1)]
    if len(c) < 3:
        raise SettingsError("contour needs at least 3 finite points")
    faces = oral_faces(v, f) if oral_side else f
    shift = np.eye(4)  # EMA → contour put on the maxilla's midline plane
    if planar:
        mid = midsagittal_x(v, f) if midline_x is None else float(midline_x)
        shift[0, 3] = mid - float(np.median(c[:, 0]))
    lm = None
    if landmarks is not None:
        lm_max, lm_ema = (np.asarray(a, dtype=float).reshape(-1, 3) for a in landmarks)
        lm = (apply_matrix(shift, lm_ema), lm_max)
    reg = register_mesh(apply_matrix(shift, c), (v, faces), planar=planar, landmarks=lm, trim=trim, **options)
    ema_to_maxilla = reg.matrix @ shift
    return Registration(np.linalg.inv(ema_to_maxilla), reg.rms_mm, 1.0 / reg.scale, reg.iterations,
                        reg.inlier_fraction)


def lower_incisor_point(mandible_vertices: np.ndarray, midline_x: float | None = None,
                        band_mm: float = 4.0) -> np.ndarray:
    """Default jaw-coil site: the most anterior (smallest y) mandible vertex within ``band_mm`` of the midline.

    On a mandible with teeth that is the labial face of the lower incisors, where
    the EMA jaw coil is glued (on a chin that juts out further, pass the site).
    """
    v = np.asarray(mandible_vertices, dtype=float)
    mid = 0.5 * (v[:, 0].min() + v[:, 0].max()) if midline_x is None else float(midline_x)
    near = v[np.abs(v[:, 0] - mid) <= band_mm]
    if len(near) == 0:
        near = v
    return near[int(np.argmin(near[:, 1]))].copy()


def place_mandible(mandible: Any, jaw_coil: np.ndarray, *, maxilla_matrix: np.ndarray | None = None,
                   coil_site: np.ndarray | None = None, occlusal_normal: np.ndarray | None = None,
                   ) -> np.ndarray:
    """Mandible → EMA frame (4, 4) at the recording's closed-jaw (occlusion) pose.

    What this implements: the mandible model is taken to be in occlusion in the
    maxilla model's frame (true of the ArtiSynth and artimate models), so it
    starts with the maxilla's placement ``maxilla_matrix`` (maxilla → EMA); it
    is then translated so its ``coil_site`` (mandible frame; default
    :func:`lower_incisor_point`) lands on the jaw coil's closed-jaw position
    ``jaw_coil`` (EMA mm).  With ``occlusal_normal`` (unit normal of the
    occlusal plane in EMA axes, e.g. from a bite-plate recording) only the
    in-plane part of that translation is applied, so the teeth stay on the
    occlusal plane and the coil's height off it is left to the jaw opening.
    """
    v, _ = as_geometry(mandible, "mandible")
    base = np.eye(4) if maxilla_matrix is None else np.asarray(maxilla_matrix, dtype=float)
    if base.shape != (4, 4):
        raise SettingsError(f"maxilla_matrix must be 4x4, got {base.shape}")
    coil = np.asarray(jaw_coil, dtype=float).reshape(3)
    site = lower_incisor_point(v) if coil_site is None else np.asarray(coil_site, dtype=float).reshape(3)
    delta = coil - apply_matrix(base, site[None])[0]
    if occlusal_normal is not None:
        n = np.asarray(occlusal_normal, dtype=float).reshape(3)
        n = n / np.linalg.norm(n)
        delta = delta - (delta @ n) * n
    out = base.copy()
    out[:3, 3] += delta
    return out


def register_mri_palate(mri_palate: Any, maxilla_palate: Any, *, scale: bool = False, trim: float = 0.2,
                        **options: Any) -> Registration:
    """MRI → maxilla frame by surface-to-surface ICP of the MRI palate onto the maxilla's palate.

    The returned matrix carries the MRI tongue along (apply it to the MRI
    tongue mesh).  ``trim`` 0.2 by default: the two palate surfaces rarely cover
    the same area.  ``scale=True`` also fits a uniform scale (MRI calibration).
    """
    return register_mesh(mri_palate, maxilla_palate, scale=scale, trim=trim, **options)
