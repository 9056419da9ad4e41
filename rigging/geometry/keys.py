"""Pure helpers that turn a Recording into what Blender receives: key arrays and metadata (no bpy).

Kept apart from :mod:`..blender.coils` so the arithmetic (sample times → scene
frames, holding invalid samples, coil axis → swing quaternion) and the
collection's ``ema_recording`` description are tested in any Python.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ...ema_bvh.errors import SettingsError
from ...ema_bvh.recording import Recording
from .roles import coil_medians

__all__ = [
    "KEY_TYPE",
    "INTERPOLATION",
    "scene_frames",
    "hold_invalid",
    "never_valid",
    "swing_quaternions",
    "key_coordinates",
    "change_points",
    "recording_metadata",
]

#: frames of quaternions worked out at a time (a block's arrays stay in the CPU cache)
_BLOCK_FRAMES = 4096

#: ``Keyframe.type`` as integers for ``foreach_set`` (checked with foreach_get on bpy 5.0.1).
KEY_TYPE = {"KEYFRAME": 0, "EXTREME": 1, "BREAKDOWN": 2, "JITTER": 3, "MOVING_HOLD": 4, "GENERATED": 5}
#: ``Keyframe.interpolation`` as integers for ``foreach_set``.
INTERPOLATION = {"CONSTANT": 0, "LINEAR": 1, "BEZIER": 2}


def scene_frames(times_s: np.ndarray, fps: float, fps_base: float = 1.0, frame_start: float = 1.0) -> np.ndarray:
    """Scene frame of every sample: ``frame_start + (t - t0) * fps / fps_base``.

    Keys sit at the exact sample times, so playback is in real time at any scene
    frame rate (a 200 Hz recording gives 8⅓ keys per frame at 24 fps).
    """
    t = np.asarray(times_s, dtype=np.float64)
    if t.size == 0:
        return t.copy()
    if not (fps > 0 and fps_base > 0):
        raise SettingsError(f"scene frame rate must be positive, got fps={fps}, fps_base={fps_base}")
    return frame_start + (t - t[0]) * (fps / fps_base)


def never_valid(valid: np.ndarray) -> np.ndarray:
    """``(C,)`` True for coils with no valid sample at all."""
    return ~np.asarray(valid, dtype=bool).any(axis=0)


def hold_invalid(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Replace invalid samples by the last valid one (a leading gap takes the first valid).

    ``values`` is ``(F, C, k)``, ``valid`` ``(F, C)``.  Coils that are never valid
    become 0 (the origin / no rotation is decided by the caller).  The result is
    always finite where the input was finite at valid samples; no NaN survives.
    """
    v = np.asarray(values, dtype=np.float64)
    ok = np.asarray(valid, dtype=bool)
    n_frames = ok.shape[0]
    if n_frames == 0:
        return v.copy()
    rows = np.arange(n_frames)[:, None]
    last = np.where(ok, rows, -1)
    np.maximum.accumulate(last, axis=0, out=last)
    first = np.argmax(ok, axis=0)  # first valid frame per coil (0 when none)
    src = np.where(last < 0, first[None, :], last)
    cols = np.arange(ok.shape[1])[None, :]
    out = v[src, cols]
    out[:, never_valid(ok)] = 0.0
    return out


def _lengths(v: np.ndarray) -> np.ndarray:
    """Euclidean lengths along the last axis, summed in order as ``np.linalg.norm`` does (the same
    doubles), without its temporaries of the whole array: two to three times faster on (F, C, 3)."""
    total = v[..., 0] * v[..., 0]
    for i in range(1, v.shape[-1]):
        total += v[..., i] * v[..., i]
    return np.sqrt(total)


