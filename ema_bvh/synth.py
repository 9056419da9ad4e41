"""A deterministic synthetic speaker: a demo that needs no data, test fixtures and ground truth.

Everything is in canonical head axes (x = subject's left, y = towards the back of
the head, z = up, mm) with the origin at the upper incisor tip, like mngu0
head-corrected data.  A syllable sequence drawn from ``seed`` (2-8 Hz, with pauses)
drives a jaw that rotates about a hinge axis parallel to x, a midsagittal tongue
surface carried by the mandible (tip raise, body front/back, dorsum height), and
the lips.  A small rigid head motion is then applied to every coil.  The draws are
made per syllable, so a shorter recording is a prefix of a longer one with the same
seed.  All arrays are built in bulk (no per-frame Python loops): an hour at 200 Hz
takes a few seconds.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .errors import SettingsError
from .recording import Recording

__all__ = [
    "COILS",
    "TONGUE_COIL_PARAM_DEG",
    "GroundTruth",
    "SyntheticSpeaker",
    "synthetic_ground_truth",
    "synthetic_recording",
    "synthetic_speaker",
]

COILS = ("T1", "T2", "T3", "jaw", "upperlip", "lowerlip", "ref", "nose", "head_left", "head_right")
_TONGUE = (0, 1, 2)
_JAW, _UL, _LL = 3, 4, 5
_REFS = (6, 7, 8, 9)

# ---- anatomy at rest (jaw closed, head frame, mm) -------------------------------------------
# The tongue's upper surface is a polar curve about _TONGUE_CENTRE in the midsagittal plane:
# direction d(phi) = (0, -cos phi, sin phi), phi = 0 points at the lips, 90 deg straight up.
_TONGUE_CENTRE = np.array([0.0, 40.0, -35.0])
_REST_RADIUS = np.polynomial.Polynomial.fit(
    np.radians([34.0, 46.9, 73.3, 99.0, 135.0, 178.0]), [43.3, 42.45, 41.76, 38.47, 35.0, 32.0], 3
)
_REST_RADIUS_D = _REST_RADIUS.deriv()
#: Curve parameter (deg) of each tongue coil; the curve runs from the root (178) to the tip (34).
TONGUE_COIL_PARAM_DEG = {"T1": 46.9, "T2": 73.3, "T3": 99.0}
_CURVE_RANGE_DEG = (178.0, 34.0)
_TIP = (np.radians(36.0), np.radians(14.0), 14.0)  # bump centre, width, amplitude mm (tip raise)
_TIP_DIR = np.array([0.0, -0.2, 1.0]) / np.hypot(0.2, 1.0)
_DORSUM = (np.radians(95.0), np.radians(28.0), 6.0)  # radial bump (dorsum height)
_BODY_MM = 4.5  # body front (+1) / back (-1) shift along -y
_GLUE_TILT_DEG = (7.0, -5.0, 9.0)  # sideways tilt of each tongue coil off the surface normal
# Hard palate (y, z) from the upper incisor tip to the velum, head frame.
_PALATE_YZ = np.array([[0, 0], [2, 5], [5, 9], [9, 12], [15, 14.5], [25, 16.5], [35, 16.5],
                       [45, 15], [55, 12], [65, 8]], dtype=float)
_JAW_COIL = np.array([0.3, 2.0, -15.0])  # lower incisor gum, mandible frame
_LOWER_LIP = np.array([0.5, -9.0, -7.0])
_UPPER_LIP = np.array([0.5, -11.0, 4.0])
_REF_POS = np.array([[0.0, 0.0, 0.0], [0.2, -1.0, 57.0], [68.0, 122.0, 12.0], [-64.0, 126.0, 6.0]])
_REF_AXIS = np.array([[-1.0, -0.05, 0.0], [0.97, 0.05, 0.23], [-0.15, 0.98, -0.05], [0.34, -0.2, -0.92]])
_JAW_AXIS = np.array([0.15, -0.95, -0.3])
_UL_AXIS = np.array([-0.1, -0.97, 0.2])
_LL_AXIS = np.array([0.1, -0.95, -0.25])
_ART = ("tip_raise", "body_front", "dorsum_height", "lip_closure", "lip_protrusion")


@dataclasses.dataclass(frozen=True)
class SyntheticSpeaker:
    """Parameters of the synthetic speaker (rates in Hz, lengths in mm, angles in degrees)."""

    sample_rate: float = 200.0
    duration_s: float = 3.0
    seed: int = 0
    head_motion: bool = True  # rigid head motion applied to all coils, references included
    noise_mm: float = 0.0  # Gaussian position noise (std, mm) on every coil
    orientation_noise_deg: float = 0.0  # Gaussian tilt noise on coil axes (std, degrees)
    dropouts: bool = False  # a few short NaN/invalid gaps on T1-T3
    hinge_mm: tuple[float, float, float] = (0.0, 75.0, -10.0)  # point on the jaw hinge axis (axis = x)
    jaw_max_deg: float = 12.0  # largest jaw opening
    head_rotation_max_deg: float = 2.0
    head_translation_max_mm: float = 2.0

    def __post_init__(self) -> None:
        checks = {"sample_rate": self.sample_rate > 0, "duration_s": self.duration_s > 0,
                  "noise_mm": self.noise_mm >= 0, "orientation_noise_deg": self.orientation_noise_deg >= 0,
                  "jaw_max_deg": 2.0 < self.jaw_max_deg <= 30.0,
                  "head_rotation_max_deg": 0 <= self.head_rotation_max_deg <= 10,
                  "head_translation_max_mm": 0 <= self.head_translation_max_mm <= 50}
        for name, ok in checks.items():
            if not (np.isfinite(float(getattr(self, name))) and ok):
                raise SettingsError(f"SyntheticSpeaker.{name} out of range: {getattr(self, name)!r}")
        hinge = tuple(float(v) for v in self.hinge_mm)
        if len(hinge) != 3 or not np.all(np.isfinite(hinge)):
            raise SettingsError(f"hinge_mm must be three finite numbers, got {self.hinge_mm!r}")
        object.__setattr__(self, "hinge_mm", hinge)

    @property
    def n_frames(self) -> int:
        return max(1, round(self.duration_s * self.sample_rate))


@dataclasses.dataclass(eq=False)
class GroundTruth:
    """What the synthetic recording was made from (head frame unless named ``world``).

    ``world = positions_head @ head_rotation.T + head_translation`` per frame; the
    Recording adds noise and gaps to that.  ``articulation`` holds the tongue and lip
    controls (F,) in -1..1 / 0..1; ``lateral_mm`` the tongue's sideways shift.
    """

    coils: tuple[str, ...]
    times: np.ndarray
    positions_head: np.ndarray  # (F, C, 3) mm, no head motion, noise or gaps
    orientations_head: np.ndarray  # (F, C, 3) unit
    head_rotation: np.ndarray  # (F, 3, 3)
    head_translation: np.ndarray  # (F, 3) mm
    jaw_angle_deg: np.ndarray  # (F,) opening about the hinge axis, >= 0
    hinge_point: np.ndarray  # (3,) mm
    hinge_axis: np.ndarray  # (3,) unit, canonical x
    articulation: dict[str, np.ndarray]
    lateral_mm: np.ndarray  # (F,)
    palate: np.ndarray  # (M, 3) midsagittal hard-palate contour, front to back, head frame
    dropout: np.ndarray  # (F, C) bool, samples blanked in the Recording
    speaker: SyntheticSpeaker

    def to_world(self, points_head: np.ndarray, frames: np.ndarray | slice | int = slice(None),
                 vectors: bool = False) -> np.ndarray:
        """Head-frame points ``(K, ..., 3)`` at ``frames`` → measurement (world) frame, mm.

        ``vectors=True`` rotates directions (coil axes) without translating them.
        """
        rot, trans = self.head_rotation[frames], self.head_translation[frames]
        pts = np.asarray(points_head, dtype=np.float64)
        if rot.ndim == 2:
            return pts @ rot.T + (0.0 if vectors else trans)
        shape = pts.shape
        out = pts.reshape(shape[0], -1, 3) @ rot.transpose(0, 2, 1)
        if not vectors:
            out += trans[:, None]
        return out.reshape(shape)

    @property
    def jaw_rotation(self) -> np.ndarray:
        """``(F, 3, 3)`` rotation of the mandible about the hinge axis (head frame)."""
        theta = np.radians(self.jaw_angle_deg)
        rot = np.zeros((len(theta), 3, 3))
        rot[:, 0, 0] = 1.0
        rot[:, 1, 1] = rot[:, 2, 2] = np.cos(theta)
        rot[:, 2, 1] = np.sin(theta)
        rot[:, 1, 2] = -rot[:, 2, 1]
        return rot

    def tongue_curve(self, frames: int | np.ndarray | slice, n_points: int = 64,
                     world: bool = False) -> np.ndarray:
        """Midsagittal tongue surface from root (index 0) to tip: ``(N, 3)`` or ``(K, N, 3)`` mm.

        T1-T3 lie exactly on it at the parameters :data:`TONGUE_COIL_PARAM_DEG`.
        """
        idx = np.arange(len(self.times))[frames]
        sel = np.atleast_1d(idx)
        phi = np.radians(np.linspace(*_CURVE_RANGE_DEG, int(n_points)))
        art = np.stack([self.articulation[k][sel] for k in _ART[:3]], axis=-1)
        pts = _tongue_surface(phi, art, self.lateral_mm[sel])[0]
        pts = _jaw_rotate(pts, np.radians(self.jaw_angle_deg[sel]), self.hinge_point)
        if world:
            pts = self.to_world(pts, sel)
        return pts[0] if np.ndim(idx) == 0 else pts

    @property
    def positions_world(self) -> np.ndarray:
        """``(F, C, 3)`` clean positions with head motion (the Recording before noise and gaps)."""
        return self.to_world(self.positions_head, slice(None))


# ---- motion ---------------------------------------------------------------------------------------
def _cosine_interp(t: np.ndarray, knots: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Raised-cosine interpolation of ``values (K, P)`` at knot times ``(K,)`` → ``(F, P)``."""
    j = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, len(knots) - 2)
    s = np.clip((t - knots[j]) / (knots[j + 1] - knots[j]), 0.0, 1.0)
    w = (0.5 - 0.5 * np.cos(np.pi * s))[:, None]
    return values[j] * (1.0 - w) + values[j + 1] * w


