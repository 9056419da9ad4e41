"""What the commands that read a recording share: its flags, the rig settings from them, reading, messages.

``build``, ``evaluate``, ``export`` and ``render`` take the same input and
:class:`..plan.spec.RigSpec` flags; they are defined here once.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import traceback
from pathlib import Path
from typing import Any

from ...ema_bvh.errors import MissingPackageError, SettingsError, failure_line, is_reported
from ..plan.spec import RigSpec

__all__ = ["LAYOUTS", "NO_BPY", "add_spec_flags", "failure_message", "missing_module", "parse_axes", "parse_units",
           "print_head_correction", "read_input", "spec_from_args"]

_PARTS = ("tongue", "maxilla", "mandible")
LAYOUTS = ("mngu0", "mocha", "artk", "generic")
NO_BPY = ("needs Blender's bpy module: pip install 'ema-rig[blender]', or run it inside Blender: "
           "blender -b --python <ema_rig>/rigging/cli/batch.py -- {command} …")


def failure_message(exc: BaseException, source: object | None = None) -> str:
    """The ``ema-rig: error: …`` line for ``exc`` (naming ``source`` when the message does not); for a bug
    (:func:`~ema_rig.ema_bvh.errors.is_reported` False) its traceback is printed to stderr first."""
    if not is_reported(exc):
        traceback.print_exception(exc, file=sys.stderr)
    line = failure_line(exc)
    if source is not None and str(source) not in line:
        line = f"{source}: {line}"
    return "ema-rig: error: " + line


def missing_module(exc: ImportError, command: str) -> MissingPackageError:
    """A one-line error for a package this Python lacks (Blender's own Python has no scipy, for one)."""
    name = exc.name or str(exc)
    return MissingPackageError(f"ema-rig {command} needs the Python package {name!r}, which is not installed here"
                        f" (inside Blender: install it into Blender's Python, or use pip's bpy module)")


def parse_units(text: str) -> str | float:
    """``m``, ``cm``, ``mm`` or a number of mm per file unit (for ``--<mesh>-units``)."""
    t = text.strip().lower()
    if t in ("m", "cm", "mm"):
        return t
    try:
        value = float(t)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected m, cm, mm or mm per unit") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r}: mm per unit must be positive")
    return value


def parse_axes(text: str) -> str | tuple[tuple[float, ...], ...]:
    """An axes preset name (canonical, artisynth, artimate) or nine numbers, row by row (file → canonical)."""
    from ..geometry.axes import AXES_PRESETS

    t = text.strip().lower()
    if t in AXES_PRESETS:
        return t
    parts = [p for p in re.split(r"[,;\s]+", t) if p]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != 9:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected a preset ({', '.join(sorted(AXES_PRESETS))}) or 9 numbers (3x3 rows)")
    return tuple(tuple(values[i:i + 3]) for i in range(0, 9, 3))


def _hinge(text: str) -> tuple[float, float, float]:
    parts = [p for p in re.split(r"[,;\s]+", text.strip()) if p]
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"{text!r}: expected x,y,z in mm")
    return values  # type: ignore[return-value]


def add_spec_flags(p: argparse.ArgumentParser) -> None:
    """The RigSpec flags of ``build`` (every one optional)."""
    roles = p.add_mutually_exclusive_group()
    roles.add_argument("--roles", metavar="MAP",
                       help="role=coil pairs (T1=tt,T2=tb,T3=td,jaw=li …; two or more tongue coils tip → back, "
                            "T4=… behind the dorsum) or a preset name "
                            "(mngu0, mocha, ag501-reidy, synthetic); default: from the coil names")
    roles.add_argument("--roles-file", metavar="F.toml", help="TOML role file ([roles] role = \"coil\", "
                       "optional preset and references)")
    for part in _PARTS:
        p.add_argument(f"--{part}", metavar="MESH", help=f"{part} mesh file (PLY/OBJ/STL/OFF/glTF); "
                       "default: built-in")
        p.add_argument(f"--{part}-units", type=parse_units, metavar="U",
                       help="m, cm, mm or mm per unit (default: from the mesh size)")
        p.add_argument(f"--{part}-axes", type=parse_axes, metavar="A",
                       help="canonical, artisynth, artimate or 9 numbers (default: canonical)")
        if part != "tongue":
            p.add_argument(f"--{part}-frame", choices=("tongue", "recording"),
                           help=f"'recording': the {part} is registered into the recording's frame (ema-rig "
                                "mesh register-maxilla) and used as it is; 'tongue' (default): it shares the "
                                "tongue mesh's model frame and moves with the tongue's placement")
    p.add_argument("--bind-frame", type=int, metavar="N",
                   help="recording sample (0-based) to bind the rig at (default: nearest the median shape)")
    p.add_argument("--chain-bones", type=int, metavar="N", help="bones in the tongue chain (default 10)")
    p.add_argument("--hinge", type=_hinge, metavar="X,Y,Z", help="jaw hinge in head axes, mm (default: fit)")
    p.add_argument("--root-follows-jaw", action=argparse.BooleanOptionalAction, default=None,
                   help="the tongue root moves with the mandible (default: yes)")
    p.add_argument("--volume-preserve", action=argparse.BooleanOptionalAction, default=None,
                   help="Spline IK preserves the tongue's volume (default: no)")
    p.add_argument("--markers", action=argparse.BooleanOptionalAction, default=None,
                   help="small spheres at the coils (default: yes)")
    p.add_argument("--marker-radius", type=float, metavar="MM", help="coil marker radius, mm (default 1.5)")
    p.add_argument("--tongue-curve", choices=("segments", "single"), help="tongue midline curve(s)")
    p.add_argument("--skin-weights", choices=("arc", "envelope"), help="tongue mesh weighting")
    p.add_argument("--no-collision", dest="collision", action="store_false", default=None,
                   help="let the tongue pass through the maxilla (default: a Geometry Nodes stage keeps it out)")
    p.add_argument("--jaw", dest="jaw_mode", choices=("full", "hinge"),
                   help="full: the mandible rotates about the hinge and translates so its incisor follows the "
                        "jaw coil (default); hinge: rotation about the hinge only")
    p.add_argument("--head-correct", dest="head_correct", action=argparse.BooleanOptionalAction, default=None,
                   help="remove head motion with the head reference coils and align to the occlusal frame "
                        "before rigging, when the recording has them (default: yes)")
    p.add_argument("--leave-out", metavar="ROLE",
                   help="build the rig without hooking this tongue coil (T2, tongue_blade, …); the coil is "
                        "still shown, and evaluate measures how well the mesh predicts it")


