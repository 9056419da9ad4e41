"""Rig operators and panels, run from the installed extension: build, rebuild, presets, failures."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from ema_rig.ema_bvh import write_est
from ema_rig.ema_bvh.synth import synthetic_recording

pytestmark = pytest.mark.blender

MODULE = "bl_ext.user_default.ema_rig"
_PARTS = {"armature", "tongue", "mandible", "maxilla", "tongue_curve", "hook", "jaw_pivot", "marker"}


def _module(name: str):
    return sys.modules[f"{MODULE}.{name}"]


@pytest.fixture(scope="module")
def est_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "utt.ema"
    write_est(synthetic_recording(duration_s=1.0), path)
    return path


@pytest.fixture
def imported(bpy, installed_extension, est_file):
    """A scene holding the 1 s synthetic recording, imported by the operator."""
    assert bpy.ops.ema.import_recording(filepath=str(est_file)) == {"FINISHED"}
    return bpy.context.scene.ema_rig


def _counts(bpy) -> tuple[int, ...]:
    d = bpy.data
    return (len(d.objects), len(d.meshes), len(d.curves), len(d.armatures), len(d.collections), len(d.actions))


def _rig(bpy):
    return _module("rigging.blender.rig").find_rig(bpy.context.scene.ema_rig.recording)


def _reported(excinfo) -> str:
    """The message of an operator that reported an error (not one that crashed with a traceback)."""
    text = str(excinfo.value)
    assert text.startswith("Error: ") and "Traceback" not in text, text
    return text


# --------------------------------------------------------------------- registration
def test_rig_panels_and_properties_register(bpy, installed_extension):
    panels = [bpy.types.EMA_PT_rig, bpy.types.EMA_PT_rig_roles, bpy.types.EMA_PT_rig_meshes,
              bpy.types.EMA_PT_rig_options]
    for panel in panels:
        assert (panel.bl_category, panel.bl_space_type, panel.bl_region_type) == ("EMA", "VIEW_3D", "UI")
    assert bpy.types.EMA_PT_rig.bl_order > bpy.types.EMA_PT_recording.bl_order
    assert {p.bl_parent_id for p in panels[1:]} == {"EMA_PT_rig"}
    assert "build_rig" in dir(bpy.ops.ema) and "apply_role_preset" in dir(bpy.ops.ema)
    rig = bpy.context.scene.ema_rig.rig
    assert rig.bind_frame == -1 and rig.chain_bones == 10 and rig.tongue.source == "BUILTIN"
    assert rig.tongue.bl_rna.properties["filepath"].subtype == "FILE_PATH"
    assert not bpy.ops.ema.build_rig.poll()  # no recording yet


def test_import_fills_the_role_table(imported):
    table = {item.role: item.coil for item in imported.rig.roles}
    assert table["tongue_tip"] == "T1" and table["tongue_dorsum"] == "T3" and table["jaw"] == "jaw"
    assert [item.role for item in imported.rig.roles][:3] == ["tongue_tip", "tongue_blade", "tongue_dorsum"]


# --------------------------------------------------------------------- build and rebuild
def test_build_then_rebuild_replaces_the_rig(bpy, imported):
    assert bpy.ops.ema.build_rig() == {"FINISHED"}
    rig = _rig(bpy)
    assert rig is not None and len(rig.armature.data.bones) == 10
    parts = {ob.get("ema_rig_part") for ob in rig.collection.objects}
    assert _PARTS <= parts
    stored = json.loads(rig.collection["ema_rig_spec"])
    assert stored["roles"]["tongue_blade"] == "T2" and stored["chain_bones"] == 10
    first = _counts(bpy)
    names = sorted(ob.name for ob in rig.collection.objects)

    imported.rig.chain_bones = 6
    assert bpy.ops.ema.build_rig() == {"FINISHED"}
    coll = imported.recording
    assert len(_module("rigging.blender.rig").rig_collections(coll)) == 1
    assert len(_rig(bpy).armature.data.bones) == 6
    assert _counts(bpy) == first  # the old rig went, nothing left over
    assert sorted(ob.name for ob in _rig(bpy).collection.objects) == names  # no ".001" names


def test_options_reach_the_rig(bpy, imported):
    props = imported.rig
    props.tongue_curve = "SINGLE"
    props.markers = False
    props.hinge_mode = "GIVEN"
    props.hinge_mm = (0.0, 85.0, -22.0)
    props.bind_frame = 20
    props.skin_weights = "ENVELOPE"
    assert props.collision and bpy.ops.ema.build_rig() == {"FINISHED"}  # on by default
    assert [m.type for m in _rig(bpy).tongue.modifiers] == ["ARMATURE", "NODES"]  # the collision
    props.collision = False
    assert bpy.ops.ema.build_rig() == {"FINISHED"}
    rig = _rig(bpy)
    assert [m.type for m in rig.tongue.modifiers] == ["ARMATURE"] and rig.spec.collision is False
    assert len(rig.curves) == 1 and not rig.markers
    assert rig.bind_frame == 20
    np.testing.assert_allclose(rig.hinge.center_mm, (0.0, 85.0, -22.0))
    assert rig.spec.skin_weights == "envelope" and rig.spec.tongue_curve == "single"


def test_role_choice_and_presets(bpy, imported):
    props = imported.rig
    tip, blade = props.roles[0], props.roles[1]
    tip.coil_choice, blade.coil_choice = "T2", "T1"  # the enum writes the coil name
    assert (tip.coil, blade.coil) == ("T2", "T1")
    with pytest.raises(RuntimeError, match="mocha") as exc:  # none of the MOCHA names is in this recording
        bpy.ops.ema.apply_role_preset(preset="mocha")
    _reported(exc)
    assert tip.coil == "T2"
    assert bpy.ops.ema.apply_role_preset(preset="synthetic") == {"FINISHED"}
    assert (tip.coil, blade.coil) == ("T1", "T2")
    for item in props.roles:
        item.coil_choice = "NONE"
    assert all(item.coil == "" for item in props.roles)
    assert bpy.ops.ema.build_rig() == {"FINISHED"}  # empty table: roles detected from the names
    assert {item.role: item.coil for item in props.roles}["tongue_tip"] == "T1"  # and shown in the table
    assert bpy.ops.ema.apply_role_preset(preset="AUTO") == {"FINISHED"}


def test_mesh_object_from_the_scene(bpy, imported):
    """A maxilla picked as a scene object is used as it is (world space → mm), the object is left alone."""
    import bmesh

    mesh = bpy.data.meshes.new("my palate")
    bm = bmesh.new()
    bmesh.ops.create_cube(bm, size=0.02)
    bm.to_mesh(mesh)
    bm.free()
    ob = bpy.data.objects.new("my palate", mesh)
    bpy.context.scene.collection.objects.link(ob)
    ob.location = (0.0, 0.03, 0.01)
    imported.rig.maxilla.source = "OBJECT"
    imported.rig.maxilla.object = ob
    assert bpy.ops.ema.build_rig() == {"FINISHED"}
    maxilla = _rig(bpy).maxilla
    co = np.empty(3 * len(maxilla.data.vertices))
    maxilla.data.vertices.foreach_get("co", co)
    world = co.reshape(-1, 3) @ np.array(maxilla.matrix_world)[:3, :3].T + np.array(maxilla.matrix_world)[:3, 3]
    np.testing.assert_allclose(world.min(0), (-0.01, 0.02, 0.0), atol=1e-6)
    np.testing.assert_allclose(world.max(0), (0.01, 0.04, 0.02), atol=1e-6)
    assert "ema_rig_part" not in ob and ob.name in bpy.context.scene.objects
    props_rig = _module("addon.props_rig")  # the object picker offers plain meshes, not rig parts
    assert props_rig._is_plain_mesh(None, ob) and not props_rig._is_plain_mesh(None, maxilla)


# --------------------------------------------------------------------- failures
def test_failed_build_reports_and_leaves_the_scene(bpy, imported, tmp_path):
    assert bpy.ops.ema.build_rig() == {"FINISHED"}
    old = _rig(bpy).collection.name
    before = _counts(bpy)
    frame = bpy.context.scene.frame_current

    props = imported.rig
    props.tongue.source = "FILE"
    props.tongue.filepath = str(tmp_path / "missing.ply")
    with pytest.raises(RuntimeError, match=r"missing\.ply") as exc:
        bpy.ops.ema.build_rig()
    _reported(exc)
    assert _counts(bpy) == before

    bad = tmp_path / "garbage.ply"
    bad.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n")
    props.tongue.filepath = str(bad)
    with pytest.raises(RuntimeError, match=r"garbage\.ply") as exc:  # fails inside build_rig
        bpy.ops.ema.build_rig()
    _reported(exc)
    assert _counts(bpy) == before

    props.tongue.source = "BUILTIN"
    props.roles[0].coil = "XX"  # a coil that is not in the recording
    with pytest.raises(RuntimeError, match="XX") as exc:
        bpy.ops.ema.build_rig()
    _reported(exc)
    props.roles[0].coil = "T1"
    props.maxilla.source = "OBJECT"  # no object picked
    with pytest.raises(RuntimeError, match="maxilla") as exc:
        bpy.ops.ema.build_rig()
    _reported(exc)
    assert _counts(bpy) == before
    assert _rig(bpy).collection.name == old and bpy.context.scene.frame_current == frame


# --------------------------------------------------------------------- panels
def test_rig_panels_draw(bpy, installed_extension, est_file, draw_panel):
    log = draw_panel(bpy.types.EMA_PT_rig)
    assert any("Import a recording" in kw.get("text", "") for name, _, kw in log if name == "label")
    assert bpy.ops.ema.import_recording(filepath=str(est_file)) == {"FINISHED"}
    ops = [(args[0], kw.get("text")) for name, args, kw in draw_panel(bpy.types.EMA_PT_rig) if name == "operator"]
    assert ops == [("ema.build_rig", "Build Rig")]
    assert bpy.ops.ema.build_rig() == {"FINISHED"}
    ops = [(args[0], kw.get("text")) for name, args, kw in draw_panel(bpy.types.EMA_PT_rig) if name == "operator"]
    assert ops == [("ema.build_rig", "Rebuild Rig")]

    roles = [kw.get("text") for name, args, kw in draw_panel(bpy.types.EMA_PT_rig_roles)
             if name == "prop" and args[1] == "coil_choice"]
    # three more tongue rows behind the dorsum since issue 11 (two or more tongue coils, tip → back)
    assert roles[:6] == ["Tongue tip", "Tongue blade", "Tongue dorsum", "Tongue 4", "Tongue 5", "Tongue 6"]
    assert len(roles) == 10

    rig = bpy.context.scene.ema_rig.rig
    rig.mandible.source = "FILE"
    drawn = [args[1] for name, args, _ in draw_panel(bpy.types.EMA_PT_rig_meshes) if name == "prop"]
    assert drawn.count("source") == 3 and drawn.count("filepath") == 1 and "units" in drawn and "axes" in drawn
    drawn = [args[1] for name, args, _ in draw_panel(bpy.types.EMA_PT_rig_options) if name == "prop"]
    assert "hinge_mm" not in drawn and "chain_bones" in drawn
    assert "head_correct" in drawn and "jaw_mode" in drawn
    rig.hinge_mode = "GIVEN"
    drawn = [args[1] for name, args, _ in draw_panel(bpy.types.EMA_PT_rig_options) if name == "prop"]
    assert "hinge_mm" in drawn
