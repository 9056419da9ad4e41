"""Carstens AG500 amplitude model as in TAPADM ``calcamps.m`` (docs/formats.md, *AG500 amplitudes*).

Six transmitter coils sit on a sphere of radius ``RK = 0.3375`` m around the TAPAD
origin; each is a point dipole.  For a sensor at position ``p`` (mm) with unit coil
axis ``o``, both in the Carstens *Autokal* (``.pos`` file) frame, TAPADM computes
transmitter ``i``'s amplitude in these steps:

1. Autokal → TAPAD: ``p_T = 0.001 · AT · p`` (metres) and ``o_T = AT · o``.
2. Transmitter frame: ``z_i = m_i``, ``y_i = normalise(c_i × m_i)``,
   ``x_i = normalise(y_i × z_i)``; the sensor enters it as ``R_i (p_T − RK c_i)``
   and ``R_i o_T`` (``R_i`` has rows x_i, y_i, z_i).
3. Dipole field (``kohlrausch.m``) in local spherical coordinates:
   ``H = ρ⁻³ (2 sin θ_l ê_r + cos θ_l ê_t)``, i.e. ``H = (3 (m·r̂) r̂ − m) / ρ³``.
4. Amplitude ``A_i = k_i · (H · o)`` with ``k_i = CF_i s_i / H0``,
   ``s = (+1, −1, −1, +1, +1, −1)`` and ``H0`` = T1's field at the TAPAD origin
   projected on T1's axis (TAPAD +x), so a sensor there aligned with T1 reads 1.

Steps 2-3 only rotate both vectors by the same orthogonal ``R_i`` (and AT is
orthogonal too), so the dot product is unchanged: this module evaluates the
identical number directly in Autokal millimetres, with the transmitters mapped
there once (``t_i = 1000 · ATᵀ RK c_i`` mm, ``μ_i = ATᵀ m_i``).  The test suite
checks this against a literal step-by-step transcription.
"""

from __future__ import annotations

import numpy as np

from .errors import SettingsError

__all__ = [
    "AT",
    "RK_M",
    "SIGNS",
    "TRANSMITTER_AXES_TAPAD",
    "TRANSMITTER_POSITIONS_TAPAD",
    "TRANSMITTER_AXES",
    "TRANSMITTER_POSITIONS_MM",
    "H0",
    "SYSTEM",
    "forward_amplitudes",
    "forward_jacobian",
    "normalize_angles",
    "scale_factors",
]

#: Transmitter mounting radius (TAPAD frame, metres), ``private/trans2local.m``.
RK_M = 0.3375
#: ``SYSTEM`` constant of trans2local.m: −1 for "new" AG500 systems (the active setting).
SYSTEM = -1.0
_R2 = 1.0 / np.sqrt(2.0)
#: Transmitter positions ``c_i`` (units of RK) and axes ``m_i`` in the TAPAD frame, T1 … T6.
TRANSMITTER_POSITIONS_TAPAD = np.array(
    [[0, 0, -1], [0, -1, 0], [-1, 0, 0], [0, 0, 1], [0, 1, 0], [1, 0, 0]], dtype=np.float64
)
TRANSMITTER_AXES_TAPAD = np.array(
    [[1, 0, 0], [_R2, _R2, 0], [0, 1, 0], [0, _R2, _R2], [0, 0, 1], [SYSTEM * _R2, 0, _R2]]
)
#: Sign pattern of the default calibration factors (``calcamps.m``).
SIGNS = np.array([1.0, -1.0, -1.0, 1.0, 1.0, -1.0])
#: Autokal → TAPAD rotation (``private/rotat.m``): ``tapad = AT @ autokal``.
AT = np.array(
    [[-1 / np.sqrt(3), -_R2, -1 / np.sqrt(6)],
     [1 / np.sqrt(3), -_R2, 1 / np.sqrt(6)],
     [-1 / np.sqrt(3), 0.0, 2 / np.sqrt(6)]]
)
#: Transmitters in the Autokal frame: positions (mm) and unit axes.
TRANSMITTER_POSITIONS_MM = 1000.0 * RK_M * TRANSMITTER_POSITIONS_TAPAD @ AT
TRANSMITTER_AXES = TRANSMITTER_AXES_TAPAD @ AT


