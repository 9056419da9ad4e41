"""Choosing the bind frame: the sample the rig is built at, and the coil positions there (numpy only)."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ...ema_bvh.errors import SettingsError
from ...ema_bvh.recording import Recording
from .roles import MIN_TONGUE_COILS, tongue_roles

__all__ = ["bind_positions", "choose_bind_frame"]


def _bind_columns(rec: Recording, roles: Mapping[str, str]) -> list[int]:
    tongue = tongue_roles(roles)
    if len(tongue) < MIN_TONGUE_COILS:
        raise SettingsError(f"at least {MIN_TONGUE_COILS} tongue roles are needed to choose a bind frame; "
                         f"roles given: {sorted(roles)}")
    names = [roles[r] for r in tongue] + ([roles["jaw"]] if "jaw" in roles else [])
    return [rec.index(n) for n in names]


def choose_bind_frame(rec: Recording, roles: Mapping[str, str]) -> int:
    """The frame nearest (sum of squared distances, mm²) to the per-coil median configuration.

    Only frames where every tongue coil (and the jaw coil, if it has a role) is
    valid are candidates; the medians are taken over those frames, per coil and
    axis.  Raises ValueError when no frame has all of them valid.
    """
    cols = _bind_columns(rec, roles)
    ok = rec.valid[:, cols].all(axis=1)
    if not ok.any():
        raise SettingsError(f"no frame where all of {[rec.coils[c] for c in cols]} are valid: cannot bind the rig")
    frames = np.flatnonzero(ok)
    pos = rec.positions[frames][:, cols]  # (K, C, 3)
    median = np.median(pos, axis=0)
    cost = ((pos - median) ** 2).sum(axis=(1, 2))
    return int(frames[int(np.argmin(cost))])


def bind_positions(rec: Recording, roles: Mapping[str, str], frame: int) -> dict[str, np.ndarray]:
    """``{role: (3,) position in mm}`` at ``frame`` for every role whose coil is valid there."""
    out: dict[str, np.ndarray] = {}
    for role, coil in roles.items():
        c = rec.index(coil)
        if rec.valid[frame, c]:
            out[role] = rec.positions[frame, c].copy()
    return out