def _sines(rng: np.random.Generator, t: np.ndarray, n_out: int, f_lo: float, f_hi: float,
           peak: float) -> np.ndarray:
    """``(F, n_out)`` smooth signals, sums of 3 sines in ``f_lo..f_hi`` Hz, each bounded by ``peak``."""
    freq = rng.uniform(f_lo, f_hi, (3, n_out))
    phase = rng.uniform(0, 2 * np.pi, (3, n_out))
    amp = rng.uniform(0.3, 1.0, (3, n_out))
    amp *= peak / amp.sum(axis=0)
    out = np.zeros((len(t), n_out))
    for k in range(3):
        out += amp[k] * np.sin(2 * np.pi * freq[k] * t[:, None] + phase[k])
    return out


def _articulation(rng: np.random.Generator, t: np.ndarray, duration_s: float, jaw_max_deg: float):
    """Jaw angle (F,) deg and tongue/lip controls (F, 5) from a random syllable sequence."""
    n = int(np.ceil(duration_s / 0.125)) + 3
    u = rng.random((n, 8))  # one row per unit: a shorter recording is a prefix of a longer one
    pause = u[:, 0] < 0.08
    pause[0] = True
    dur = np.where(pause, 0.25 + 0.45 * u[:, 1], 0.125 + 0.25 * u[:, 1])  # syllables at 2.7-8 Hz
    start = np.concatenate([[0.0], np.cumsum(dur)[:-1]])
    front, high = 2 * u[:, 2] - 1, 2 * u[:, 3] - 1
    rounded = (front < -0.1) & (high > -0.2)
    vowel = np.stack([-0.3 + 0.25 * u[:, 7], front, 0.8 * high, np.zeros(n),
                      np.where(rounded, 0.5 + 0.5 * u[:, 7], 0.0)], axis=1)
    vowel[pause] = (0.0, 0.0, -0.1, 0.6, 0.0)
    cons = 0.5 * (vowel + np.concatenate([vowel[:1], vowel[:-1]]))
    speech = ~pause
    lab, cor = speech & (u[:, 5] < 0.35), speech & (u[:, 5] >= 0.35) & (u[:, 5] < 0.75)
    vel = speech & (u[:, 5] >= 0.75)
    cons[lab, 3] = 1.0
    cons[lab, 4] = vowel[lab, 4]
    cons[cor, 0] = 0.75 + 0.25 * u[cor, 6]
    cons[cor, 2] = 0.5 * cons[cor, 2] + 0.15
    cons[vel, 0] = -0.3
    cons[vel, 1] = -0.35 - 0.3 * u[vel, 6]
    cons[vel, 2] = 0.85 + 0.15 * u[vel, 6]
    knots = np.stack([start, start + dur / 2], axis=1).ravel()
    art = _cosine_interp(t, knots, np.stack([cons, vowel], axis=1).reshape(2 * n, 5))

    opening = np.where(pause, 0.0, np.clip(0.15 + 0.375 * (1 - high) + 0.1 * u[:, 4], 0, 1))
    unit = np.searchsorted(start, t, side="right") - 1
    phase = (t - start[unit]) / dur[unit]
    rest = 1.2 + 0.4 * np.sin(2 * np.pi * 0.13 * t + 2 * np.pi * u[0, 4])
    jaw = rest + opening[unit] * (jaw_max_deg - 1.6) * np.sin(np.pi * phase) ** 2
    return jaw, art