def _dipole_field(d: np.ndarray, m: np.ndarray) -> np.ndarray:
    """Point-dipole field ``(3 (m·d) d / ρ² − m) / ρ³`` at offsets ``d`` (…, 3) from a coil with axis ``m``."""
    r2 = np.sum(d * d, axis=-1, keepdims=True)
    md = np.sum(d * m, axis=-1, keepdims=True)
    return (3.0 * md * d / r2 - m) / (r2 * np.sqrt(r2))


#: T1's field at the TAPAD origin projected on T1's axis (TAPAD +x), 1/m³; equals −1/RK³.
H0 = float(_dipole_field(-RK_M * TRANSMITTER_POSITIONS_TAPAD[0], TRANSMITTER_AXES_TAPAD[0]) @ [1.0, 0.0, 0.0])
#: ``k_i`` for distances in mm instead of m: ρ⁻³ grows by 1e9, so ``k_mm = s_i · 1e9 / H0 = −s_i RK_mm³``.
_K_MM = SIGNS * 1e9 / H0


def scale_factors(calibration: np.ndarray | None = None) -> np.ndarray:
    """``k_i = CF_i s_i / H0`` for mm distances: ``(6,)`` or ``(…, 6)`` for a ``(…, 6)`` calibration."""
    if calibration is None:
        return _K_MM.copy()
    cal = np.asarray(calibration, dtype=np.float64)
    if cal.shape[-1:] != (6,):
        raise SettingsError(f"calibration factors must have shape (6,) or (C, 6), got {cal.shape}")
    return cal * _K_MM


_T3 = TRANSMITTER_POSITIONS_MM.T[:, :, None]  # (3, 6, 1)
_M3 = TRANSMITTER_AXES.T[:, :, None]
_MT = np.ascontiguousarray(TRANSMITTER_AXES)  # (6, 3): rows μ_i
_TT = np.ascontiguousarray(TRANSMITTER_POSITIONS_MM)
_MD0 = np.sum(TRANSMITTER_AXES * TRANSMITTER_POSITIONS_MM, axis=1)[:, None]  # μ_i · t_i
_TT2 = np.sum(TRANSMITTER_POSITIONS_MM**2, axis=1)[:, None]


def model_terms(p: np.ndarray, o: np.ndarray, k: np.ndarray, jacobian: bool):
    """Amplitudes ``(6, N)`` and optionally dA/dp, dA/do ``(3, 6, N)``; inputs ``p, o`` (3, N), ``k`` (6, N|1).

    Samples run along the last (contiguous) axis so that each numpy call works
    on long rows; with ``d = p − t_i`` the dot products are expanded
    (``μ·d = μ·p − μ·t``, …) into small matrix products.
    """
    md = _MT @ p - _MD0  # μ_i · d
    mo = _MT @ o  # μ_i · o
    do = np.sum(p * o, axis=0) - _TT @ o  # d · o
    ir2 = 1.0 / (np.sum(p * p, axis=0) - 2.0 * (_TT @ p) + _TT2)
    kg = k * ir2 * np.sqrt(ir2)  # k / ρ³
    c = 3.0 * md * ir2  # field g = (c d − μ) / ρ³
    amps = kg * (c * do - mo)
    if not jacobian:
        return amps, None, None
    d = p[:, None, :] - _T3
    # grad_d of (3 (μ·d)(d·o)/ρ⁵ − (μ·o)/ρ³) = 3/ρ⁵ (do μ + md o + (mo − 5 md do / ρ²) d)
    jp = (3.0 * kg * ir2) * (do * _M3 + md * o[:, None, :] + (mo - 5.0 * md * do * ir2) * d)
    jo = kg * (c * d - _M3)
    return amps, jp, jo


def _prepare(positions_mm, axes, calibration):
    p = np.asarray(positions_mm, dtype=np.float64)
    o = np.asarray(axes, dtype=np.float64)
    if p.shape[-1:] != (3,) or o.shape[-1:] != (3,):
        raise SettingsError(f"positions and axes must have shape (..., 3), got {p.shape} and {o.shape}")
    k = scale_factors(calibration)
    shape = np.broadcast_shapes(p.shape[:-1], o.shape[:-1], k.shape[:-1])
    k = np.broadcast_to(k, (*shape, 6)).reshape(-1, 6)
    p = np.broadcast_to(p, (*shape, 3)).reshape(-1, 3)
    o = np.broadcast_to(o, (*shape, 3)).reshape(-1, 3)
    return p, o, k, shape


