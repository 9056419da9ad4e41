"""Geometry operators from the installed extension: maxilla onto the EMA palate contour, clean and decimate."""

from __future__ import annotations

import numpy as np
import pytest

from ema_rig.ema_bvh import write_est
from ema_rig.ema_bvh.synth import synthetic_recording
from ema_rig.rigging.mesh.palate import palate_contour
from ema_rig.rigging.mesh.pointsets import apply_matrix, rotation_matrix

pytestmark = pytest.mark.blender

RMS_PROP = "ema_registration_rms_mm"


@pytest.fixture(scope="module")
def synth():
    return synthetic_recording(duration_s=1.0)


@pytest.fixture(scope="module")
def est_file(tmp_path_factory, synth):
    path = tmp_path_factory.mktemp("rec") / "utt.ema"
    write_est(synth, path)
    return path


@pytest.fixture
def imported(bpy, installed_extension, est_file):
    assert bpy.ops.ema.import_recording(filepath=str(est_file)) == {"FINISHED"}
    return bpy.context.scene.ema_rig


def _true_maxilla(synth) -> tuple[np.ndarray, np.ndarray]:
    """A maxilla (mm, EMA frame) whose oral surface holds the recording's palate contour exactly.

    A vault extruded across x from the contour (falling off sideways, so it has one
    midline) plus a tooth whose incisal tip is the upper-incisor ("ref") coil.
    """
    contour = palate_contour(synth, ["T1", "T2", "T3"], n_points=64)
    x0, n, rows = contour[0, 0], len(contour), 7
    v = np.array([[x, y, z - 0.03 * (x - x0) ** 2] for x in x0 + np.linspace(-15, 15, rows) for _, y, z in contour])
    f = [[i * n + j, i * n + j + 1, (i + 1) * n + j] for i in range(rows - 1) for j in range(n - 1)]
    f += [[i * n + j + 1, (i + 1) * n + j + 1, (i + 1) * n + j] for i in range(rows - 1) for j in range(n - 1)]
    tip = np.nanmedian(synth.positions[:, synth.index("ref")], axis=0)
    tip[0] = x0
    k = len(v)
    v = np.vstack([v, tip, tip + np.array([[-2.0, -1, 3], [2, -1, 3], [0, 2, 3]])])
    f += [[k, k + 1, k + 2], [k, k + 2, k + 3], [k, k + 3, k + 1], [k + 1, k + 3, k + 2]]
    return v, np.array(f)


def _displacement(deg: float, mm: float, direction_deg: float) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = rotation_matrix([np.radians(deg), 0.0, 0.0])
    a = np.radians(direction_deg)
    m[:3, 3] = [0.0, mm * np.cos(a), mm * np.sin(a)]
    return m


def _mesh_object(bpy, name: str, v_mm: np.ndarray, f: np.ndarray):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata((v_mm * 0.001).tolist(), [], f.tolist())
    ob = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(ob)
    return ob


def _world_mm(ob) -> np.ndarray:
    co = np.array([v.co[:] for v in ob.data.vertices])
    m = np.array(ob.matrix_world)
    return (co @ m[:3, :3].T + m[:3, 3]) * 1000.0


def test_geometry_panel_and_properties_register(bpy, installed_extension):
    panel = bpy.types.EMA_PT_geometry
    assert (panel.bl_category, panel.bl_order) == ("EMA", 15)
    assert bpy.types.EMA_PT_rig.bl_order < panel.bl_order < bpy.types.EMA_PT_evaluate.bl_order
    settings = bpy.context.scene.ema_rig
    assert settings.maxilla is None and settings.use_incisor and not settings.carry_selected
    assert settings.target_vertices == 7000
    assert not bpy.ops.ema.register_maxilla.poll()  # no recording yet