def swing_quaternions(axes: np.ndarray, rest: tuple[float, float, float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Unit quaternions (w, x, y, z) of the smallest rotation taking ``rest`` to each axis.

    ``axes`` ``(F, ..., 3)``.  The swing has no twist about the coil axis (the
    twist is not measured).  Along the first dimension the sign is chosen so that
    consecutive quaternions have a non-negative dot product, so linear key
    interpolation never takes the long way round.  An axis opposite to ``rest``
    gets a half turn about an axis perpendicular to ``rest``.  Worked out
    :data:`_BLOCK_FRAMES` frames at a time (in the CPU cache), the signs carried
    from block to block.
    """
    a = np.asarray(rest, dtype=np.float64)
    a = a / np.linalg.norm(a)
    axes = np.asarray(axes, dtype=np.float64)
    q = np.empty((*axes.shape[:-1], 4))
    last = carry = None  # the previous block's last quaternion before its sign flip, and that sign
    for s in range(0, axes.shape[0], _BLOCK_FRAMES):
        block = q[s:s + _BLOCK_FRAMES]
        _unit_swings(axes[s:s + _BLOCK_FRAMES], a, block)
        if axes.shape[0] < 2:
            break
        flips = np.where(np.einsum("f...i,f...i->f...", block[1:], block[:-1]) < 0, -1.0, 1.0)
        first = (np.ones((1, *flips.shape[1:])) if last is None else
                 np.where(np.einsum("f...i,f...i->f...", block[:1], last) < 0, -1.0, 1.0))
        signs = np.cumprod(np.concatenate([first, flips]), axis=0)
        if carry is not None:
            signs *= carry
        last, carry = block[-1:].copy(), signs[-1:]
        block *= signs[..., None]
    return q


def _unit_swings(axes: np.ndarray, a: np.ndarray, q: np.ndarray) -> None:
    """The swing quaternions of ``axes`` (..., 3) from the unit vector ``a`` into ``q`` (..., 4), signs as they come."""
    with np.errstate(invalid="ignore", divide="ignore"):
        n = axes / _lengths(axes)[..., None]
    ax, ay, az = (float(c) for c in a)
    nx, ny, nz = n[..., 0], n[..., 1], n[..., 2]
    q[..., 0] = 1.0 + n @ a
    q[..., 1] = ay * nz - az * ny  # a × n, written out: np.cross on (F, C, 3) is several times slower
    q[..., 2] = az * nx - ax * nz
    q[..., 3] = ax * ny - ay * nx
    norm = _lengths(q)
    opposite = ~(norm > 1e-9)  # also catches NaN axes
    if opposite.any():
        perp = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(perp) < 1e-6:
            perp = np.cross(a, [0.0, 1.0, 0.0])
        q[opposite] = np.concatenate([[0.0], perp / np.linalg.norm(perp)])
        norm = np.where(opposite, 1.0, norm)
    q /= norm[..., None]


def key_coordinates(frames: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Interleaved ``(frame, value)`` float32 buffer for ``keyframe_points.foreach_set("co", ...)``."""
    co = np.empty((len(frames), 2), dtype=np.float32)
    co[:, 0] = frames
    co[:, 1] = values
    return co.ravel()


def change_points(values: np.ndarray) -> np.ndarray:
    """Indices where a step signal changes (always including 0): keys for CONSTANT curves."""
    v = np.asarray(values)
    if v.size == 0:
        return np.zeros(0, dtype=np.intp)
    return np.concatenate([[0], np.flatnonzero(v[1:] != v[:-1]) + 1])


def recording_metadata(rec: Recording, name: str, roles: dict[str, str], scale: float) -> dict[str, Any]:
    """The ``ema_recording`` description a recording collection carries (plain, ID-property-safe data).

    Keys: name, source (format), file, sample_rate_hz, n_frames, duration_s,
    time_start_s (time of scene frame ``frame_start``), coils, roles {coil: role},
    invalid_fraction (all samples), invalid_fraction_per_coil, never_valid,
    has_orientation, dimensions, scale_m_per_mm (Blender units per mm), source_units,
    head_corrected (the processing log has a head correction), head_correction (what was done),
    median_mm (each coil's :func:`.roles.coil_medians`, for choosing roles without reading the keys).
    """
    return {
        "name": name,
        "source": rec.source,
        "file": str(rec.meta.get("path", rec.meta.get("file", ""))),
        "sample_rate_hz": float(rec.sample_rate),
        "n_frames": rec.n_frames,
        "duration_s": float(rec.duration_s),
        "time_start_s": float(rec.times[0]) if rec.n_frames else 0.0,
        "coils": list(rec.coils),
        "roles": {c: roles.get(c, "") for c in rec.coils},
        "invalid_fraction": float(1.0 - rec.valid.mean()) if rec.valid.size else 0.0,
        "invalid_fraction_per_coil": rec.invalid_fraction(),
        "never_valid": [c for c, nv in zip(rec.coils, never_valid(rec.valid), strict=True) if nv],
        "has_orientation": rec.has_orientation,
        "dimensions": rec.dimensions,
        "scale_m_per_mm": float(scale),
        "source_units": str(rec.meta.get("units", "mm")),
        "head_corrected": any(isinstance(st, dict) and st.get("step") == "head_correct"
                              for st in rec.meta.get("processing", [])),
        "head_correction": str(rec.meta.get("head_correction", "")),
        "median_mm": [[float(v) for v in row] for row in coil_medians(rec)],
    }
