"""The web page of ``ema-rig export -o page.html`` in a real headless browser (Debian's chromium).

Chromium is found on PATH (``chromium``, ``chromium-browser``, ``google-chrome``) or by
``EMA_CHROMIUM``, and driven by ``tests/rigging/outputs/web_check.mjs`` with the npm package
playwright-core (``EMA_NODE_MODULES`` or ``<repo>/.ci/node/node_modules``, next to
the glTF validator); without them the browser tests skip, except under ``CI=true``,
where they fail.  The page is loaded from a file URL: no console errors; two linked
moments (``#t=0.5``, ``#t=1.5``) open paused there and their screenshots show the
tongue in two places; played for 1.5 s, the animation time never differs from the
audio clock by more than one frame.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from ema_rig.ema_bvh.labels import Label
from ema_rig.ema_bvh.synth import synthetic_speaker
from ema_rig.ema_bvh.synth_audio import synthetic_audio, write_wav
from ema_rig.rigging.outputs.web_page import VIEWER_JS, check_html_path, write_page

FPS = 25
ROOT = Path(__file__).resolve().parents[3]
CHECK_JS = Path(__file__).with_name("web_check.mjs")


def _chromium() -> str:
    found = os.environ.get("EMA_CHROMIUM") or next(
        (p for p in map(shutil.which, ("chromium", "chromium-browser", "google-chrome")) if p), None)
    if found is None:
        if os.environ.get("CI"):  # .ci/run installs it: in CI a missing browser is a failure
            pytest.fail("CI: chromium is missing (apt-get install -y chromium)")
        pytest.skip("chromium not installed: `apt-get install -y chromium` (or set EMA_CHROMIUM)")
    return found


def _node_modules() -> tuple[str, Path]:
    node = shutil.which("node")
    base = Path(os.environ.get("EMA_NODE_MODULES", ROOT / ".ci" / "node" / "node_modules"))
    found = next((d for d in (base, base / "node_modules") if (d / "playwright-core").is_dir()), None)
    if node is None or found is None:
        if os.environ.get("CI"):
            pytest.fail("CI: node or playwright-core is missing (npm install --prefix .ci/node playwright-core)")
        pytest.skip("playwright-core not installed: `npm install --prefix .ci/node playwright-core` "
                    "(or set EMA_NODE_MODULES) and put node on PATH")
    return node, found


def _drive(page: Path, out: Path) -> dict:
    """Run tests/rigging/outputs/web_check.mjs on the page: console errors, two linked moments, playback against the audio."""
    node, modules = _node_modules()
    run = subprocess.run([node, str(CHECK_JS), _chromium(), str(page), str(out)], capture_output=True, text=True,
                         timeout=180, env={**os.environ, "EMA_NODE_MODULES": str(modules)})
    assert run.returncode == 0, f"the browser run failed:\n{run.stderr[-3000:]}"
    return json.loads(run.stdout.strip().splitlines()[-1])


def test_page_is_self_contained(tmp_path):
    glb = b"glTF" + bytes(16)
    _, truth = synthetic_speaker(duration_s=0.2)
    wav = write_wav(tmp_path / "a.wav", synthetic_audio(truth, 8000), 8000)
    out = write_page(glb, tmp_path / "p.html", wav=wav, labels=[Label(0.0, 0.1, "a</script>b")])
    text = out.read_text(encoding="utf-8")
    assert "three.js" in text and "MIT" in VIEWER_JS.read_text(encoding="utf-8")[:400]
    assert not re.search(r"""(src|href)=["']?(https?:)?//""", text)  # nothing fetched at view time
    assert text.count("</script>") == 3  # the label's "</script>" is escaped
    with pytest.raises(ValueError, match="html"):
        check_html_path(tmp_path / "p.glb")


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    pytest.importorskip("bpy")
    _chromium()
    _node_modules()
    from ema_rig.rigging.blender.export_page import export_page
    from ema_rig.rigging.blender.render import set_fps
    from ema_rig.rigging.blender.scene import build_scene, new_scene
    from ema_rig.rigging.plan.spec import RigSpec

    tmp = tmp_path_factory.mktemp("page")
    rec, truth = synthetic_speaker(duration_s=2.0)
    wav = write_wav(tmp / "s.wav", synthetic_audio(truth, 16000), 16000)
    scene = new_scene()
    set_fps(scene, FPS)
    _, rig = build_scene(rec, RigSpec.from_recording(rec, name="EMA web", collision=False), name="web",
                         scene=scene)
    return export_page(rig, tmp / "page.html", wav=wav, labels=[Label(0.0, 0.8, "ta"), Label(0.8, 2.0, "ka")])


