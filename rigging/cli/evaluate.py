"""``ema-rig evaluate`` and ``ema-rig export``: measure a rig against its coils, or write it as glTF.

INPUT is a recording (rigged on the fly with the same flags as ``ema-rig
build``) or a ``.blend`` saved by ``ema-rig build`` (its rig is used as it is;
``--recording`` picks one when the file holds several).  bpy is imported only
when a command runs.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from ...ema_bvh.errors import EmaError, SettingsError
from .args import NO_BPY, add_spec_flags, missing_module, print_head_correction, read_input, spec_from_args

__all__ = ["add_evaluate", "add_export", "format_result", "rig_from_input"]

#: ``build`` flags that describe the rig; meaningless for a .blend that already holds one.
_SPEC_FLAGS = ("roles", "roles_file", "tongue", "maxilla", "mandible", "tongue_units", "maxilla_units",
               "mandible_units", "tongue_axes", "maxilla_axes", "mandible_axes",
               "maxilla_frame", "mandible_frame", "bind_frame", "chain_bones",
               "hinge", "root_follows_jaw", "volume_preserve", "markers", "marker_radius", "tongue_curve",
               "skin_weights", "collision", "layout", "units", "jaw_mode", "head_correct", "leave_out")


def _need_bpy(command: str) -> None:
    try:
        import bpy  # noqa: F401
    except ImportError:
        raise EmaError(f"ema-rig {command} " + NO_BPY.format(command=command)) from None


def _rig_from_blend(args: argparse.Namespace, command: str = "") -> Any:
    import bpy

    from ..blender.coils import recording_collections, recording_info
    from ..blender.rig import find_rig

    keep = ("leave_out",) if command == "evaluate" else ()  # evaluate rebuilds the rig without the coil
    given = [f"--{f.replace('_', '-')}" for f in _SPEC_FLAGS if f not in keep and getattr(args, f, None) is not None]
    if given:
        raise SettingsError(f"{args.input}: {', '.join(given)} describe a new rig; a .blend input keeps its own rig")
    path = Path(args.input)
    if not path.is_file():
        raise SettingsError(f"{args.input}: no such .blend file")
    result = bpy.ops.wm.open_mainfile(filepath=str(path.resolve()))
    if result != {"FINISHED"}:
        raise EmaError(f"{args.input}: Blender could not open it ({', '.join(result)})")
    rigged = [c for c in recording_collections(bpy.context.scene) if find_rig(c) is not None]
    names = [str(recording_info(c).get("name", c.name)) for c in rigged]
    if not rigged:
        raise SettingsError(f"{args.input}: no rigged recording in this file's active scene (run ema-rig build)")
    if args.recording is None:
        if len(rigged) > 1:
            raise SettingsError(f"{args.input}: several rigged recordings ({', '.join(names)}): pick one "
                             "with --recording")
        return find_rig(rigged[0])
    if args.recording not in names:
        raise SettingsError(f"{args.input}: no rigged recording {args.recording!r}; there are {', '.join(names)}")
    return find_rig(rigged[names.index(args.recording)])


def rig_from_input(args: argparse.Namespace, command: str) -> Any:
    """The rig to work on: the one in a .blend INPUT, or one built now from a recording INPUT."""
    _need_bpy(command)
    if Path(args.input).suffix.lower() == ".blend":
        return _rig_from_blend(args, command)
    if args.recording is not None:
        raise SettingsError("--recording picks a recording inside a .blend input")
    rec = read_input(args)
    spec = spec_from_args(args, rec)
    from ..blender.scene import build_scene, new_scene

    scene = new_scene()
    try:
        _, rig = build_scene(rec, spec, name=Path(args.input).stem, scene=scene)
    except ImportError as exc:
        raise missing_module(exc, command) from None
    print_head_correction(rig)
    return rig


def _r(value: float | None, digits: int = 3) -> str:
    return "  -  " if value is None else f"{value:.{digits}f}"


def _rxyz(r: Any) -> str:
    """Per-axis correlations as ``r x … y … z …``."""
    rx, ry, rz = r
    return f"r x {_r(rx)}  y {_r(ry)}  z {_r(rz)}"


def format_result(result: dict[str, Any]) -> list[str]:
    """The lines ``ema-rig evaluate`` prints: a summary, then one line per coil role."""
    mean_r, offset = result.get("mean_r"), result.get("mean_offset_mm")
    lines = [f"{result.get('recording', 'rig')}: mean r {_r(mean_r, 4)}, mean offset "
             f"{'-' if offset is None else f'{offset:.2f}'} mm over {', '.join(result.get('mean_roles', []))} "
             f"({result.get('samples_used', result.get('frames', 0))} of "
             f"{result.get('samples_total', result.get('frames', 0))} samples)"]
    for role, c in result["coils"].items():
        off = "-" if c["offset_mm"] is None else f"{c['offset_mm']:.2f}"
        rmse = "-" if c["rmse_mm"] is None else f"{c['rmse_mm']:.2f}"
        lines.append(f"  {role:<14} vertex {c['vertex']:>6}  {_rxyz(c['r'])}  offset {off} mm  rmse {rmse} mm")
    left = result.get("leave_out")
    if left:
        lines.append(f"  left out {left['role']} (between {' and '.join(left['neighbours'])}, "
                     f"{left['samples']} samples): distance to the coil, mm")
        for key, label in (("rig", "rig mesh"), ("interpolation", "interpolation"),
                           ("interpolation_median", "interp. (median fit)"), ("mean_position", "mean position")):
            m = left[key]
            if m["mean_mm"] is None:
                continue
            lines.append(f"    {label:<21} mean {m['mean_mm']:.2f}  median {m['median_mm']:.2f}  "
                         f"p95 {m['p95_mm']:.2f}  {_rxyz(m['r'])}")
    pen = result.get("palate_penetration")
    if pen:
        lines.append(f"  tongue inside the maxilla in {pen['samples_share']:.1%} of samples, deepest "
                     f"{pen['max_depth_mm']:.2f} mm (collision {'on' if pen['collision'] else 'off'})")
    return lines


def _check_out(path: str | None, suffix: str) -> None:
    if path is not None and Path(path).suffix.lower() != suffix:
        raise SettingsError(f"{path}: expected a {suffix} file")


def _evaluate(args: argparse.Namespace) -> int:
    _check_out(args.json, ".json")
    _check_out(args.plot, ".png")
    rig = rig_from_input(args, "evaluate")
    from ..blender.evaluate import save_evaluation

    start = time.perf_counter()
    try:
        blend = Path(args.input).suffix.lower() == ".blend"
        result, _ = save_evaluation(rig, args.json, args.plot, frames=args.samples, jaw=args.jaw, store=False,
                                    leave_out=args.leave_out if blend else None)
    except ImportError as exc:
        raise missing_module(exc, "evaluate") from None
    for line in format_result(result):
        print(line)
    written = [p for p in (args.json, args.plot) if p]
    print(f"evaluated in {time.perf_counter() - start:.1f} s" + (f": {', '.join(written)}" if written else ""))
    return 0


def _export(args: argparse.Namespace) -> int:
    from ..blender.export import check_glb_path
    from ..outputs.web_page import check_html_path

    page = Path(args.output).suffix.lower() in (".html", ".htm")
    out = check_html_path(args.output) if page else check_glb_path(args.output)  # before building anything
    rig = rig_from_input(args, "export")
    start = time.perf_counter()
    if page:
        from ..blender.export_page import export_page

        wav = False if args.no_audio else (Path(args.audio) if args.audio else None)
        if wav is None and Path(args.input).suffix.lower() != ".blend":
            from ...ema_bvh.labels import find_companion

            wav = find_companion(args.input, (".wav",)) or False
        labels = Path(args.labels) if args.labels else None
        if labels is None and Path(args.input).suffix.lower() != ".blend":
            from ...ema_bvh.labels import LABEL_SUFFIXES, find_companion

            labels = find_companion(args.input, LABEL_SUFFIXES) or False
        export_page(rig, out, wav=wav, labels=labels, audio_start_s=args.audio_offset, frame_step=args.frame_step,
                    markers=args.coil_markers)
    else:
        from ..blender.export import export_gltf

        export_gltf(rig, out, frame_step=args.frame_step, markers=args.coil_markers)
    print(f"{out}: {rig.collection.name}, {out.stat().st_size / 1e6:.2f} MB in {time.perf_counter() - start:.1f} s")
    return 0


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", help="recording (.ema/.pos/.tsv/.txt/.bvh) or a .blend from ema-rig build")
    p.add_argument("--recording", metavar="NAME", help="which rigged recording of a .blend input")
    p.add_argument("--layout", help="EST channel layout or a TOML map (recording input; default: auto)")
    p.add_argument("--units", choices=("mm", "cm", "m", "0.01mm"), help="unit of the positions in the file")
    add_spec_flags(p)


def add_evaluate(subparsers: argparse._SubParsersAction) -> None:
    """``ema-rig evaluate INPUT … --json OUT.json --plot OUT.png``."""
    p = subparsers.add_parser("evaluate", help="how closely the rig's mesh follows the coils (r, offsets)",
                              description="Build (or open) the rig, step through the recording and compare "
                                          "each coil with the mesh vertex nearest to it at the bind frame: "
                                          "per-axis Pearson r, mean offset and residual RMSE (mm).")
    _common(p)
    p.add_argument("--json", metavar="OUT.json", help="write the result as JSON")
    p.add_argument("--plot", metavar="OUT.png", help="write coil vs vertex trajectories (needs matplotlib)")
    p.add_argument("--samples", type=int, metavar="N",
                   help="evaluate at most N evenly spread samples (default: all up to 4000)")
    p.add_argument("--no-jaw", dest="jaw", action="store_false", default=True,
                   help="do not compare the jaw coil with the mandible (default: compare)")
    p.set_defaults(func=_evaluate)


def add_export(subparsers: argparse._SubParsersAction) -> None:
    """``ema-rig export INPUT … -o OUT.glb``."""
    p = subparsers.add_parser("export", help="write the animated rig as glTF 2.0 binary (.glb) or a web page (.html)",
                              description="Build (or open) the rig, bake its animation and write a .glb with "
                                          "the skinned tongue, the animated mandible, the maxilla and the "
                                          "coil markers, or (OUT.html) one self-contained web page that plays "
                                          "it with its sound.")
    _common(p)
    p.add_argument("-o", "--output", required=True, metavar="OUT.glb|OUT.html",
                   help="the .glb or .html to write (format from the extension)")
    p.add_argument("--audio", metavar="WAV", help="page: the sound (default: the WAV found next to the input)")
    p.add_argument("--no-audio", action="store_true", help="page: without sound")
    p.add_argument("--labels", metavar="FILE", help="page: the label tier (default: found next to the input)")
    p.add_argument("--audio-offset", type=float, default=0.0, metavar="S",
                   help="page: EMA time (s) of the first audio sample (default 0)")
    p.add_argument("--frame-step", type=int, default=1, metavar="N", help="key every N scene frames (default 1)")
    p.add_argument("--coil-markers", action=argparse.BooleanOptionalAction, default=True,
                   help="include the coil marker spheres (default: yes)")
    p.set_defaults(func=_export)