@pytest.mark.parametrize("deg, direction", [(10.0, 60.0), (-10.0, 200.0)])
def test_register_maxilla_undoes_a_known_displacement(bpy, imported, synth, deg, direction):
    v, f = _true_maxilla(synth)
    d = _displacement(deg, 10.0, direction)
    maxilla = _mesh_object(bpy, "Maxilla", apply_matrix(d, v), f)
    tongue = _mesh_object(bpy, "MRI tongue", apply_matrix(d, v[:50] - [0, 0, 10]), f[:10])
    other = _mesh_object(bpy, "Unselected", v[:50], f[:10])
    for ob in (maxilla, tongue):
        ob.select_set(True)
    bpy.context.view_layer.objects.active = maxilla
    imported.maxilla, imported.carry_selected = maxilla, True
    before = float(np.sqrt(np.mean(np.sum((_world_mm(maxilla) - v) ** 2, axis=1))))
    assert before > 5.0

    assert bpy.ops.ema.register_maxilla() == {"FINISHED"}
    bpy.context.view_layer.update()
    rms_disp = float(np.sqrt(np.mean(np.sum((_world_mm(maxilla) - v) ** 2, axis=1))))
    assert rms_disp < 1.0, rms_disp
    np.testing.assert_allclose(_world_mm(tongue), v[:50] - [0, 0, 10], atol=2.0)  # carried along
    np.testing.assert_allclose(_world_mm(other), v[:50], atol=1e-4)  # not selected: left alone
    assert 0.0 <= maxilla[RMS_PROP] < 1.0
    # picked as the rig's maxilla, the registered object is used where it is (not moved with a tongue mesh)
    assert maxilla.get("ema_registered") and tongue.get("ema_registered") and not other.get("ema_registered")
    import sys

    spec_from_props = sys.modules["bl_ext.user_default.ema_rig.addon.rig_spec"].spec_from_props
    rig_props = imported.rig
    rig_props.maxilla.source, rig_props.maxilla.object = "OBJECT", maxilla
    spec = spec_from_props(rig_props, imported.recording)
    assert spec.maxilla_frame == "recording" and spec.mandible_frame == "tongue"
    rig_props.maxilla.object = other
    assert spec_from_props(rig_props, imported.recording).maxilla_frame == "tongue"


def test_register_without_landmark_puts_the_palate_on_the_contour(bpy, imported, synth):
    from scipy.spatial import cKDTree

    v, f = _true_maxilla(synth)
    maxilla = _mesh_object(bpy, "Maxilla", apply_matrix(_displacement(8.0, 6.0, 120.0), v), f)
    imported.maxilla, imported.use_incisor = maxilla, False
    contour = palate_contour(synth, ["T1", "T2", "T3"], n_points=64)
    gap_before = np.median(cKDTree(_world_mm(maxilla)).query(contour)[0])
    assert bpy.ops.ema.register_maxilla() == {"FINISHED"}
    bpy.context.view_layer.update()
    gap = np.median(cKDTree(_world_mm(maxilla)).query(contour)[0])
    assert gap < 2.0 < gap_before, (gap, gap_before)


def test_register_without_maxilla_cancels_and_changes_nothing(bpy, imported, synth):
    v, f = _true_maxilla(synth)
    ob = _mesh_object(bpy, "Maxilla", v + np.array([0.0, 5, 5]), f)
    ob.select_set(True)
    before = np.array(ob.matrix_world)
    with pytest.raises(RuntimeError, match="Choose the maxilla"):
        bpy.ops.ema.register_maxilla()
    np.testing.assert_array_equal(np.array(ob.matrix_world), before)
    assert RMS_PROP not in ob


def test_register_without_tongue_roles_reports(bpy, imported, synth):
    v, f = _true_maxilla(synth)
    imported.maxilla = _mesh_object(bpy, "Maxilla", v, f)
    for item in imported.rig.roles:  # roles without tongue coils: no contour can be made
        if item.role.startswith("tongue"):
            item.coil = ""
    assert any(item.coil for item in imported.rig.roles)  # jaw, lips, … still assigned
    with pytest.raises(RuntimeError, match="no tongue coils"):
        bpy.ops.ema.register_maxilla()
    assert np.allclose(np.array(imported.maxilla.matrix_world), np.eye(4))


def test_prepare_mesh_decimates_a_dense_sphere(bpy, installed_extension):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=200, ring_count=100, radius=0.02)
    ob = bpy.context.active_object
    old = ob.data
    mat = bpy.data.materials.new("bone")
    old.materials.append(mat)
    n0 = len(old.vertices)
    assert n0 > 19_000
    assert bpy.ops.ema.prepare_mesh(target_vertices=2000) == {"FINISHED"}
    assert ob.data.name == "Sphere" and len(bpy.data.meshes) == 1  # the old mesh went
    n = len(ob.data.vertices)
    assert abs(n - 2000) <= 0.05 * 2000, n
    assert ob.data.materials[0] == mat
    r = np.linalg.norm(_world_mm(ob), axis=1)
    assert np.abs(r - 20.0).max() < 0.5  # still the 20 mm sphere


def test_prepare_mesh_needs_a_mesh(bpy, installed_extension):
    assert not bpy.ops.ema.prepare_mesh.poll()
    bpy.ops.object.empty_add()
    assert not bpy.ops.ema.prepare_mesh.poll()