@pytest.fixture(scope="module")
def browsed(page, tmp_path_factory):
    out = tmp_path_factory.mktemp("shots")
    result = _drive(page, out)
    print(f"\nbrowser: {json.dumps({k: v for k, v in result.items() if k != 'shots'})}")
    return result


def test_page_loads_without_errors_and_follows_the_audio_clock(browsed):
    assert browsed["errors"] == [] and browsed["pageErrors"] == []
    assert browsed["duration"] == pytest.approx(2.0, abs=0.05) and browsed["fps"] == FPS
    assert browsed["lagSamples"] >= 5 and browsed["audioTime"] > 0.3  # the sound played
    assert browsed["maxLag"] <= 1.0 / FPS  # the animation time follows the audio clock within one frame


def _tongue_mask(png: str) -> np.ndarray:
    from matplotlib.image import imread

    px = imread(png)[..., :3]
    return (px[..., 0] > 0.35) & (px[..., 1] < 0.25) & (px[..., 2] < 0.3)


def test_linked_moments_open_paused_and_show_the_tongue_moving(browsed):
    pytest.importorskip("matplotlib")
    shots = browsed["shots"]
    assert [s["t"] for s in shots] == [0.5, 1.5]
    for s in shots:  # page.html#t=1.25 opens paused at that time, its label shown
        assert s["anim"] == pytest.approx(s["t"]) and s["text"] == f"{s['t']:.2f} s" and s["playing"] == "play"
    assert [s["label"] for s in shots] == ["ta", "ka"] and browsed["tier"] == ["ta", "ka"]
    masks = [_tongue_mask(s["file"]) for s in shots]
    assert all(m.sum() > 1000 for m in masks), "no tongue in the picture"
    moved = np.logical_xor(*masks).sum() / masks[0].sum()
    print(f"\ntongue pixels changed between 0.5 s and 1.5 s: {moved:.1%}")
    assert moved > 0.05


def test_cli_export_writes_the_page_with_the_sound_beside_the_recording(tmp_path, capsys):
    pytest.importorskip("bpy")
    import base64

    from ema_rig.ema_bvh import write_est
    from ema_rig.rigging import cli

    rec, truth = synthetic_speaker(duration_s=0.6)
    src = tmp_path / "utt.ema"
    write_est(rec, src)
    write_wav(tmp_path / "utt.wav", synthetic_audio(truth, 8000), 8000)
    (tmp_path / "utt.lab").write_text("0.0 0.3 ta\n0.3 0.6 ka\n")
    out = tmp_path / "utt.html"
    assert cli.main(["export", str(src), "-o", str(out), "--frame-step", "2", "--no-collision"]) == 0
    text = out.read_text(encoding="utf-8")
    data = json.loads(re.search(r"EmaPlayer\.start\((.*)\);</script>", text).group(1).replace("<\\/", "</"))
    assert base64.b64decode(data["glb"])[:4] == b"glTF" and base64.b64decode(data["audio"])[:4] == b"RIFF"
    assert [lab[2] for lab in data["labels"]] == ["ta", "ka"]
    assert cli.main(["export", str(src), "-o", str(tmp_path / "utt.htm2")]) == 1
    assert "ema-rig: error:" in capsys.readouterr().err
