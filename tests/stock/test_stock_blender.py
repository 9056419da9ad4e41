"""The extension as a Blender user gets it: the zip installed into a Python that has only ``bpy``.

Run by ``.ci/run`` in a venv holding nothing but ``bpy`` (5.0.1, and the oldest
Blender the manifest claims) and pytest, with ``EMA_STOCK_ZIP`` naming the zip
for this platform: every module the add-on needs must come from Blender itself
or from the zip's wheels.  Every operator the extension registers runs here on
the real recordings in ``../shared/data``, and every panel draws.  The project
itself is not importable in that venv; everything goes through the installed
extension (``bl_ext.user_default.ema_rig``).
"""

from __future__ import annotations

import importlib
import os
import sys
import zipfile
from pathlib import Path

import pytest

bpy = pytest.importorskip("bpy")

MODULE = "bl_ext.user_default.ema_rig"
ZIP = os.environ.get("EMA_STOCK_ZIP", "")
FORBIDDEN_ROOTS = ("ema_rig",)  # the project's own package must not be what the add-on imports


@pytest.fixture(scope="session")
def ext():
    if not ZIP:
        pytest.skip("EMA_STOCK_ZIP is not set: this suite runs in the stock-Blender CI job")
    for name in FORBIDDEN_ROOTS:
        assert importlib.util.find_spec(name) is None, f"{name} is importable: not a stock Python"
    for name in ("scipy", "matplotlib", "trimesh", "tqdm"):  # only the zip may bring these
        assert importlib.util.find_spec(name) is None, f"{name} is installed in this venv: not a stock Python"
    result = bpy.ops.extensions.package_install_files(filepath=ZIP, repo="user_default", enable_on_install=True)
    assert result == {"FINISHED"}
    return sys.modules[MODULE]


@pytest.fixture
def scene(ext):
    bpy.ops.wm.read_homefile(use_empty=True)
    return bpy.context.scene


def _ids() -> dict[str, int]:
    return {k: len(getattr(bpy.data, k)) for k in ("objects", "collections", "meshes", "actions", "scenes")}


def _one_line_error(call, *args, **kwargs) -> str:
    """Call an operator that must fail: it reports one line and leaves the data as it was."""
    before = _ids()
    with pytest.raises(RuntimeError) as exc:
        call(*args, **kwargs)
    assert _ids() == before
    message = str(exc.value).strip()
    assert message.startswith("Error:") and "Traceback" not in message
    assert len(message.splitlines()) == 1, message
    return message


def _import(path: Path, **options) -> bpy.types.Collection:
    names = {c.name for c in bpy.data.collections}
    assert bpy.ops.ema.import_recording(filepath=str(path), **options) == {"FINISHED"}
    new = [c for c in bpy.data.collections if c.name not in names and "ema_recording" in c]
    assert len(new) == 1, [c.name for c in new]  # exactly one recording collection was made
    return new[0]


# --------------------------------------------------------------------- the install
def test_every_module_of_the_extension_imports(ext):
    root = Path(ext.__file__).parent
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root)
        if rel.parts[0] == "wheels" or rel.stem == "__main__":  # __main__ runs the command line
            continue
        name = ".".join((MODULE, *rel.with_suffix("").parts)).removesuffix(".__init__")
        importlib.import_module(name)
    import matplotlib
    import scipy

    for mod in (scipy, matplotlib):  # from the zip's wheels, in Blender's extension site-packages
        assert "extensions" in Path(mod.__file__).parts, mod.__file__


def test_zip_ships_the_licence(ext):
    with zipfile.ZipFile(ZIP) as zf:
        assert "GNU GENERAL PUBLIC LICENSE" in zf.read("LICENSE").decode()


# --------------------------------------------------------------------- import
IMPORTS = [
    ("mocha/fsew0_001_reconstructed_binary.ema", {}),
    ("mocha/fsew0_001_reconstructed_ascii.ema", {}),
    ("mocha/fsew0_001_mochalayout_LE.ema", {}),
    ("ag501/0021.pos", {}),
    ("ag501/0021.txt", {}),
    ("artk/ag501.pos", {}),
    ("artk/ag500.txt", {}),
    ("artk/esttrack.bin", {}),
    ("artk/esttrack.txt", {}),
    ("ematoblender/Example3.tsv", {}),
    ("ag501/0021.pos", {"head_correct": "Ch1,Ch2,Ch6", "max_gap": 0.05, "filter_hz": 20.0, "resample_hz": 100.0}),
    ("mocha/fsew0_001_reconstructed_binary.ema", {"head_correct": "ui,bn", "filter_hz": 15.0}),
]


