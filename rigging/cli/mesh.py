"""``ema-rig mesh …``: prepare (clean + decimate), from-volume (MRI mask → mesh), palate, register-maxilla.

Registered by :func:`add_mesh` in :data:`ema_rig.rigging.cli.SUBCOMMANDS`.  Reports
print one ``key: value`` line each; errors (ValueError/EmaFormatError) are
turned into one-line messages by the ``ema-rig`` main.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from ...ema_bvh.errors import SettingsError

__all__ = ["add_mesh"]


def _print_report(report: dict[str, Any]) -> None:
    for key, value in report.items():
        if isinstance(value, float):
            value = f"{value:.4g}"
        elif isinstance(value, tuple | list):
            value = ",".join(f"{v:g}" if isinstance(v, float) else str(v) for v in value)
        print(f"{key}: {value}")


def _units(text: str | None) -> str | float | None:
    if text is None:
        return None
    try:
        return float(text)
    except ValueError:
        return text


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.replace(";", ",").split(","))
    except ValueError:
        raise SettingsError(f"{what} must be {n} comma-separated numbers, got {text!r}") from None
    if len(vals) != n:
        raise SettingsError(f"{what} must be {n} comma-separated numbers, got {text!r}")
    return vals


def _prepare(args: argparse.Namespace) -> int:
    from ..mesh.prep import prepare_mesh, save_mesh

    prepared = prepare_mesh(args.input, args.target_vertices, units=_units(args.units), axes=args.axes,
                            min_part_fraction=args.min_part_fraction)
    save_mesh(args.output, prepared.vertices, prepared.faces, units=_units(args.out_units) or "mm")
    _print_report({"output": str(args.output), **prepared.report})
    return 0


def _from_volume(args: argparse.Namespace) -> int:
    from ..mesh.prep import save_mesh
    from ..mesh.volume import load_volume, mesh_from_volume

    spacing = None if args.spacing is None else _floats(args.spacing, 3, "--spacing")
    vol = load_volume(args.input, spacing)
    edge = None if args.edge is not None and args.edge <= 0 else args.edge
    result = mesh_from_volume(vol.data, vol.spacing_mm, args.level, target_edge_mm=edge,
                              smooth_iterations=args.smooth, label=args.label,
                              affine=vol.affine if args.world else None)
    save_mesh(args.output, result.vertices, result.faces)
    _print_report({"output": str(args.output), **result.report})
    return 0


def _palate(args: argparse.Namespace) -> int:
    from ...ema_bvh.readers import read_recording
    from ..geometry.roles import parse_roles
    from ..mesh.palate import palate_contour, save_contour

    rec = read_recording(args.input, layout=args.layout)
    coils = None if args.roles is None else parse_roles(args.roles)
    trace: Any = args.trace
    if trace is not None and Path(trace).is_file():
        trace = read_recording(trace, layout=args.layout)
    contour = palate_contour(rec, coils, trace=trace, n_points=args.n_points)
    save_contour(args.output, contour)
    _print_report({"output": str(args.output), "points": len(contour), "x_mm": float(contour[0, 0]),
                   "y_range_mm": (float(contour[0, 1]), float(contour[-1, 1])),
                   "z_max_mm": float(contour[:, 2].max())})
    return 0


def _register_maxilla(args: argparse.Namespace) -> int:
    from ...ema_bvh.atomic import atomic_write
    from ..mesh.io import load_mesh
    from ..mesh.palate import load_contour
    from ..mesh.prep import save_mesh
    from ..mesh.registration import apply_matrix, register_maxilla_to_palate_contour, turn_warning

    v, f = load_mesh(args.maxilla, units=_units(args.units), axes=args.axes)
    contour = load_contour(args.contour)
    landmarks = None
    if args.incisor is not None:
        landmarks = (np.array([_floats(args.incisor[0], 3, "--incisor MESH_POINT")]),
                     np.array([_floats(args.incisor[1], 3, "--incisor EMA_POINT")]))
    reg = register_maxilla_to_palate_contour((v, f), contour, planar=not args.full_6dof, landmarks=landmarks,
                                             midline_x=args.midline_x, trim=args.trim)
    if args.output is not None:
        save_mesh(args.output, apply_matrix(reg.matrix, v), f)
    if args.matrix is not None:
        with atomic_write(args.matrix, "w") as fh:
            np.savetxt(fh, reg.matrix, fmt="%.9f", header="maxilla -> EMA, 4x4, mm")
    _print_report({"rms_mm": reg.rms_mm, "rotation_deg": reg.rotation_deg, "iterations": reg.iterations,
                   "inlier_fraction": reg.inlier_fraction})
    for row in reg.matrix:
        print("matrix: " + " ".join(f"{x:.6f}" for x in row))
    warning = turn_warning(reg)
    if warning:
        print(f"ema-rig: warning: {warning}", file=sys.stderr)
    return 0


def add_mesh(subparsers: argparse._SubParsersAction) -> None:
    """Add ``mesh`` with its actions to an ``ema-rig`` subparsers object."""
    mesh = subparsers.add_parser("mesh", help="prepare anatomical meshes, mesh MRI volumes, palate contours")
    actions = mesh.add_subparsers(dest="action", required=True, metavar="ACTION")

    prep = actions.add_parser("prepare", help="clean and decimate a mesh; print an error report")
    prep.add_argument("input", help="mesh file (PLY, OBJ, STL, OFF, GLB)")
    prep.add_argument("output", help="output mesh (.ply, .obj, .stl, .off), millimetres, canonical axes")
    prep.add_argument("--target-vertices", type=int, default=None, help="vertex budget (default: clean only)")
    prep.add_argument("--units", default=None, help="input units m, cm, mm or mm per unit (default: detect)")
    prep.add_argument("--axes", default=None, help="input axes preset: canonical, artisynth, artimate")
    prep.add_argument("--out-units", default="mm", help="output units (default mm)")
    prep.add_argument("--min-part-fraction", type=float, default=0.01,
                      help="drop parts with less area than this share of the largest (default 0.01; 1 = largest only)")
    prep.set_defaults(func=_prepare)

    vol = actions.add_parser("from-volume", help="segmented MRI volume (.npy, .nii, .nii.gz) to a closed mesh")
    vol.add_argument("input", help="mask or label volume")
    vol.add_argument("output", help="output mesh (.ply, .obj, .stl, .off)")
    vol.add_argument("--spacing", default=None, help="voxel size X,Y,Z in mm (required for .npy)")
    vol.add_argument("--level", type=float, default=0.5, help="iso level for continuous volumes (default 0.5)")
    vol.add_argument("--label", type=int, default=None, help="label value to mesh in a label volume")
    vol.add_argument("--edge", type=float, default=2.0, help="target edge length in mm (default 2; 0 = no remesh)")
    vol.add_argument("--smooth", type=int, default=10, help="Taubin smoothing steps (default 10)")
    vol.add_argument("--world", action="store_true",
                     help="NIfTI: place the mesh with the header affine (RAS mapped to canonical axes)")
    vol.set_defaults(func=_from_volume)

    pal = actions.add_parser("palate", help="palate contour from a recording (tongue hull or a palate trace)")
    pal.add_argument("input", help="EMA recording (head-corrected)")
    pal.add_argument("output", help="contour file (.ply or .csv)")
    pal.add_argument("--layout", default=None, help="EST channel layout (mngu0, mocha, …)")
    pal.add_argument("--roles", default=None, help="role map or preset naming the tongue coils")
    pal.add_argument("--trace", default=None, help="palate trace: a coil of the recording or a trace recording file")
    pal.add_argument("--n-points", type=int, default=None, help="resample to N points by arc length")
    pal.set_defaults(func=_palate)

    reg = actions.add_parser("register-maxilla", help="fit a maxilla mesh onto an EMA palate contour")
    reg.add_argument("maxilla", help="maxilla mesh")
    reg.add_argument("contour", help="palate contour (.csv or .ply, EMA frame, mm)")
    reg.add_argument("-o", "--output", default=None, help="write the moved maxilla here")
    reg.add_argument("--matrix", default=None, help="write the 4x4 maxilla→EMA matrix (text)")
    reg.add_argument("--units", default=None, help="maxilla units (default: detect)")
    reg.add_argument("--axes", default=None, help="maxilla axes preset (e.g. artisynth)")
    reg.add_argument("--midline-x", type=float, default=None, help="maxilla midsagittal x (default: estimated)")
    reg.add_argument("--incisor", nargs=2, metavar=("MESH_XYZ", "EMA_XYZ"), default=None,
                     help="incisal point on the mesh and the upper-incisor coil, each X,Y,Z mm")
    reg.add_argument("--trim", type=float, default=0.1, help="share of worst matches dropped (default 0.1)")
    reg.add_argument("--full-6dof", action="store_true", help="fit all 6 degrees of freedom (default: in-plane)")
    reg.set_defaults(func=_register_maxilla)