def _bump(phi: np.ndarray, centre: float, width: float) -> tuple[np.ndarray, np.ndarray]:
    g = np.exp(-0.5 * ((phi - centre) / width) ** 2)
    return g, -g * (phi - centre) / width**2


def _tongue_surface(phi: np.ndarray, art: np.ndarray, lateral: np.ndarray):
    """Tongue surface points, unit normals and tangents ``(F, K, 3)`` at parameters ``phi (K,)``, jaw closed."""
    tip, body, dorsum = (art[:, i : i + 1] for i in range(3))
    g_tip, dg_tip = _bump(phi, *_TIP[:2])
    g_dor, dg_dor = _bump(phi, *_DORSUM[:2])
    r = _REST_RADIUS(phi) + _DORSUM[2] * dorsum * g_dor
    dr = _REST_RADIUS_D(phi) + _DORSUM[2] * dorsum * dg_dor
    d = np.stack([np.zeros_like(phi), -np.cos(phi), np.sin(phi)], axis=-1)
    dd = np.stack([np.zeros_like(phi), np.sin(phi), np.cos(phi)], axis=-1)
    w_lat = 0.6 + 0.4 * g_tip
    pts = (r[..., None] * d + (_TIP[2] * tip * g_tip)[..., None] * _TIP_DIR + _TONGUE_CENTRE)
    pts[..., 1] -= _BODY_MM * body
    pts[..., 0] += lateral[:, None] * w_lat
    tangent = dr[..., None] * d + r[..., None] * dd + (_TIP[2] * tip * dg_tip)[..., None] * _TIP_DIR
    tangent[..., 0] += lateral[:, None] * 0.4 * dg_tip
    normal = np.stack([np.zeros_like(r), -tangent[..., 2], tangent[..., 1]], axis=-1)  # x × tangent
    return pts, _unit(normal), tangent