@pytest.mark.parametrize(("name", "options"), IMPORTS, ids=[f"{n}{'+proc' if o else ''}" for n, o in IMPORTS])
def test_import_recording(scene, shared_data, name, options):
    coll = _import(shared_data / name, **options)
    coils = [ob for ob in coll.all_objects if "ema_coil" in ob]
    assert coils and all(ob.animation_data and ob.animation_data.action for ob in coils
                         if not ob.get("ema_never_valid"))


@pytest.mark.parametrize("name", ["artk/ag501.bvh", "artk/ag500.bvh", "ematoblender/Example1.bvh"])
def test_import_bvh(scene, shared_data, name):
    assert bpy.ops.ema.import_bvh(filepath=str(shared_data / name)) == {"FINISHED"}
    assert any("ema_coil" in ob for ob in bpy.data.objects)


def test_armature_from_blenders_bvh_importer_as_coils(scene, shared_data):
    assert bpy.ops.import_anim.bvh(filepath=str(shared_data / "artk/ag501.bvh"), global_scale=0.001) == {"FINISHED"}
    arm = next(ob for ob in bpy.data.objects if ob.type == "ARMATURE")
    bpy.context.view_layer.objects.active = arm
    assert bpy.ops.ema.use_armature() == {"FINISHED"}


def test_import_of_a_wrong_file_reports_one_line(scene, tmp_path):
    bad = tmp_path / "photo.pos"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 40)
    message = _one_line_error(bpy.ops.ema.import_recording, filepath=str(bad))
    assert "photo.pos" in message


def test_implausible_headerless_file_is_refused_in_one_line(scene, shared_data):
    """ArTK's ag500.pos fixture counts 0, 1, 2 … through every field (angles up to 838°): no articulograph wrote it."""
    assert "theta" in _one_line_error(bpy.ops.ema.import_recording, filepath=str(shared_data / "artk/ag500.pos"))


def test_drag_and_drop_takes_every_recording_format(ext):
    extensions = bpy.types.EMA_FH_recording.bl_file_extensions.split(";")
    assert set(extensions) >= {".ema", ".pos", ".amp", ".tsv", ".txt", ".mat"}
    assert bpy.types.EMA_FH_bvh.bl_file_extensions == ".bvh"


def test_the_collision_keeps_the_tongue_out_in_this_blender(scene):
    """The Geometry Nodes collision works in this Blender's node system: the synthetic speaker with its maxilla
    4 mm low (the tongue presses in) goes from over a third of the samples inside to almost none."""
    import numpy as np

    synth = importlib.import_module(f"{MODULE}.ema_bvh.synth")
    procedural = importlib.import_module(f"{MODULE}.rigging.geometry.procedural")
    spec_mod = importlib.import_module(f"{MODULE}.rigging.plan.spec")
    rig_mod = importlib.import_module(f"{MODULE}.rigging.blender.rig")
    pen = importlib.import_module(f"{MODULE}.rigging.blender.penetration")
    rec, truth = synth.synthetic_speaker(duration_s=1.0, head_motion=False)
    low = np.array([0.0, 0.0, 4.0])
    meshes = {"maxilla": procedural.procedural_maxilla(-low, truth.palate - low)}
    shares = {}
    for collision in (False, True):
        rig = rig_mod.build_rig(rec, spec_mod.RigSpec.from_recording(rec, collision=collision), meshes=meshes)
        shares[collision] = pen.measure_penetration(rig)["frames_with_penetration_share"]
        rig_mod.remove_rig(rig.recording_collection)
    assert shares[False] > 0.3 and shares[True] <= 0.01, shares


# --------------------------------------------------------------------- the whole job on MOCHA and AG501
JOBS = [("mocha/fsew0_001_reconstructed_binary.ema", "mocha", "mocha/fsew0_001.lab"),
        ("ag501/0021.pos", "ag501-reidy", None)]