def spec_from_args(args: argparse.Namespace, rec: Any) -> RigSpec:
    """The RigSpec for ``rec`` that the parsed ``build`` flags describe (unset flags: defaults)."""
    from ..geometry.roles import REFERENCE_PRESETS, load_references_toml, load_roles_toml, parse_roles

    fields: dict[str, Any] = {}
    if args.roles:
        fields["roles"] = parse_roles(args.roles)
        preset = args.roles.strip().lower()
        if preset in REFERENCE_PRESETS:  # a preset brings its head reference coils
            fields["references"] = tuple(c for c in REFERENCE_PRESETS[preset] if c in rec.coils)
    elif args.roles_file:
        fields["roles"] = load_roles_toml(args.roles_file)
        refs = load_references_toml(args.roles_file)
        if refs is not None:
            fields["references"] = refs
    for part in _PARTS:
        mesh = getattr(args, part)
        if mesh:
            if not Path(mesh).is_file():
                raise SettingsError(f"{mesh}: no such {part} mesh file")
            fields[f"{part}_mesh"] = os.path.abspath(mesh)
        for key in ("units", "axes", "frame"):
            value = getattr(args, f"{part}_{key}", None)
            if value is not None:
                fields[f"{part}_{key}"] = value
    simple = {"bind_frame": "bind_frame", "chain_bones": "chain_bones", "hinge": "hinge_mm",
              "root_follows_jaw": "root_follows_jaw", "volume_preserve": "volume_preserve",
              "markers": "markers", "marker_radius": "marker_radius_mm", "tongue_curve": "tongue_curve",
              "skin_weights": "skin_weights", "collision": "collision", "jaw_mode": "jaw",
              "head_correct": "head_correct", "leave_out": "leave_out"}
    for flag, field in simple.items():
        value = getattr(args, flag)
        if value is not None:
            fields[field] = value
    fields.setdefault("name", f"EMA {Path(args.input).stem}")
    return RigSpec.from_recording(rec, **fields)


def read_input(args: argparse.Namespace) -> Any:
    """The Recording named by ``args.input`` (with ``--layout`` and ``--units``), its path kept in ``meta``."""
    from ...ema_bvh.readers import read_recording

    layout = None if args.layout in (None, "auto") else args.layout
    rec = read_recording(args.input, layout=layout, units=args.units)
    rec.meta.setdefault("path", str(args.input))
    return rec


def print_head_correction(rig: Any) -> None:
    """The log lines saying what head correction did before the rig was built, and where the hinge is."""
    hc = getattr(rig, "head_correction", None)
    if hc is not None and hc.message:
        print(f"head correction: {hc.message}", flush=True)
    hinge = getattr(rig, "hinge", None)
    if getattr(rig, "jaw_pivot", None) is not None and hinge is not None:
        where = ", ".join(f"{v:.1f}" for v in hinge.center_mm)
        how = "given" if rig.spec.hinge_mm is not None else f"anatomical default ({hinge.reason})" \
            if hinge.fallback else f"fitted, radius {hinge.radius_mm:.1f} mm, rms {hinge.rms_mm:.2f} mm over {hinge.arc_deg:.1f} deg"
        print(f"jaw hinge: ({where}) mm, {how}; jaw {rig.spec.jaw}", flush=True)