def _jaw_rotate(v: np.ndarray, theta: np.ndarray, pivot: np.ndarray | None) -> np.ndarray:
    """Rotate ``(F, K, 3)`` by ``theta (F,)`` rad about x (through ``pivot``; None = a direction)."""
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    py, pz = (0.0, 0.0) if pivot is None else (pivot[1], pivot[2])
    y, z = v[..., 1] - py, v[..., 2] - pz
    out = np.empty_like(v)
    out[..., 0] = v[..., 0]
    out[..., 1] = c * y - s * z + py
    out[..., 2] = s * y + c * z + pz
    return out


def _rotation_x(angle: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """A fixed vector ``(3,)`` rotated about x by ``angle (F,)`` rad → ``(F, 3)``."""
    return _jaw_rotate(np.broadcast_to(vec, (len(angle), 1, 3)).astype(float), angle, None)[:, 0]


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _rodrigues(rotvec: np.ndarray) -> np.ndarray:
    """Rotation vectors ``(F, 3)`` rad → matrices ``(F, 3, 3)``."""
    angle = np.linalg.norm(rotvec, axis=1)
    axis = rotvec / np.where(angle > 0, angle, 1.0)[:, None]
    x, y, z = axis.T
    k = np.zeros((len(angle), 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -z, y, -x
    k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = z, -y, x
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * k + (1 - c) * (k @ k)


def _generate(sp: SyntheticSpeaker) -> tuple[Recording, GroundTruth]:
    """Build head-frame coils (mandible carried about the hinge), then head motion, noise and gaps."""
    rng_units, rng_head, rng_noise, rng_gap, rng_misc = (
        np.random.default_rng(s) for s in np.random.SeedSequence(sp.seed).spawn(5))
    n = sp.n_frames
    t = np.arange(n) / sp.sample_rate
    jaw_deg, art = _articulation(rng_units, t, sp.duration_s, sp.jaw_max_deg)
    theta = np.radians(jaw_deg)
    hinge = np.asarray(sp.hinge_mm)
    lateral = 0.4 + _sines(rng_misc, t, 1, 0.1, 3.0, 1.1)[:, 0]  # |x| <= 1.5 mm
    pos = np.empty((n, len(COILS), 3))
    ori = np.empty_like(pos)

    phi = np.radians([TONGUE_COIL_PARAM_DEG[c] for c in COILS[:3]])
    tpos, tnorm, tangent = _tongue_surface(phi, art, lateral)
    binormal = _unit(np.cross(tangent, tnorm))  # ≈ +x: the glue tilt stays perpendicular to the surface
    tilt = np.radians(_GLUE_TILT_DEG)
    pos[:, :3] = tpos
    ori[:, :3] = np.cos(tilt)[:, None] * tnorm + np.sin(tilt)[:, None] * binormal

    closure, protrusion = art[:, 3:4], art[:, 4:5]
    pos[:, _JAW] = _JAW_COIL
    ori[:, _JAW] = _unit(_JAW_AXIS)
    pos[:, _LL] = _LOWER_LIP + closure * [0.0, -0.5, 5.0] + protrusion * [0.0, -3.0, 0.0]
    ori[:, _LL] = _rotation_x(np.radians(8.0) * closure[:, 0], _unit(_LL_AXIS))
    mandible = [*_TONGUE, _JAW, _LL]  # carried by the jaw about the hinge
    pos[:, mandible] = _jaw_rotate(pos[:, mandible], theta, hinge)
    ori[:, mandible] = _jaw_rotate(ori[:, mandible], theta, None)
    pos[:, _UL] = _UPPER_LIP + closure * [0.0, 0.0, -1.5] + protrusion * [0.0, -3.0, 0.5]
    ori[:, _UL] = _rotation_x(np.radians(-6.0) * protrusion[:, 0], _unit(_UL_AXIS))
    pos[:, 6:] = _REF_POS
    ori[:, 6:] = _unit(_REF_AXIS)

    if sp.head_motion:
        rot = _rodrigues(np.radians(_sines(rng_head, t, 3, 0.05, 0.8, sp.head_rotation_max_deg / np.sqrt(3))))
        trans = _sines(rng_head, t, 3, 0.05, 0.8, sp.head_translation_max_mm / np.sqrt(3))
    else:
        rot, trans = np.broadcast_to(np.eye(3), (n, 3, 3)).copy(), np.zeros((n, 3))
    rot_t = rot.transpose(0, 2, 1)
    world = pos @ rot_t
    world += trans[:, None]
    world_ori = ori @ rot_t
    if sp.noise_mm > 0:
        world += rng_noise.normal(0.0, sp.noise_mm, world.shape)
    if sp.orientation_noise_deg > 0:
        world_ori = _unit(world_ori + rng_noise.normal(0.0, np.radians(sp.orientation_noise_deg), world.shape))
    gaps = np.zeros((n, len(COILS)), dtype=bool)
    if sp.dropouts and n >= 20:
        n_gaps = max(2, round(sp.duration_s / 3.0))
        for c in _TONGUE:
            length = rng_gap.integers(2, max(3, min(int(0.15 * sp.sample_rate), n // 10)), n_gaps)
            first = rng_gap.integers(1, n - length - 1)
            mark = np.zeros(n + 1, dtype=int)
            np.add.at(mark, first, 1)
            np.add.at(mark, first + length, -1)
            gaps[:, c] = np.cumsum(mark[:n]) > 0
        world[gaps] = np.nan
        world_ori[gaps] = np.nan

    palate = np.column_stack([np.zeros(len(_PALATE_YZ)), _PALATE_YZ])
    truth = GroundTruth(COILS, t, pos, ori, rot, trans, jaw_deg, hinge, np.array([1.0, 0.0, 0.0]),
                        {k: art[:, i] for i, k in enumerate(_ART)}, lateral, palate, gaps, sp)
    rec = Recording(COILS, t, world, world_ori, ~gaps, sp.sample_rate, source="synthetic",
                    meta={"synthetic": True, "seed": sp.seed, "units": "mm", "name": "synthetic"})
    return rec, truth


def _speaker(speaker: SyntheticSpeaker | None, overrides: dict) -> SyntheticSpeaker:
    return dataclasses.replace(speaker or SyntheticSpeaker(), **overrides)


def synthetic_speaker(speaker: SyntheticSpeaker | None = None, **overrides) -> tuple[Recording, GroundTruth]:
    """The synthetic Recording and the GroundTruth it was made from (fields of SyntheticSpeaker as overrides)."""
    return _generate(_speaker(speaker, overrides))


def synthetic_recording(speaker: SyntheticSpeaker | None = None, **overrides) -> Recording:
    """A synthetic Recording (source ``"synthetic"``, mm, canonical axes, with head motion)."""
    return _generate(_speaker(speaker, overrides))[0]


def synthetic_ground_truth(speaker: SyntheticSpeaker | None = None, **overrides) -> GroundTruth:
    """The GroundTruth of :func:`synthetic_recording` for the same parameters."""
    return _generate(_speaker(speaker, overrides))[1]


# ---- audio ----------------------------------------------------------------------------------------