@pytest.mark.parametrize(("name", "preset", "labels"), JOBS, ids=["mocha", "ag501"])
def test_import_build_evaluate_render_export(scene, shared_data, tmp_path, name, preset, labels):
    """File > Import → Build Rig → Evaluate → Render → Export glTF, as a user does it, defaults on."""
    _import(shared_data / name)
    assert bpy.ops.ema.apply_role_preset(preset=preset) == {"FINISHED"}
    rig_props = scene.ema_rig.rig
    assert rig_props.collision  # the default: tongue-palate collision on
    assert bpy.ops.ema.build_rig() == {"FINISHED"}
    tongue = next(ob for ob in bpy.data.objects if ob.get("ema_rig_part") == "tongue")
    assert any(m.type == "NODES" and m.name == "EMA collision" for m in tongue.modifiers)

    evaluation = tmp_path / "eval.json"
    assert bpy.ops.ema.evaluate_rig(filepath=str(evaluation), plot=True, samples=60) == {"FINISHED"}
    assert evaluation.stat().st_size > 0 and evaluation.with_suffix(".png").stat().st_size > 0

    if name.startswith("mocha"):  # the panel's Leave Out: the blade coil predicted from the rest
        left = tmp_path / "leave_out.json"
        assert bpy.ops.ema.evaluate_rig(filepath=str(left), plot=False, samples=60,
                                        leave_out="tongue_blade") == {"FINISHED"}
        import json

        report = json.loads(left.read_text())["leave_out"]
        assert report["role"] == "tongue_blade" and report["rig"]["mean_mm"] > 0
        assert {"interpolation", "interpolation_median", "mean_position"} <= set(report)

    glb = tmp_path / "rig.glb"
    assert bpy.ops.ema.export_gltf(filepath=str(glb), frame_step=10) == {"FINISHED"}
    assert glb.read_bytes()[:4] == b"glTF"

    if labels:
        before = len(scene.timeline_markers)
        assert bpy.ops.ema.add_labels(filepath=str(shared_data / labels)) == {"FINISHED"}
        assert len(scene.timeline_markers) > before

    settings = scene.ema_rig.render
    settings.filepath = str(tmp_path / "video.mp4")
    settings.resolution = (96, 54)
    settings.fps = 5.0
    settings.view = "both"
    settings.caption = bool(labels)
    sound = bpy.app.build_options.audaspace  # the 4.2 bpy module is built without sound (Blender 4.2 has it)
    objects = len(bpy.data.objects)
    scenes = [s.name for s in bpy.data.scenes]
    assert bpy.ops.ema.render_video() == {"FINISHED"}
    video = tmp_path / "video.mp4"
    assert video.stat().st_size > 1000 and b"ftyp" in video.read_bytes()[:64]
    if name.startswith("mocha") and sound:  # fsew0_001.wav lies beside it: the video has a sound track
        assert b"mp4a" in video.read_bytes()
    assert len(bpy.data.objects) == objects and [s.name for s in bpy.data.scenes] == scenes


def test_build_with_user_meshes(scene, shared_data):
    _import(shared_data / "ag501/0021.pos")
    assert bpy.ops.ema.apply_role_preset(preset="ag501-reidy") == {"FINISHED"}
    props = scene.ema_rig.rig
    for part, file in (("tongue", "badintongue.obj"), ("maxilla", "badinmaxilla.obj"), ("mandible", "badinjaw.obj")):
        mesh = getattr(props, part)
        mesh.source, mesh.filepath, mesh.units, mesh.axes = "FILE", str(shared_data / "artisynth" / file), "M", \
            "ARTISYNTH"
    assert bpy.ops.ema.build_rig() == {"FINISHED"}


def test_failed_build_reports_one_line_and_changes_nothing(scene, shared_data, tmp_path):
    _import(shared_data / "mocha/fsew0_001_reconstructed_binary.ema")
    props = scene.ema_rig.rig
    props.tongue.source, props.tongue.filepath = "FILE", str(tmp_path / "missing.ply")
    assert "missing.ply" in _one_line_error(bpy.ops.ema.build_rig)


def test_evaluate_and_export_into_a_missing_folder_report_one_line(scene, shared_data, tmp_path):
    _import(shared_data / "mocha/fsew0_001_reconstructed_binary.ema")
    assert bpy.ops.ema.build_rig() == {"FINISHED"}
    nowhere = tmp_path / "no" / "such"
    _one_line_error(bpy.ops.ema.evaluate_rig, filepath=str(nowhere / "eval.json"), plot=True, samples=20)
    _one_line_error(bpy.ops.ema.export_gltf, filepath=str(nowhere / "rig.glb"), frame_step=20)


