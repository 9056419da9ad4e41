"""Headless Workbench rendering of a rigged recording to MP4 with its sound (bpy).

Views: ``sagittal`` is an orthographic camera on the subject's left (+x) looking
along -x at the midsagittal plane, so the face (front, -y) is on the LEFT of the
image (speech-science convention; ``face="right"`` puts the camera on the other
side); ``oblique`` a perspective camera from front-left-above.  Both frame every
coil and mesh over the whole recording with a margin.  ``both`` puts the two
side by side in one video: a separate output scene whose sequencer holds two
scene strips of the rig scene, each with its own camera (``scene_camera``).
Captions (one sequencer TEXT strip per label) use the same output scene, so
no frame-change handler is needed.  Colours are Workbench object colours
(``color_type='OBJECT'``); an alpha below 1 renders semi-transparent (the
maxilla), markers are drawn in front of the meshes.  The video has one frame
per 1/fps from the first sample on, ``ceil(duration * fps)`` frames, so its
length is within one frame of the recording's.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import bpy
import numpy as np
from mathutils import Matrix, Vector

from ...ema_bvh.errors import EmaError, SettingsError
from ..outputs.paths import check_output_path
from .anim import evaluated_vertices
from .coils import recording_info
from .rig import Rig
from .rig_read import recording_collection_of, rig_recording
from .scene import all_strips, editor_strips, set_media_type

__all__ = [
    "AA_MODES",
    "COLORS",
    "FRAMINGS",
    "ROLE_COLORS",
    "VIEWS",
    "RenderResult",
    "RenderSetup",
    "check_video_path",
    "companion_wav",
    "render_still",
    "render_video",
    "scene_points",
    "set_fps",
    "setup_render",
]

VIEWS = ("sagittal", "oblique", "both")
FRAMINGS = ("all", "rig")
AA_MODES = ("OFF", "FXAA", "5", "8", "11", "16", "32")
#: Linear RGBA per rig part (Workbench object colours; alpha < 1 is drawn semi-transparent).
COLORS: dict[str, tuple[float, float, float, float]] = {
    "tongue": (0.80, 0.22, 0.26, 1.0), "mandible": (0.86, 0.83, 0.74, 0.45),
    "maxilla": (0.86, 0.83, 0.74, 0.35), "background": (0.6, 0.6, 0.6, 1.0)}  # 0.6 linear ≈ 0.8 sRGB
#: Marker colour per coil role ("reference": head reference coils, "": anything else).
ROLE_COLORS: dict[str, tuple[float, float, float, float]] = {
    "tongue_tip": (1.0, 0.85, 0.05, 1.0), "tongue_blade": (1.0, 0.45, 0.0, 1.0),
    "tongue_dorsum": (0.1, 0.75, 0.2, 1.0), "jaw": (0.1, 0.35, 1.0, 1.0),
    "upper_lip": (0.85, 0.1, 0.85, 1.0), "lower_lip": (0.5, 0.1, 0.75, 1.0),
    "upper_incisor": (0.0, 0.8, 0.85, 1.0), "reference": (0.25, 0.25, 0.25, 1.0), "": (0.95, 0.95, 0.95, 1.0)}
_OBLIQUE_DIR = (0.75, -1.0, 0.6)  # camera direction from the centre: left (+x), front (-y), up (+z)
_LENS_MM, _SENSOR_MM = 50.0, 36.0


@dataclasses.dataclass
class RenderSetup:
    """What :func:`setup_render` made: ``scene`` is rendered (the rig scene itself, or an output scene)."""

    scene: bpy.types.Scene
    source: bpy.types.Scene
    rig: Rig
    recording: bpy.types.Collection
    cameras: dict[str, bpy.types.Object]
    view: str
    size: tuple[int, int]  # output width, height (px)
    t0_s: float  # EMA time of frame ``frame_start``

    def frame_of(self, t_s: float) -> float:
        """Fractional scene frame showing EMA time ``t_s``."""
        r = self.scene.render
        return self.scene.frame_start + (t_s - self.t0_s) * r.fps / r.fps_base


@dataclasses.dataclass(frozen=True)
class RenderResult:
    """A written video: path, frame count, wall-clock seconds taken, video length (s) and frame rate."""

    path: Path
    frames: int
    seconds: float
    duration_s: float
    fps: float
    head_correction: str = ""  # what head correction did before the rig was built


def set_fps(scene: bpy.types.Scene, fps: float) -> None:
    """Set the scene frame rate (``fps / fps_base``) to ``fps`` Hz; do it before adding a recording."""
    if not (fps > 0 and math.isfinite(fps)):
        raise SettingsError(f"fps must be positive, got {fps!r}")
    whole = max(1, math.ceil(fps - 1e-9))
    scene.render.fps, scene.render.fps_base = whole, whole / fps


def scene_points(scene: bpy.types.Scene, rig: Rig, samples: int = 16, frame: str = "all") -> np.ndarray:
    """World-space points ``(N, 3)`` to frame: every valid coil sample and the rig meshes' vertices at
    ``samples`` frames spread over the range.  ``frame="rig"`` leaves out the head reference coils.
    """
    if frame not in FRAMINGS:
        raise SettingsError(f"frame {frame!r}: expected one of {', '.join(FRAMINGS)}")
    rec, _ = rig_recording(rig, scene)
    keep = [i for i, c in enumerate(rec.coils) if frame == "all" or c not in rig.spec.references]
    pts = [rec.positions[:, keep][rec.valid[:, keep]] * rig.scale]
    meshes = [ob for ob in (rig.tongue, rig.mandible, rig.maxilla) if ob is not None]
    old = scene.frame_current
    try:
        for f in np.unique(np.linspace(scene.frame_start, scene.frame_end, samples).round().astype(int)):
            scene.frame_set(int(f))
            graph = bpy.context.evaluated_depsgraph_get()
            pts.extend(evaluated_vertices(ob, graph) for ob in meshes)
    finally:
        scene.frame_set(old)
    allp = np.concatenate([p.reshape(-1, 3) for p in pts])
    allp = allp[np.all(np.isfinite(allp), axis=1)]
    if not len(allp):
        raise SettingsError("nothing to frame: no valid coil sample and no mesh")
    return allp


def _camera(scene: bpy.types.Scene, name: str, matrix: Matrix, ortho: bool) -> bpy.types.Object:
    data = bpy.data.cameras.new(name)
    data.type = "ORTHO" if ortho else "PERSP"
    data.sensor_fit, data.sensor_width, data.lens = "HORIZONTAL", _SENSOR_MM, _LENS_MM
    ob = bpy.data.objects.new(name, data)
    scene.collection.objects.link(ob)
    ob.matrix_world = matrix
    ob["ema_render_camera"] = name
    return ob


def _basis(right: np.ndarray, up: np.ndarray, eye: np.ndarray) -> Matrix:
    """Camera matrix: local +X = ``right``, +Y = ``up``, looking along -Z from ``eye``."""
    back = np.cross(right, up)
    m = Matrix(np.column_stack([right, up, back]).tolist()).to_4x4()
    m.translation = Vector(eye.tolist())
    return m


def _sagittal(scene, lo, hi, size, margin, face) -> bpy.types.Object:
    sign = 1.0 if face == "left" else -1.0  # camera at +x (subject's left): front (-y) on the image left
    right, up = np.array([0.0, sign, 0.0]), np.array([0.0, 0.0, 1.0])
    centre, ext = (lo + hi) / 2, hi - lo
    depth = float(ext[0]) + 0.02
    eye = centre + np.array([sign * (ext[0] / 2 + 0.01), 0.0, 0.0])
    ob = _camera(scene, "EMA camera sagittal", _basis(right, up, eye), ortho=True)
    w, h = size
    need_w, need_h = ext[1] * (1 + 2 * margin), ext[2] * (1 + 2 * margin)
    ob.data.ortho_scale = float(max(need_w, need_h * w / h, 1e-3))
    ob.data.clip_start, ob.data.clip_end = 1e-4, depth + 0.01
    return ob


def _orientation_cue(scene: bpy.types.Scene, cam: bpy.types.Object, size: Sequence[int], face: str) -> None:
    """"← front" and "↑ up" in the sagittal view's top corner on the face's side, parented to its camera."""
    w, h = size
    half_w = cam.data.ortho_scale / 2
    half_h = half_w * h / w
    height = 0.05 * 2 * half_h  # 5 % of the frame's height
    side = -1.0 if face == "left" else 1.0
    depth = -(cam.data.clip_start + 0.002)  # just in front of the camera: nothing hides it
    for k, text in enumerate(("\u2190 front" if face == "left" else "front \u2192", "\u2191 up")):
        curve = bpy.data.curves.new(f"EMA cue {k}", "FONT")
        curve.body, curve.size = text, height
        curve.align_x = "LEFT" if face == "left" else "RIGHT"
        ob = bpy.data.objects.new(f"EMA orientation cue {k}", curve)
        scene.collection.objects.link(ob)
        ob.parent = cam
        ob.location = (side * (half_w - 0.6 * height), half_h - (1.4 + 1.3 * k) * height, depth)
        ob.color = (0.15, 0.15, 0.15, 1.0)
        ob["ema_render_camera"] = "cue"


def _oblique(scene, pts, size, margin) -> bpy.types.Object:
    d = np.array(_OBLIQUE_DIR) / np.linalg.norm(_OBLIQUE_DIR)  # from the target towards the camera
    right = np.cross(-d, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, -d)
    tx = _SENSOR_MM / 2 / _LENS_MM / (1 + margin)
    ty = tx * size[1] / size[0]
    target = (pts.min(axis=0) + pts.max(axis=0)) / 2
    for _ in range(3):  # fit the distance, then re-centre on the projected extent
        p = pts - target
        pu, pv, pd = p @ right, p @ up, p @ d
        # every point inside the frame: D >= p.d + |p.u| / tan_x and D >= p.d + |p.v| / tan_y
        dist = float(np.max(pd + np.maximum(np.abs(pu) / tx, np.abs(pv) / ty)))
        su, sv = pu / (dist - pd), pv / (dist - pd)  # tangents seen from the camera
        target = target + (right * (su.max() + su.min()) + up * (sv.max() + sv.min())) / 2 * dist
    eye = target + d * dist
    ob = _camera(scene, "EMA camera oblique", _basis(right, up, eye), ortho=False)
    far = float(np.max((eye - pts) @ d))
    ob.data.clip_start = max(1e-4, 0.5 * float(np.min((eye - pts) @ d)))
    ob.data.clip_end = far * 1.5 + 0.01
    return ob


def _style(scene: bpy.types.Scene, rig: Rig, recording: bpy.types.Collection, render_aa: str,
           colors: Mapping[str, Sequence[float]]) -> None:
    """Workbench, studio light, object colours; markers coloured by role and drawn in front."""
    scene.render.engine = "BLENDER_WORKBENCH"
    shading = scene.display.shading
    shading.light, shading.color_type, shading.show_xray = "STUDIO", "OBJECT", False
    scene.display.render_aa = render_aa
    scene.view_settings.view_transform = "Standard"  # colours as given (AgX would desaturate them)
    world = scene.world or bpy.data.worlds.new("EMA render")
    world.color = tuple(colors["background"][:3])
    scene.world = world
    for part in ("tongue", "mandible", "maxilla"):
        ob = getattr(rig, part)
        if ob is not None:
            ob.color = tuple(colors[part])
    roles = {c: r for r, c in rig.spec.roles.items()}
    roles.update({c: "reference" for c in rig.spec.references if c not in roles})
    info_roles = recording_info(recording).get("roles", {})
    for coil, ob in rig.markers.items():
        role = roles.get(coil) or info_roles.get(coil, "")
        ob.color = tuple(ROLE_COLORS.get(role, ROLE_COLORS[""]))
        ob.show_in_front = True


def _even(size: Sequence[int]) -> tuple[int, int]:
    w, h = (int(v) for v in size)
    if w < 16 or h < 16 or w % 2 or h % 2:
        raise SettingsError(f"resolution {w}x{h}: width and height must be even and at least 16 (H.264)")
    return w, h


def setup_render(scene: bpy.types.Scene, rig: Rig, *, view: str = "sagittal",
                 resolution: Sequence[int] = (640, 360), fps: float | None = None, render_aa: str = "FXAA",
                 margin: float = 0.08, face: str = "left", frame: str = "all", composite: bool | None = None,
                 colors: Mapping[str, Sequence[float]] | None = None, cue: bool = True) -> RenderSetup:
    """Cameras, Workbench look and frame range for rendering ``rig`` (changes the rig's display colours).

    ``resolution`` is per view ("both" is twice as wide).  ``frame``: "all" coils
    and meshes in view, or "rig" (head reference coils may fall outside).  ``fps`` must equal the
    scene's (the keys were placed at that rate: build at the render rate, as
    :func:`.render_scene.render_recording` does).  ``composite`` (default: only for "both")
    renders through a separate output scene, which captions need.  ``cue``: "← front" and
    "↑ up" in the corner of the sagittal view (alone, not beside the oblique one).
    """
    if view not in VIEWS:
        raise SettingsError(f"view {view!r}: expected one of {', '.join(VIEWS)}")
    if render_aa not in AA_MODES:
        raise SettingsError(f"render_aa {render_aa!r}: expected one of {', '.join(AA_MODES)}")
    if face not in ("left", "right"):
        raise SettingsError(f"face {face!r}: expected left or right")
    rate = scene.render.fps / scene.render.fps_base
    if fps is not None and abs(fps - rate) > 1e-6:
        raise SettingsError(f"the scene runs at {rate:g} fps and its keys sit on those frames; "
                         f"build it at {fps:g} fps (set_fps before adding the recording)")
    w, h = _even(resolution)
    coll = recording_collection_of(rig)
    info = recording_info(coll)
    n = max(1, math.ceil(float(info.get("duration_s", 0.0)) * rate - 1e-6))
    scene.frame_end = scene.frame_start + n - 1
    palette = {**COLORS, **(colors or {})}
    _style(scene, rig, coll, render_aa, palette)
    pts = scene_points(scene, rig, frame=frame)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    cams = {}
    if view in ("sagittal", "both"):
        cams["sagittal"] = _sagittal(scene, lo, hi, (w, h), margin, face)
        if cue and view == "sagittal":  # (beside the oblique view, its camera would see the text)
            _orientation_cue(scene, cams["sagittal"], (w, h), face)
    if view in ("oblique", "both"):
        cams["oblique"] = _oblique(scene, pts, (w, h), margin)
    scene.camera = next(iter(cams.values()))
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = w, h, 100
    out = scene
    if composite or (composite is None and view == "both"):
        out = bpy.data.scenes.new(f"{scene.name} render")
        out.render.fps, out.render.fps_base = r.fps, r.fps_base
        out.frame_start, out.frame_end = scene.frame_start, scene.frame_end
        out.render.resolution_x = w * len(cams)
        out.render.resolution_y, out.render.resolution_percentage = h, 100
        out.view_settings.view_transform = "Standard"
        editor = out.sequence_editor_create()
        for k, (name, cam) in enumerate(cams.items()):
            strip = editor_strips(editor).new_scene(f"EMA {name}", scene, channel=2 + k, frame_start=scene.frame_start)
            strip.scene_camera, strip.volume = cam, 0.0  # the sound goes on the output scene only
            strip.transform.offset_x = (k - (len(cams) - 1) / 2) * w
    return RenderSetup(out, scene, rig, coll, cams, view, (out.render.resolution_x, h),
                       float(info.get("time_start_s", 0.0)))


def check_video_path(path: str | os.PathLike) -> Path:
    """The absolute output path; ValueError unless it ends in ``.mp4`` in an existing folder."""
    return check_output_path(path, (".mp4",), "an .mp4 file")


def render_still(setup: RenderSetup, frame: int, path: str | os.PathLike) -> Path:
    """Render one frame of the output scene to a PNG (background mode has no pixels in Render Result)."""
    sc = setup.scene
    img = sc.render.image_settings
    old = (getattr(img, "media_type", "IMAGE"), img.file_format, sc.render.filepath, sc.frame_current)
    try:
        set_media_type(img, "IMAGE")
        img.file_format, img.color_mode = "PNG", "RGB"
        sc.render.filepath = str(Path(path).resolve())
        sc.frame_set(int(frame))
        if setup.source != sc:
            setup.source.frame_set(int(frame))
        bpy.ops.render.render(write_still=True, scene=sc.name)
    finally:
        set_media_type(img, old[0])
        if old[0] == "IMAGE":
            img.file_format = old[1]
        sc.render.filepath = old[2]
        sc.frame_set(old[3])
    return Path(path)


def _video_settings(scene: bpy.types.Scene, stereo: bool) -> None:
    img = scene.render.image_settings
    set_media_type(img, "VIDEO")  # 5.0: before file_format, else FFMPEG is not a valid choice
    img.file_format = "FFMPEG"
    ff = scene.render.ffmpeg
    ff.format, ff.codec = "MPEG4", "H264"
    ff.constant_rate_factor, ff.ffmpeg_preset = "MEDIUM", "REALTIME"
    editor = scene.sequence_editor
    sound = editor is not None and any(s.type == "SOUND" and not s.mute for s in all_strips(editor))
    ff.audio_codec = "AAC" if sound else "NONE"  # no sound strip: no (silent) audio track
    ff.audio_mixrate, ff.audio_channels = 48000, "STEREO" if stereo else "MONO"
    scene.render.use_file_extension = True


def render_video(setup: RenderSetup, out_path: str | os.PathLike, *, stereo: bool = False,
                 progress: Callable[[int, int], None] | None = None) -> RenderResult:
    """Render the frame range to an H.264/AAC MP4, atomically: a temporary name, renamed when complete.

    ``progress(done, total)`` is called after each frame.  On failure no file is
    left at ``out_path`` (an existing one is kept) and the temporary file is removed.
    """
    out = check_video_path(out_path)
    sc = setup.scene
    _video_settings(sc, stereo)
    prefix = out.with_name(f".{out.stem}.{os.getpid()}.tmp-")
    sc.render.filepath = str(prefix)
    produced = Path(sc.render.frame_path(frame=sc.frame_start))
    total = sc.frame_end - sc.frame_start + 1
    done = [0]

    def on_write(*_args: Any) -> None:
        done[0] += 1
        if progress is not None:
            progress(done[0], total)

    start = time.perf_counter()
    bpy.app.handlers.render_write.append(on_write)
    try:
        result = bpy.ops.render.render(animation=True, scene=sc.name)
        if result != {"FINISHED"} or not produced.is_file() or produced.stat().st_size == 0:
            raise EmaError(f"{out}: Blender did not write the video ({', '.join(result)})")
        os.replace(produced, out)
    finally:
        bpy.app.handlers.render_write.remove(on_write)
        for leftover in prefix.parent.glob(prefix.name + "*"):
            leftover.unlink()
    rate = sc.render.fps / sc.render.fps_base
    return RenderResult(out, total, time.perf_counter() - start, total / rate, rate)


def companion_wav(path: str | os.PathLike, *, required: bool = False) -> Path | None:
    """The .wav next to a recording file (by name), or None.

    A Blender built without sound (some ``bpy`` modules) gets None unless ``required``.
    """
    from ...ema_bvh.labels import find_companion

    if not (bpy.app.build_options.audaspace or required):
        return None
    return find_companion(path, (".wav",))