def forward_amplitudes(
    positions_mm: np.ndarray, axes: np.ndarray, calibration: np.ndarray | None = None
) -> np.ndarray:
    """Modelled amplitudes ``(..., 6)`` of sensors at ``positions_mm`` (..., 3) with unit ``axes`` (..., 3).

    Both in the Autokal (``.pos``) frame.  ``calibration``: optional factors
    ``CF_i`` of shape (6,) or broadcastable ``(..., 6)`` (e.g. (C, 6) per channel),
    multiplied into the default ``s_i / H0``.  Unitless, 1 for a sensor at the
    origin aligned with T1.
    """
    p, o, k, shape = _prepare(positions_mm, axes, calibration)
    with np.errstate(divide="ignore", invalid="ignore"):
        amps, _, _ = model_terms(p.T, o.T, k.T, jacobian=False)
    return amps.T.reshape(*shape, 6)


def _angle_derivatives(o: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """do/dphi and do/dtheta (per radian) of ``o = (cθ cφ, cθ sφ, sθ)`` at the angles of unit ``o``."""
    phi = np.arctan2(o[:, 1], o[:, 0])
    theta = np.arcsin(np.clip(o[:, 2], -1.0, 1.0))
    cp, sp, ct, st = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
    dphi = np.stack([-ct * sp, ct * cp, np.zeros_like(cp)], axis=-1)
    dtheta = np.stack([-st * cp, -st * sp, ct], axis=-1)
    return dphi, dtheta


def forward_jacobian(
    positions_mm: np.ndarray, axes: np.ndarray, calibration: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Amplitudes ``(..., 6)`` and their analytic Jacobian ``(..., 6, 5)``.

    Columns: d/dx, d/dy, d/dz per mm, then d/dphi, d/dtheta per **degree**, where
    (phi, theta) are the Carstens angles of ``axes`` (azimuth, elevation, see
    :func:`~.axes.axis_to_phi_theta`).  Same frame and calibration as
    :func:`forward_amplitudes`.
    """
    p, o, k, shape = _prepare(positions_mm, axes, calibration)
    with np.errstate(divide="ignore", invalid="ignore"):
        o = o / np.linalg.norm(o, axis=-1, keepdims=True)
        amps, jp, jo = model_terms(p.T, o.T, k.T, jacobian=True)
        dphi, dtheta = _angle_derivatives(o)
    deg = np.pi / 180.0
    ja = np.einsum("jin,nj->in", jo, dphi) * deg
    jb = np.einsum("jin,nj->in", jo, dtheta) * deg
    jac = np.concatenate([jp, ja[None], jb[None]]).transpose(2, 1, 0)  # (N, 6, 5)
    return amps.T.reshape(*shape, 6), jac.reshape(*shape, 6, 5)


def normalize_angles(phi_deg: np.ndarray, theta_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Carstens angles of the same (signed) axis with phi in (−180, 180] and theta in [−90, 90] (degrees).

    Like TAPADM ``normalizeangles.m``: phi is shifted by multiples of 360 and a
    theta beyond ±90 is folded by recomputing both angles from the unit vector
    (``cart2sph``).  The vector itself is kept, because the AG500 amplitudes are
    odd in the axis (``o`` and ``−o`` give amplitudes of opposite sign).
    """
    phi = np.radians(np.asarray(phi_deg, dtype=np.float64))
    theta = np.radians(np.asarray(theta_deg, dtype=np.float64))
    x, y, z = np.cos(theta) * np.cos(phi), np.cos(theta) * np.sin(phi), np.sin(theta)
    out_phi = np.degrees(np.arctan2(y, x))
    out_phi = np.where(out_phi <= -180.0, out_phi + 360.0, out_phi)
    out_theta = np.degrees(np.arcsin(np.clip(z, -1.0, 1.0)))
    return out_phi, out_theta
