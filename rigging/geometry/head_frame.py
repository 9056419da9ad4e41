"""Head correction before rigging: one function for every place a rig is made (no bpy).

:func:`correct_for_rig` takes a recording and the rig's role map and head
reference coils and, when they allow it, runs the processing pipeline
(:func:`~ema_rig.ema_bvh.processing.process`): per-frame head correction on the
reference coils, then alignment to the occlusal frame when a front point (the
upper incisor) and a left and a right point are among them.  It reports what
was done and the residual of the reference coils (mm) in a :class:`HeadCorrection`.

Reference coils are the spec's ``references`` plus the ``upper_incisor`` role,
restricted to coils that are valid somewhere.  Midsagittal (2-D) data need two
of them, 3-D data three; 3-D data with only two references whose coils carry
axes (5-DOF sensors on head-correction glasses, as in the AG501 sample) get a
third and fourth point 20 mm along each reference coil's axis, which a rigid
head carries as it carries the coils themselves.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import numpy as np

from ...ema_bvh.processing import process
from ...ema_bvh.recording import Recording
from .roles import coil_key

__all__ = ["AXIS_POINT_MM", "HeadCorrection", "already_corrected", "correct_for_rig", "reference_coils"]

#: Distance along a reference coil's axis of the extra point made for 2-reference 3-D data (mm).
AXIS_POINT_MM = 20.0
_FRONT = ("ui", "ref", "upperincisor", "upperincisors", "upperteeth", "maxilla")
_LEFT = ("headleft", "hl", "lm", "leftmastoid", "mastoidleft", "leftear", "le", "lma")
_RIGHT = ("headright", "hr", "rm", "rightmastoid", "mastoidright", "rightear", "re", "rma")


@dataclasses.dataclass
class HeadCorrection:
    """What :func:`correct_for_rig` did."""

    applied: bool
    references: tuple[str, ...] = ()  # reference coils used
    axis_points: tuple[str, ...] = ()  # references that also gave a point along their axis
    occlusal: tuple[str, str, str] | None = None  # (front, left, right) of the occlusal alignment
    residual_median_mm: float | None = None  # per-frame RMS of the references after correction: median
    residual_max_mm: float | None = None  # … and maximum
    invalid_frames: int = 0  # frames without enough valid references (now invalid)
    message: str = ""

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()}


def already_corrected(rec: Recording) -> bool:
    """True when ``rec``'s processing log has a head correction."""
    return any(isinstance(s, Mapping) and s.get("step") == "head_correct" for s in rec.meta.get("processing", []))


def reference_coils(rec: Recording, roles: Mapping[str, str], references: Sequence[str]) -> list[str]:
    """The head references to use: ``references`` plus the upper-incisor role, valid somewhere, recording order."""
    wanted = set(references)
    if "upper_incisor" in roles:
        wanted.add(roles["upper_incisor"])
    return [c for c in rec.coils if c in wanted and rec.valid[:, rec.index(c)].any()]


def _occlusal(refs: Sequence[str], roles: Mapping[str, str]) -> tuple[str, str, str] | None:
    front = roles.get("upper_incisor") if roles.get("upper_incisor") in refs else None
    front = front or next((c for c in refs if coil_key(c) in _FRONT), None)
    left = next((c for c in refs if coil_key(c) in _LEFT), None)
    right = next((c for c in refs if coil_key(c) in _RIGHT), None)
    if front and left and right and len({front, left, right}) == 3:
        return front, left, right
    return None


def _with_axis_points(rec: Recording, refs: list[str]) -> tuple[Recording, list[str]]:
    """``rec`` with a coil ``<ref> axis`` 20 mm along each reference's axis (same validity)."""
    idx = [rec.index(c) for c in refs]
    ori = rec.orientations[:, idx]
    extra = rec.positions[:, idx] + AXIS_POINT_MM * ori
    ok = rec.valid[:, idx] & np.isfinite(extra).all(axis=-1)
    names = [f"{c} axis" for c in refs]
    out = Recording(coils=(*rec.coils, *names), times=rec.times,
                    positions=np.concatenate([rec.positions, extra], axis=1),
                    orientations=np.concatenate([rec.orientations, ori], axis=1),
                    valid=np.concatenate([rec.valid, ok], axis=1), sample_rate=rec.sample_rate,
                    source=rec.source, meta={k: v for k, v in rec.meta.items() if k != "extra"})
    return out, names


def correct_for_rig(rec: Recording, roles: Mapping[str, str], references: Sequence[str], *,
                    enabled: bool = True) -> tuple[Recording, HeadCorrection]:
    """``rec`` head-corrected (and occlusal-aligned when possible) for a rig, and what was done.

    Returns ``rec`` itself when nothing is done: correction off, already done,
    or too few reference coils (the report says which).
    """
    if not enabled:
        return rec, HeadCorrection(False, message="head correction off: raw positions")
    if already_corrected(rec):
        return rec, HeadCorrection(False, message="already head-corrected")
    refs = reference_coils(rec, roles, references)
    with np.errstate(all="ignore"):
        x = rec.positions[..., 0][rec.valid]
    planar = rec.dimensions == 2 or (x.size > 0 and float(np.ptp(x)) < 1e-6)  # midsagittal: x constant
    need = 2 if rec.dimensions == 2 else 3
    work, axis_names, axis_refs = rec, [], ()
    if not planar and len(refs) == 2 and rec.orientations is not None:
        work, axis_names = _with_axis_points(rec, refs)
        axis_refs = tuple(refs)
    used = refs + axis_names
    if len(used) < need:
        what = ", ".join(refs) if refs else "none"
        return rec, HeadCorrection(False, tuple(refs), message=f"no head correction: {len(refs)} head reference "
                                   f"coil(s) ({what}); {need} are needed for {rec.dimensions}-D data")
    occ = None if planar else _occlusal(refs, roles)
    out = process(work, head_correct=used, occlusal=list(occ) if occ else None, continuity=False)
    if axis_names:
        meta = out.meta
        out = out.select([c for c in out.coils if c not in axis_names])
        out.meta["processing"] = meta.get("processing", [])
    step = next(s for s in out.meta["processing"] if s.get("step") == "head_correct")
    res = step.get("residual_rms_mm", {})
    hc = HeadCorrection(True, tuple(refs), axis_refs, occ, res.get("median"), res.get("max"),
                        int(step.get("invalid_frames", 0)))
    first = f"head-corrected on {', '.join(refs)}"
    if axis_refs:
        first += f" (and points {AXIS_POINT_MM:g} mm along their axes)"
    parts = [first]
    if hc.residual_median_mm is not None:
        parts.append(f"reference residual median {hc.residual_median_mm:.2f} mm, max {hc.residual_max_mm:.2f} mm")
    if hc.invalid_frames:
        parts.append(f"{hc.invalid_frames} frames without enough valid references made invalid")
    if planar:
        parts.append("midsagittal data: corrected in the y-z plane, no occlusal alignment")
    else:
        parts.append(f"aligned to the occlusal frame of {', '.join(occ)}" if occ else
                     "no occlusal points (front, left, right) among the references: axes kept")
    hc.message = "; ".join(parts)
    out.meta["head_correction"] = hc.message
    return out, hc