def test_render_into_a_missing_folder_reports_one_line(scene, shared_data, tmp_path):
    _import(shared_data / "mocha/fsew0_001_reconstructed_binary.ema")
    scene.ema_rig.render.filepath = str(tmp_path / "no" / "such" / "video.mp4")
    assert "does not exist" in _one_line_error(bpy.ops.ema.render_video)


def test_headless_batch_render_from_the_installed_extension(ext, shared_data, tmp_path):
    """``blender -b --python <extension>/rigging/cli/batch.py -- render …``: the same in this bpy-only Python."""
    import subprocess

    batch = Path(ext.__file__).parent / "rigging" / "cli" / "batch.py"
    out = tmp_path / "batch.mp4"
    cmd = [sys.executable, str(batch), "--", "render", str(shared_data / "mocha/fsew0_001_reconstructed_binary.ema"),
           "-o", str(out), "--resolution", "64x36", "--fps", "4", "--roles", "mocha"]
    if not bpy.app.build_options.audaspace:  # the 4.2 bpy module has no sound (Blender 4.2 has)
        cmd.append("--no-audio")
    done = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ), timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert out.stat().st_size > 1000
    bad = subprocess.run([sys.executable, str(batch), "--", "render", str(tmp_path / "missing.ema"), "-o",
                          str(tmp_path / "x.mp4")], capture_output=True, text=True, env=dict(os.environ), timeout=600)
    assert bad.returncode == 1 and "Traceback" not in bad.stderr
    assert [line for line in bad.stderr.splitlines() if line.startswith("ema-rig: error:")]


# --------------------------------------------------------------------- kinematics
def test_signals_and_landmarks_on_mocha(scene, shared_data):
    _import(shared_data / "mocha/fsew0_001_reconstructed_binary.ema")
    assert bpy.ops.ema.apply_role_preset(preset="mocha") == {"FINISHED"}
    assert bpy.ops.ema.build_rig() == {"FINISHED"}
    assert bpy.ops.ema.add_signals(signals="tt.speed,ul-ll") == {"FINISHED"}
    before = len(scene.timeline_markers)
    assert bpy.ops.ema.add_landmarks(signal="tt.speed", source="LABELS",
                                     labels_path=str(shared_data / "mocha/fsew0_001.lab")) == {"FINISHED"}
    assert len(scene.timeline_markers) > before


def test_mview_mat_imports(scene, ext, tmp_path):
    """A MATLAB .mat in MVIEW layout, written with the zip's own scipy wheel."""
    import numpy as np
    from scipy.io import savemat

    n = 200
    t = np.arange(n) / 200.0
    signal = np.stack([np.sin(t * 6), np.cos(t * 6), t], axis=1) * 10
    data = np.zeros(2, dtype=[("NAME", object), ("SRATE", object), ("SIGNAL", object)])
    data[0] = ("TT", 200.0, signal)
    data[1] = ("JAW", 200.0, signal * 0.5)
    path = tmp_path / "utt.mat"
    savemat(path, {"utt": data})
    coll = _import(path)
    assert {ob["ema_coil"] for ob in coll.all_objects if "ema_coil" in ob} == {"TT", "JAW"}


