"""A BVH imported with Blender's own importer becomes coils and gets a rig, through the installed extension."""

from __future__ import annotations

import numpy as np
import pytest

from ema_rig.ema_bvh import write_bvh
from ema_rig.ema_bvh.synth import synthetic_recording

pytestmark = pytest.mark.blender


def test_blender_bvh_import_then_use_armature_then_build(bpy, installed_extension, tmp_path):
    rec = synthetic_recording(duration_s=0.5)
    path = tmp_path / "speaker.bvh"
    write_bvh(rec, path)
    bpy.ops.import_anim.bvh(filepath=str(path), target="ARMATURE", global_scale=0.001,
                            use_fps_scale=False, update_scene_fps=False)
    armature = bpy.context.active_object
    assert armature is not None and armature.type == "ARMATURE"
    assert bpy.ops.ema.use_armature(scale=1.0) == {"FINISHED"}
    recording = bpy.context.scene.ema_rig.recording
    assert recording is not None
    assert bpy.ops.ema.build_rig() == {"FINISHED"}

    module = installed_extension
    coils = module.rigging.blender.coils.find_coils(recording)
    assert set(coils) == set(rec.coils)
    scene = bpy.context.scene
    for sample in (0, 40, 99):
        scene.frame_set(scene.frame_start + sample)
        got = np.array(coils["T1"].matrix_world.translation) * 1000.0
        np.testing.assert_allclose(got, rec.position("T1")[sample], atol=0.05)
    assert module.rigging.blender.rig.find_rig(recording) is not None


def test_use_armature_needs_an_armature(bpy, installed_extension):
    bpy.ops.object.empty_add()
    assert not bpy.ops.ema.use_armature.poll()
