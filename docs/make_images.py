"""Make the README's pictures into docs/images/ from the built-in synthetic speaker (needs bpy, matplotlib).

Run from the project folder: ``python docs/make_images.py`` (about half a minute).
Writes ``anatomy_sagittal.png`` and ``anatomy_oblique.png`` (the built-in anatomy,
Workbench, as ``ema-rig render`` draws it), ``video_strip.png`` (a frame of a video
with the data strip ``waveform,T1.z,jaw`` and labels) and, when chromium and
node's playwright-core are there (as for tests/rigging/outputs/test_web_page.py), ``web_page.png``
(the page of ``ema-rig export -o page.html``).  Nothing from ../shared/data is used.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
OUT = HERE / "images"
ROOT = HERE.parent


def main() -> None:
    from ema_rig.ema_bvh.labels import Label
    from ema_rig.ema_bvh.synth import synthetic_speaker
    from ema_rig.ema_bvh.synth_audio import synthetic_audio, write_wav
    from ema_rig.rigging.blender.export_page import export_page
    from ema_rig.rigging.blender.render import render_still, set_fps, setup_render
    from ema_rig.rigging.blender.render_tracks import add_audio, add_data_strip
    from ema_rig.rigging.blender.scene import build_scene, new_scene
    from ema_rig.rigging.cli.render import quiet_stdout
    from ema_rig.rigging.plan.spec import RigSpec

    OUT.mkdir(parents=True, exist_ok=True)
    rec, truth = synthetic_speaker(duration_s=2.0)
    labels = [Label(0.0, 0.7, "t a"), Label(0.7, 1.4, "k a"), Label(1.4, 2.0, "s i")]
    with tempfile.TemporaryDirectory(prefix="ema-docs-") as tmp:
        wav = write_wav(Path(tmp) / "s.wav", synthetic_audio(truth, 16000), 16000)
        with quiet_stdout(True):
            for view in ("sagittal", "oblique"):
                scene = new_scene()
                set_fps(scene, 25)
                _, rig = build_scene(rec, RigSpec.from_recording(rec, name="EMA docs"), name="docs", scene=scene)
                setup = setup_render(scene, rig, view=view, resolution=(480, 270), render_aa="8", frame="rig")
                render_still(setup, 20, OUT / f"anatomy_{view}.png")
            scene = new_scene()
            set_fps(scene, 25)
            _, rig = build_scene(rec, RigSpec.from_recording(rec, name="EMA docs"), name="docs", scene=scene)
            setup = setup_render(scene, rig, resolution=(480, 270), render_aa="8", frame="rig", composite=True)
            add_audio(setup, wav)
            image = add_data_strip(setup, rec, ["waveform", "T1.z", "jaw"], wav=wav, labels=labels, folder=tmp)
            render_still(setup, 30, OUT / "video_strip.png")
            image.path.unlink()
            page = export_page(rig, Path(tmp) / "page.html", wav=wav, labels=labels)
        shot = _browser_shot(page, Path(tmp))
        if shot is not None:
            shutil.copy(shot, OUT / "web_page.png")
    print(f"wrote {', '.join(sorted(p.name for p in OUT.glob('*.png')))} into {OUT}")


def _browser_shot(page: Path, tmp: Path) -> Path | None:
    chromium = os.environ.get("EMA_CHROMIUM") or shutil.which("chromium")
    node = shutil.which("node")
    modules = Path(os.environ.get("EMA_NODE_MODULES", ROOT / ".ci" / "node" / "node_modules"))
    if not (chromium and node and (modules / "playwright-core").is_dir()):
        print("no chromium/playwright-core: web_page.png not made", file=sys.stderr)
        return None
    subprocess.run([node, str(ROOT / "tests" / "rigging" / "outputs" / "web_check.mjs"), chromium, str(page), str(tmp)], check=True,
                   capture_output=True, env={**os.environ, "EMA_NODE_MODULES": str(modules)})
    full = tmp / "t1.5.png"
    from matplotlib.image import imread, imsave

    px = imread(str(full))
    step = max(1, round(px.shape[1] / 480))
    small = tmp / "web_small.png"
    imsave(small, px[::step, ::step])
    return small


if __name__ == "__main__":
    main()