# --------------------------------------------------------------------- geometry
def test_register_maxilla_and_prepare_mesh(scene, shared_data):
    _import(shared_data / "mocha/fsew0_001_reconstructed_binary.ema")
    assert bpy.ops.ema.apply_role_preset(preset="mocha") == {"FINISHED"}
    bpy.ops.wm.obj_import(filepath=str(shared_data / "artisynth/badinmaxilla.obj"))
    maxilla = bpy.context.selected_objects[0]
    maxilla.scale = (1000.0 * 0.001,) * 3  # metres in the file, metres in Blender
    scene.ema_rig.maxilla = maxilla
    assert bpy.ops.ema.register_maxilla() == {"FINISHED"}
    bpy.context.view_layer.objects.active = maxilla
    n = len(maxilla.data.vertices)
    assert bpy.ops.ema.prepare_mesh(target_vertices=n // 3) == {"FINISHED"}
    assert len(maxilla.data.vertices) < 0.5 * n


# --------------------------------------------------------------------- panels
class _Layout:
    """Stand-in for UILayout (panels cannot draw headless): every call returns the layout."""

    def __init__(self, log: list) -> None:
        object.__setattr__(self, "log", log)

    def __getattr__(self, name):
        def call(*args, **kwargs):
            self.log.append(name)
            return self

        return call

    def __setattr__(self, name, value) -> None:
        pass


def _draw_every_panel(ext) -> int:
    from types import SimpleNamespace

    panels = [cls for cls in sys.modules[f"{MODULE}.addon"].CLASSES if issubclass(cls, bpy.types.Panel)]
    for panel in panels:
        if hasattr(panel, "poll") and not panel.poll(bpy.context):
            continue
        panel.draw(SimpleNamespace(layout=_Layout([])), bpy.context)
    return len(panels)


def test_every_panel_draws_empty_imported_and_rigged(scene, ext, shared_data):
    assert _draw_every_panel(ext) >= 8
    _import(shared_data / "mocha/fsew0_001_reconstructed_binary.ema")
    _draw_every_panel(ext)
    assert bpy.ops.ema.build_rig() == {"FINISHED"}
    _draw_every_panel(ext)


# --------------------------------------------------------------------- live mode (LSL over loopback)
@pytest.fixture(scope="session")
def lsl(ext, tmp_path_factory):
    """pylsl from the zip's wheel, resolving on this machine only (set before liblsl reads its configuration)."""
    cfg = tmp_path_factory.mktemp("lsl") / "lsl_api.cfg"
    cfg.write_text("[multicast]\nResolveScope = machine\n[lab]\nKnownPeers = {127.0.0.1}\n[ports]\nIPv6 = disable\n")
    os.environ.setdefault("LSLAPICFG", str(cfg))
    import pylsl

    return pylsl


def test_pylsl_comes_from_the_zip_with_its_liblsl(lsl):
    assert "extensions" in Path(lsl.__file__).parts, lsl.__file__
    assert lsl.library_version() >= 116
    assert lsl.local_clock() > 0


@pytest.fixture
def stream(ext, lsl, shared_data):
    """The extension's own replay (``ema-rig stream``'s library function) in a thread, stopping by itself."""
    import uuid

    live = importlib.import_module(f"{MODULE}.ema_bvh.live_outlet")
    readers = importlib.import_module(f"{MODULE}.ema_bvh.readers")
    rec = readers.read_recording(shared_data / "ag501/0021.pos").frames(slice(0, 1500))
    name = f"ema-rig-stock-{uuid.uuid4().hex[:10]}"
    with live.replaying(rec, name, speed=2.0) as thread:
        yield rec, name
    assert not thread.is_alive()


def test_live_start_tick_stop_records(scene, ext, stream, tmp_path):
    import time

    import numpy as np

    rec, name = stream
    blender_live = importlib.import_module(f"{MODULE}.rigging.blender.live")
    settings = scene.ema_live
    settings.stream_name, settings.role_preset, settings.record_path = name, "ag501-reidy", str(tmp_path / "s.est")
    assert bpy.ops.ema.live_start() == {"FINISHED"}
    session = blender_live.active_session()
    _draw_every_panel(ext)
    for _ in range(3000):  # headless Blender runs no timers: tick as the timer does
        blender_live.tick()
        if session.recorder.n_samples >= 1000:
            break
        time.sleep(0.002)  # the outlet thread keeps sending meanwhile
    assert session.shown > 0 and session.latency_ms() is not None
    coil = session.coils[rec.index("Ch5")]
    got = session.recorder.recording()
    k = np.flatnonzero(got.valid[:, rec.index("Ch5")])[-1]
    assert np.allclose(np.array(coil.location), got.positions[k, rec.index("Ch5")] * 0.001, atol=1e-6)
    assert bpy.ops.ema.live_stop() == {"FINISHED"}
    assert coil.animation_data.action is not None
    back = importlib.import_module(f"{MODULE}.ema_bvh.readers").read_recording(tmp_path / "s.est")
    m = back.n_frames
    assert m >= 1000 and back.coils == rec.coils
    assert np.array_equal(back.valid, rec.valid[:m])
    assert np.allclose(back.positions[back.valid], rec.positions[:m][rec.valid[:m]], rtol=2e-7, atol=1e-5)


def test_live_start_without_a_stream_reports_one_line(scene, ext, lsl):
    scene.ema_live.stream_name, scene.ema_live.timeout = "no-such-ema-stream", 0.3
    assert "not found" in _one_line_error(bpy.ops.ema.live_start)
