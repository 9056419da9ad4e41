"""The built-in demo: synthetic speaker → BVH, WAV and a rigged, animated .blend with the sound.

The demo is a list of named steps (:data:`DEMO_STEPS`), each a function of the
shared :class:`Demo` state, so later features (evaluation, rendering, export)
append a step instead of editing the others.  Needs bpy for the scene steps.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ...ema_bvh.errors import SettingsError

__all__ = ["DEMO_STEPS", "Demo", "DemoStep", "run_demo"]


@dataclasses.dataclass
class Demo:
    """What the steps share: parameters, the data made so far, files written and seconds per step."""

    out_dir: Path
    duration_s: float = 3.0
    seed: int = 0
    recording: Any = None  # ema_bvh Recording
    truth: Any = None  # synth GroundTruth
    audio_rate: int = 16000
    scene: Any = None  # bpy.types.Scene
    collection: Any = None  # the recording collection
    rig: Any = None  # blender_rig.Rig
    files: dict[str, Path] = dataclasses.field(default_factory=dict)
    timings_s: dict[str, float] = dataclasses.field(default_factory=dict)
    notes: list[str] = dataclasses.field(default_factory=list)  # what the steps report (head correction, …)


DemoStep = tuple[str, Callable[[Demo], None]]


def _speaker(demo: Demo) -> None:
    from ...ema_bvh.synth import synthetic_speaker

    demo.recording, demo.truth = synthetic_speaker(duration_s=demo.duration_s, seed=demo.seed)
    demo.recording.meta.setdefault("name", "synthetic")


def _bvh(demo: Demo) -> None:
    from ...ema_bvh.bvh import write_bvh

    demo.files["bvh"] = demo.out_dir / "synthetic.bvh"
    write_bvh(demo.recording, demo.files["bvh"])


def _audio(demo: Demo) -> None:
    from ...ema_bvh.synth_audio import synthetic_audio, write_wav

    demo.files["wav"] = write_wav(demo.out_dir / "synthetic.wav", synthetic_audio(demo.truth, demo.audio_rate),
                                  demo.audio_rate)


def _scene(demo: Demo) -> None:
    from ..blender.scene import new_scene

    demo.scene = new_scene()
    demo.scene.name = "EMA demo"


def _rig(demo: Demo) -> None:
    from ..blender.scene import build_scene
    from ..plan.spec import RigSpec

    spec = RigSpec.from_recording(demo.recording, name="EMA synthetic")
    demo.collection, demo.rig = build_scene(demo.recording, spec, name="synthetic", scene=demo.scene)
    if demo.rig.head_correction is not None and demo.rig.head_correction.message:
        demo.notes.append(f"head correction: {demo.rig.head_correction.message}")


def _sound(demo: Demo) -> None:
    from ..blender.scene import add_sound_strip

    # the synthetic speech starts with the recording: both at EMA time 0
    add_sound_strip(demo.scene, demo.files["wav"], recording=demo.collection, audio_start_s=0.0)


def _save(demo: Demo) -> None:
    from ..blender.scene import save_blend

    demo.scene.frame_set(demo.scene.frame_start)
    demo.files["blend"] = save_blend(demo.out_dir / "demo.blend")


#: The demo video's data strip: the sound, the tongue tip's height and the jaw coil (y, z / x, y, z).
DEMO_STRIP = ("waveform", "T1.z", "jaw")


def _render(demo: Demo) -> None:
    from ..blender.render import render_video, setup_render
    from ..blender.render_tracks import add_audio, add_data_strip
    from .render import quiet_stdout

    # small and FXAA keep the demo short on a CPU (about 0.2 s per frame on 2 cores); the scene's own fps
    frames = demo.scene.frame_start, demo.scene.frame_end
    setup = setup_render(demo.scene, demo.rig, view="sagittal", resolution=(480, 270), render_aa="FXAA",
                         frame="rig", composite=True)
    add_audio(setup, demo.files["wav"])
    image = add_data_strip(setup, demo.recording, DEMO_STRIP, wav=demo.files["wav"], folder=demo.out_dir)
    try:
        with quiet_stdout(True):  # Blender logs every frame; the demo prints its own step times
            demo.files["mp4"] = render_video(setup, demo.out_dir / "demo.mp4").path
    finally:
        image.path.unlink(missing_ok=True)
    demo.scene.frame_start, demo.scene.frame_end = frames  # later steps see the scene's own range


def _evaluate(demo: Demo) -> None:
    from ..blender.evaluate import save_evaluation

    try:
        import matplotlib  # noqa: F401 - the plot is optional (Blender's own Python has no matplotlib)
        plot = demo.out_dir / "evaluation.png"
    except ImportError:
        plot = None
    demo.files["evaluation"] = demo.out_dir / "evaluation.json"
    save_evaluation(demo.rig, demo.files["evaluation"], plot)  # before "save": the .blend keeps the mean r
    if plot is not None:
        demo.files["plot"] = plot


def _export(demo: Demo) -> None:
    from ..blender.export import export_gltf

    demo.files["glb"] = export_gltf(demo.rig, demo.out_dir / "demo.glb")


def _page(demo: Demo) -> None:
    from ..outputs.web_page import write_page

    r = demo.scene.render
    demo.files["html"] = write_page(demo.files["glb"], demo.out_dir / "demo.html", wav=demo.files["wav"],
                                    title="ema-rig demo: synthetic speaker", fps=r.fps / r.fps_base,
                                    duration_s=demo.recording.duration_s)


#: The demo, in order; append ``(name, function)`` pairs to extend it.
DEMO_STEPS: list[DemoStep] = [
    ("speaker", _speaker),
    ("bvh", _bvh),
    ("audio", _audio),
    ("scene", _scene),
    ("rig", _rig),
    ("sound", _sound),
    ("evaluate", _evaluate),
    ("save", _save),
    ("render", _render),
    ("export", _export),
    ("page", _page),
]


def run_demo(out_dir: str | Path, *, duration_s: float = 3.0, seed: int = 0,
             steps: Sequence[DemoStep] | None = None, log: Callable[[str], None] | None = None) -> Demo:
    """Run ``steps`` (default :data:`DEMO_STEPS`) into ``out_dir`` (created); returns the final state."""
    if not duration_s > 0:
        raise SettingsError(f"duration must be positive, got {duration_s!r} s")
    demo = Demo(out_dir=Path(out_dir), duration_s=float(duration_s), seed=int(seed))
    demo.out_dir.mkdir(parents=True, exist_ok=True)
    for name, step in (DEMO_STEPS if steps is None else steps):
        start = time.perf_counter()
        seen = len(demo.notes)
        step(demo)
        demo.timings_s[name] = time.perf_counter() - start
        if log is not None:
            log(f"{name:>8}: {demo.timings_s[name]:5.2f} s")
            for note in demo.notes[seen:]:
                log(f"          {note}")
    return demo
