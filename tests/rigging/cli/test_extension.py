"""The extension zip: built and validated by Blender's tool, installed, and working from the install."""

from __future__ import annotations

import os
import sys
import tomllib
import zipfile
from pathlib import Path

import numpy as np
import pytest

from ema_rig.ema_bvh import Recording
from ema_rig.ema_bvh import bvh as bvh_module
from ema_rig.rigging import cli
from ema_rig.rigging.cli.extension import (
    BUNDLED_WHEELS,
    PLATFORMS,
    ExtensionBuildError,
    build_extension,
    host_platform,
    wheel_platforms,
)

MODULE = "bl_ext.user_default.ema_rig"


@pytest.fixture
def installed(installed_extension):
    """The add-on installed from the zip (the session fixture ``installed_extension`` of conftest.py)."""
    return installed_extension


def _small_recording(n_frames: int = 60) -> Recording:
    rng = np.random.default_rng(11)
    axes = rng.normal(size=(n_frames, 3, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    valid = np.ones((n_frames, 3), bool)
    valid[10:15, 2] = False
    return Recording(coils=("T1", "T2", "JAW"), times=np.arange(n_frames) / 200.0,
                     positions=rng.uniform(-30, 30, (n_frames, 3, 3)), orientations=axes,
                     valid=valid, sample_rate=200.0)


# --------------------------------------------------------------------- the zip
def _generated(manifest: dict) -> dict:
    """What Blender's split build wrote for this zip's platform (``[build.generated]``)."""
    return manifest["build"]["generated"]


def test_zip_holds_the_package_and_its_wheels_not_the_tests(extension_zip):
    with zipfile.ZipFile(extension_zip) as zf:
        names = zf.namelist()
        manifest = tomllib.loads(zf.read("blender_manifest.toml").decode())
    for needed in ("__init__.py", "addon/__init__.py", "rigging/blender/coils.py", "ema_bvh/recording.py",
                   "rigging/cli/batch.py", "LICENSE"):
        assert needed in names
    for banned in ("tests/", "benchmarks/", "fixtures/", ".ci/", "__pycache__", ".egg-info", ".git"):
        assert not any(banned in n for n in names), banned
    assert "pyproject.toml" not in names
    generated = _generated(manifest)
    assert generated["platforms"] == [host_platform()]
    bundled = {w.split("/")[-1].split("-")[0].lower() for w in generated["wheels"]}
    assert bundled == {name.replace("-", "_") for name, _ in BUNDLED_WHEELS}
    for wheel in generated["wheels"]:
        assert wheel[2:] in names
        tags = wheel[:-4].split("-")[-1].split(".")
        assert any(host_platform() in wheel_platforms(t) for t in tags), wheel
    assert "numpy" not in bundled  # Blender ships it
    assert (manifest["id"], manifest["type"], manifest["blender_version_min"]) == ("ema_rig", "add-on", "4.2.0")
    assert not manifest["tagline"].endswith(".")
    assert "GNU GENERAL PUBLIC LICENSE" in zipfile.ZipFile(extension_zip).read("LICENSE").decode()


def test_wheel_platform_tags_map_to_blender_platforms():
    assert wheel_platforms("manylinux_2_27_x86_64") == {"linux-x64"}
    assert wheel_platforms("manylinux2014_x86_64") == {"linux-x64"}
    assert wheel_platforms("win_amd64") == {"windows-x64"}
    assert wheel_platforms("macosx_12_0_arm64") == {"macos-arm64"}
    assert wheel_platforms("macosx_10_9_universal2") == {"macos-arm64", "macos-x64"}
    assert wheel_platforms("any") == set(PLATFORMS)
    assert wheel_platforms("musllinux_1_2_x86_64") == set()


def test_every_platform_gets_its_own_zip_under_100_mb(tmp_path, extension_zip):
    """Built from the same wheel cache as the session's zip (the first build fetched them)."""
    zips = build_extension(tmp_path, platforms=list(PLATFORMS))
    assert [z.name for z in zips] == [f"ema_rig-0.1.0-{p.replace('-', '_')}.zip" for p in PLATFORMS]
    for platform, z in zip(PLATFORMS, zips, strict=True):
        assert z.stat().st_size < 100e6, (z.name, z.stat().st_size)
        with zipfile.ZipFile(z) as zf:
            generated = _generated(tomllib.loads(zf.read("blender_manifest.toml").decode()))
            assert generated["platforms"] == [platform]
            scipy = [w for w in generated["wheels"] if "/scipy-" in w]
            assert len(scipy) == 1 and scipy[0][2:] in zf.namelist()


def test_build_errors_are_clear(tmp_path):
    pytest.importorskip("bpy")
    bare = tmp_path / "bare"
    bare.mkdir()
    (bare / "__init__.py").write_text("")
    with pytest.raises(ExtensionBuildError, match=r"blender_manifest\.toml not found"):
        build_extension(tmp_path / "out", source_dir=bare)
    source = Path(__file__).resolve().parents[3] / "blender_manifest.toml"
    bad_id = source.read_text().replace('id = "ema_rig"', 'id = "Bad Id"')  # ids are lower_case identifiers
    assert "Bad Id" in bad_id
    (bare / "blender_manifest.toml").write_text(bad_id)
    with pytest.raises(ExtensionBuildError, match="failed"):
        build_extension(tmp_path / "out", source_dir=bare, wheels=())
    with pytest.raises(ExtensionBuildError, match="unknown platform"):
        build_extension(tmp_path / "out", platforms=["beos-x64"])
    assert not list((tmp_path / "out").glob("*.zip"))


def test_cli_builds_and_reports_errors_on_one_line(tmp_path, capsys):
    pytest.importorskip("bpy")
    assert cli.main(["extension", "build", "-o", str(tmp_path / "dist")]) == 0
    path, size = capsys.readouterr().out.strip().split("\t")
    out = Path(path)
    assert out.is_file() and out.name == f"ema_rig-0.1.0-{host_platform().replace('-', '_')}.zip"
    assert size.endswith(" MB")
    assert cli.main(["extension", "build", "-o", str(tmp_path), "--source-dir", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("ema-rig: error:") and err.count("\n") == 1


# --------------------------------------------------------------------- the installed add-on
def test_installed_as_extension_with_its_wheel(bpy, installed):
    assert installed.__name__ == MODULE
    assert MODULE in bpy.context.preferences.addons
    assert "import_recording" in dir(bpy.ops.ema) and "import_bvh" in dir(bpy.ops.ema)
    ops = sys.modules[f"{MODULE}.addon.ops_import"]
    assert ops.EMA_OT_import_recording.is_registered
    assert bpy.types.EMA_PT_recording.bl_category == "EMA"
    assert bpy.types.EMA_PT_recording.bl_space_type == "VIEW_3D"
    assert bpy.types.EMA_FH_recording.bl_import_operator == "ema.import_recording"
    assert hasattr(bpy.types.Scene, "ema_rig")
    menu_modules = {f.__module__ for f in bpy.types.TOPBAR_MT_file_import._dyn_ui_initialize()}
    assert ops.__name__ in menu_modules
    site = Path(os.environ["BLENDER_USER_RESOURCES"], "extensions", ".local", "lib")
    for module in ("trimesh", "scipy", "matplotlib", "tqdm"):
        assert list(site.glob(f"python3*/site-packages/{module}/__init__.py")), module


def test_every_class_follows_the_naming_convention(bpy, installed):
    classes = sys.modules[f"{MODULE}.addon"].CLASSES
    assert classes
    prefixes = {bpy.types.Operator: "OT", bpy.types.Panel: "PT", bpy.types.PropertyGroup: "PG",
                bpy.types.FileHandler: "FH", bpy.types.Menu: "MT", bpy.types.UIList: "UL"}
    for cls in classes:
        assert cls.is_registered, cls.__name__
        kind = next(code for base, code in prefixes.items() if issubclass(cls, base))
        prefix, _, rest = cls.__name__.partition(f"_{kind}_")
        assert prefix == "EMA" and rest, cls.__name__
        if kind == "OT":
            assert cls.bl_idname == f"ema.{rest}", cls.__name__
        elif kind != "PG":
            assert cls.bl_idname == cls.__name__


def test_import_operators_run_from_the_install(bpy, installed, tmp_path):
    from ema_rig.ema_bvh.carstens_write import write_pos

    rec = _small_recording()
    pos = tmp_path / "utt7.pos"
    write_pos(rec, pos, version="ag50x")
    assert bpy.ops.ema.import_recording(filepath=str(pos)) == {"FINISHED"}
    coils = sys.modules[f"{MODULE}.rigging.blender.coils"]
    coll = bpy.data.collections["EMA utt7"]
    assert bpy.context.scene.ema_rig.recording == coll
    found = coils.find_coils(coll)
    assert len(found) == 3  # coil names are not stored in a .pos: one empty per socket
    info = coils.recording_info(coll)
    assert info["sample_rate_hz"] == 200.0 and info["n_frames"] == 60
    assert info["invalid_fraction"] == pytest.approx(5 / 180)

    bvh = tmp_path / "utt8.bvh"
    with pytest.warns(UserWarning, match="held"):  # the JAW gap is held in the file
        bvh_module.write_bvh(rec, bvh)
    assert bpy.ops.ema.import_bvh(filepath=str(bvh), up="Y") == {"FINISHED"}
    t1 = coils.find_coils(bpy.data.collections["EMA utt8"])["T1"]
    bpy.context.scene.frame_set(1)
    np.testing.assert_allclose(t1.matrix_world.translation, rec.positions[0, 0] * 0.001, atol=1e-6)


def test_bad_file_reports_error_and_leaves_scene_unchanged(bpy, installed, tmp_path):
    bad = tmp_path / "broken.pos"
    bad.write_bytes(b"AG50xDATA_V003\nnot a size\n" + bytes(300))
    before = (len(bpy.data.objects), len(bpy.data.collections), len(bpy.data.actions))
    frame_range = (bpy.context.scene.frame_start, bpy.context.scene.frame_end)
    # An operator that reports ERROR and returns CANCELLED surfaces as RuntimeError in bpy.ops.
    with pytest.raises(RuntimeError, match=r"broken\.pos"):
        bpy.ops.ema.import_recording(filepath=str(bad))
    with pytest.raises(RuntimeError, match=r"missing\.bvh"):
        bpy.ops.ema.import_bvh(filepath=str(tmp_path / "missing.bvh"))
    assert (len(bpy.data.objects), len(bpy.data.collections), len(bpy.data.actions)) == before
    assert (bpy.context.scene.frame_start, bpy.context.scene.frame_end) == frame_range


def test_disable_and_enable_again(bpy, installed):
    import addon_utils

    addon_utils.disable(MODULE, default_set=True)
    assert "import_recording" not in dir(bpy.ops.ema)
    assert not hasattr(bpy.types.Scene, "ema_rig")
    addon_utils.enable(MODULE, default_set=True)
    assert "import_recording" in dir(bpy.ops.ema) and hasattr(bpy.types.Scene, "ema_rig")


def test_recording_panel_shows_rate_duration_coils_and_gaps(bpy, installed, tmp_path, draw_panel):
    panel = bpy.types.EMA_PT_recording
    log = draw_panel(panel)
    assert any("No recording" in kw.get("text", "") for name, _, kw in log if name == "label")

    coils = sys.modules[f"{MODULE}.rigging.blender.coils"]
    coils.add_recording(_small_recording(), name="shown", roles={"T1": "tongue_tip"})
    bpy.context.scene.ema_rig.show_coils = True
    texts = [kw.get("text", "") for name, _, kw in draw_panel(panel) if name == "label"]
    assert "Rate: 200 Hz" in texts
    assert "Duration: 0.30 s (60 samples)" in texts
    assert "Coils: 3" in texts
    assert f"Invalid: {100 * 5 / 180:.1f} %" in texts
    assert "tongue_tip" in texts and "T2" in texts
    assert any(name == "operator" and args[0] == "ema.import_recording" for name, args, _ in log)
