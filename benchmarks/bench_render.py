"""Time headless Workbench rendering to MP4 (this CPU, software OpenGL).

Run: ``python benchmarks/bench_render.py [--frames 20] [--batch-seconds 1.0]``.

(a) seconds per frame at 640x360, sagittal view, for ``render_aa`` OFF, FXAA and
8 (an MP4 of ``--frames`` frames; setup excluded), and for the two views side
by side (FXAA, 1280x360); (b) end to end for a 3-second synthetic utterance:
read the EST file, build the rig, render the MP4 with its sound (640x360 FXAA,
25 fps), in this process and as a fresh ``ema-rig render`` process (bpy import
included); (c) ``ema-rig render --jobs 1`` versus ``--jobs 2`` on a batch of 4
utterances (320x180, OFF): one process per file either way; (d) seconds per frame
of a 640x360 FXAA sagittal video without and with the data strip
(``strip="waveform,T1.z,jaw"``, 216 px under the view, the labels as its last
row): the strip is drawn once, so only a cursor moves per frame.  ``--strip-only``
runs (d) alone.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def per_frame(tmp: Path, frames: int) -> list[tuple[str, float]]:
    from ema_rig.ema_bvh.synth import synthetic_recording
    from ema_rig.rigging.blender import render
    from ema_rig.rigging.blender.scene import build_scene, new_scene
    from ema_rig.rigging.cli.render import quiet_stdout

    rec = synthetic_recording(duration_s=frames / 25)
    rows = []
    for view, aa in (("sagittal", "OFF"), ("sagittal", "FXAA"), ("sagittal", "8"), ("both", "FXAA")):
        scene = new_scene()
        render.set_fps(scene, 25)
        _, rig = build_scene(rec, None, name="bench", scene=scene)
        setup = render.setup_render(scene, rig, view=view, resolution=(640, 360), render_aa=aa)
        with quiet_stdout(True):  # Blender's per-frame log
            result = render.render_video(setup, tmp / f"{view}_{aa}.mp4")
        rows.append((f"{view} {setup.size[0]}x{setup.size[1]} render_aa={aa}", result.seconds / result.frames))
    return rows


def with_strip(tmp: Path, frames: int) -> list[tuple[str, float]]:
    from ema_rig.ema_bvh.labels import Label
    from ema_rig.ema_bvh.synth import synthetic_speaker
    from ema_rig.ema_bvh.synth_audio import synthetic_audio, write_wav
    from ema_rig.rigging.blender import render
    from ema_rig.rigging.blender.render_tracks import add_audio, add_data_strip
    from ema_rig.rigging.blender.scene import build_scene, new_scene
    from ema_rig.rigging.cli.render import quiet_stdout

    rec, truth = synthetic_speaker(duration_s=frames / 25)
    wav = write_wav(tmp / "strip.wav", synthetic_audio(truth, 16000), 16000)
    labels = [Label(0.0, 0.3 * rec.duration_s, "ta"), Label(0.3 * rec.duration_s, rec.duration_s, "ka")]
    rows = []
    for strip in (False, True):
        scene = new_scene()
        render.set_fps(scene, 25)
        _, rig = build_scene(rec, None, name="bench", scene=scene)
        setup = render.setup_render(scene, rig, resolution=(640, 360), render_aa="FXAA", composite=strip or None)
        add_audio(setup, wav)
        start = time.perf_counter()
        if strip:
            add_data_strip(setup, rec, ["waveform", "T1.z", "jaw"], wav=wav, labels=labels, folder=tmp)
        drawn = time.perf_counter() - start
        with quiet_stdout(True):
            result = render.render_video(setup, tmp / f"strip_{strip}.mp4")
        label = f"sagittal 640x{setup.scene.render.resolution_y} FXAA" + (" + strip (drawing included)" if strip
                                                                           else "")
        rows.append((label, (result.seconds + drawn) / result.frames))
    return rows


def _utterance(tmp: Path, name: str, seconds: float, seed: int, wav: bool) -> Path:
    from ema_rig.ema_bvh import write_est
    from ema_rig.ema_bvh.synth import synthetic_speaker
    from ema_rig.ema_bvh.synth_audio import synthetic_audio, write_wav

    rec, truth = synthetic_speaker(duration_s=seconds, seed=seed)
    path = tmp / f"{name}.ema"
    write_est(rec, path)
    if wav:
        write_wav(tmp / f"{name}.wav", synthetic_audio(truth, 16000), 16000)
    return path


def end_to_end(tmp: Path) -> list[tuple[str, float]]:
    from ema_rig.rigging.blender.render_scene import render_recording
    from ema_rig.rigging.cli.render import quiet_stdout

    src = _utterance(tmp, "utt3s", 3.0, 0, wav=True)
    start = time.perf_counter()
    with quiet_stdout(True):
        result = render_recording(src, tmp / "utt3s.mp4", resolution=(640, 360), render_aa="FXAA")
    inproc = time.perf_counter() - start
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "ema_rig.rigging.cli", "render", str(src), "-o", str(tmp / "cli.mp4"),
                    "-q"], check=True, stderr=subprocess.DEVNULL)
    cli = time.perf_counter() - start
    return [(f"3 s utterance, {result.frames} frames, in process (read+build+render)", inproc),
            ("3 s utterance, fresh `ema-rig render` process", cli)]


def batch(tmp: Path, seconds: float) -> list[tuple[str, float]]:
    corpus = tmp / "corpus"
    corpus.mkdir()
    for k in range(4):
        _utterance(corpus, f"u{k}", seconds, k, wav=True)
    rows = []
    for jobs in (1, 2):
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "ema_rig.rigging.cli", "render", str(corpus), "--out-dir",
                        str(tmp / f"jobs{jobs}"), "--jobs", str(jobs), "--resolution", "320x180", "--aa", "OFF",
                        "-q"], check=True, stderr=subprocess.DEVNULL)
        rows.append((f"4 x {seconds:g} s batch, --jobs {jobs}", time.perf_counter() - start))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20, help="frames per render_aa setting (default 20)")
    ap.add_argument("--strip-only", action="store_true", help="only (d): with and without the data strip")
    ap.add_argument("--batch-seconds", type=float, default=1.0, help="length of each batch utterance (s)")
    args = ap.parse_args()
    import bpy  # noqa: F401 - fail early without Blender

    with tempfile.TemporaryDirectory(prefix="bench-render-") as d:
        tmp = Path(d)
        if args.strip_only:
            _print_strip(with_strip(tmp, args.frames))
            return
        print("(a) seconds per frame (MP4, setup excluded)")
        for label, value in per_frame(tmp, args.frames):
            print(f"  {label:<45} {value:6.3f} s/frame")
        print("(b) end to end (640x360 FXAA, 25 fps, with sound)")
        for label, value in end_to_end(tmp):
            print(f"  {label:<60} {value:6.1f} s")
        print("(c) batch (320x180, render_aa OFF, one process per file)")
        rows = batch(tmp, args.batch_seconds)
        for label, value in rows:
            print(f"  {label:<45} {value:6.1f} s")
        print(f"  speed-up of --jobs 2 over --jobs 1: {rows[0][1] / rows[1][1]:.2f}x")
        _print_strip(with_strip(tmp, args.frames))


def _print_strip(rows: list[tuple[str, float]]) -> None:
    print("(d) seconds per frame without and with the data strip (waveform,T1.z,jaw + labels)")
    for label, value in rows:
        print(f"  {label:<45} {value:6.3f} s/frame")
    print(f"  the strip adds {rows[1][1] / rows[0][1] - 1:+.0%}")


if __name__ == "__main__":
    main()
