"""Mesh axes and units: file axes onto the canonical head axes, and millimetres (numpy only).

Canonical axes: x = subject's left, y = towards the back of the head, z = up.
Axis presets (rows map file axes onto canonical ones, ``canonical = M @ file``):

* ``"canonical"`` / ``"blender"``: already canonical (Blender's character convention).
* ``"artisynth"``: ArtiSynth's face/jaw models: file x = back, y = lateral, z = up.
  A right-handed file frame makes +y the subject's *right*, so canonical x = −y.
  (The badin meshes are mirror-symmetric about y = 0, so this sign is invisible;
  det = +1 keeps normals outward.)
* ``"artimate"``: artimate's model.blend and Tongue.ply: +x front, +y left, z up.

Units: ``"m"``, ``"cm"``, ``"mm"`` or a number (mm per file unit).  ``None``
detects them from the largest bounding-box extent (a vocal-tract part is
30–120 mm): below 0.5 → metres, below 20 → centimetres, else millimetres; so a
whole head (> 20 cm) stored in centimetres would be misread and needs
explicit units.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ...ema_bvh.errors import SettingsError

__all__ = ["AXES_PRESETS", "UNIT_SCALE_MM", "axes_matrix", "detect_units", "transform_mesh", "unit_scale"]

AXES_PRESETS: dict[str, np.ndarray] = {
    "canonical": np.eye(3),
    "blender": np.eye(3),
    "artisynth": np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
    "artimate": np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
}
UNIT_SCALE_MM: dict[str, float] = {"m": 1000.0, "cm": 10.0, "mm": 1.0}


def axes_matrix(axes: str | Sequence[Sequence[float]] | np.ndarray | None) -> np.ndarray:
    """The 3×3 file→canonical matrix of a preset name or an explicit matrix (None = canonical)."""
    if axes is None:
        return np.eye(3)
    if isinstance(axes, str):
        try:
            return AXES_PRESETS[axes.strip().lower()].copy()
        except KeyError:
            raise SettingsError(f"unknown axes preset {axes!r}; known: {sorted(AXES_PRESETS)}") from None
    m = np.asarray(axes, dtype=float)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise SettingsError(f"axes must be a preset name or a 3x3 matrix, got shape {m.shape}")
    if abs(np.linalg.det(m)) < 1e-9:
        raise SettingsError("axes matrix is singular")
    return m


def detect_units(vertices: np.ndarray) -> tuple[str, float]:
    """(unit name, mm per unit) guessed from the largest bounding-box extent (see module docstring)."""
    v = np.asarray(vertices, dtype=float)
    extent = float(np.ptp(v, axis=0).max()) if len(v) else 0.0
    if extent < 0.5:
        return "m", 1000.0
    if extent < 20.0:
        return "cm", 10.0
    return "mm", 1.0


def unit_scale(units: str | float | None, vertices: np.ndarray) -> float:
    """mm per file unit: a unit name, a number, or (None) :func:`detect_units`; ValueError otherwise."""
    if units is None:
        return detect_units(vertices)[1]
    if isinstance(units, str):
        try:
            return UNIT_SCALE_MM[units.strip().lower()]
        except KeyError:
            raise SettingsError(f"unknown units {units!r}; use one of {sorted(UNIT_SCALE_MM)} or mm per unit") from None
    scale = float(units)
    if not np.isfinite(scale) or scale <= 0:
        raise SettingsError(f"units must be positive (mm per file unit), got {units!r}")
    return scale


def transform_mesh(vertices: np.ndarray, faces: np.ndarray, scale: float = 1.0,
                   matrix: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Scale and map vertices ``canonical = scale · M @ v``; faces are flipped if det(M) < 0."""
    m = np.eye(3) if matrix is None else np.asarray(matrix, dtype=float)
    v = (np.asarray(vertices, dtype=float) @ m.T) * float(scale)
    f = np.asarray(faces, dtype=np.int64)
    if np.linalg.det(m) < 0:
        f = f[:, ::-1].copy()
    return v, f
