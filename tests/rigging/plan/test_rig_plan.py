"""The rig plan (pure numpy): hooks per control point, curves and joints, weights, meshes, errors."""

from __future__ import annotations

import numpy as np
import pytest

from ema_rig.ema_bvh import EmaFormatError
from ema_rig.ema_bvh.synth import synthetic_speaker
from ema_rig.rigging.geometry.nurbs import eval_nurbs
from ema_rig.rigging.plan.rig_plan import N_ROOT, plan_rig, through_point_hooks
from ema_rig.rigging.plan.spec import RigSpec


@pytest.fixture(scope="module")
def rec():
    return synthetic_speaker(duration_s=2.0)[0]


def _spec(rec, **kw) -> RigSpec:
    return RigSpec.from_recording(rec, **kw)


def test_through_point_hooks_variants(rec):
    root, rest = slice(0, N_ROOT), [{"tongue_dorsum": 1.0}, {"tongue_blade": 1.0}, {"tongue_tip": 1.0}]
    h = through_point_hooks(_spec(rec), has_jaw=True)
    assert h[root] == [{"jaw": 0.5, "tongue_dorsum": 0.5}] * N_ROOT and h[N_ROOT:] == rest
    assert through_point_hooks(_spec(rec, root_dorsum_share=0.2), True)[0] == pytest.approx(
        {"jaw": 0.8, "tongue_dorsum": 0.2})
    assert through_point_hooks(_spec(rec, root_follows_jaw=False), True)[0] == {"tongue_dorsum": 0.5}
    assert through_point_hooks(_spec(rec, root_follows_jaw=False, root_dorsum_share=0.0), True)[0] == {}
    assert through_point_hooks(_spec(rec, root_dorsum_share=0.0), True)[0] == {"jaw": 1.0}
    assert through_point_hooks(_spec(rec), has_jaw=False)[0] == {"tongue_dorsum": 1.0}


def test_segment_plan_puts_coils_on_curve_ends_and_joints(rec):
    plan = plan_rig(rec, _spec(rec, chain_bones=12))
    q = plan.through_mm
    assert len(plan.curves) == len(q) - 1 == 4
    assert sum(c.n_bones for c in plan.curves) == plan.n_bones == 12
    coils = {r: rec.positions[plan.bind_frame, rec.index(c)] for r, c in plan.roles.items()}
    np.testing.assert_allclose(q[-3:], [coils["tongue_dorsum"], coils["tongue_blade"], coils["tongue_tip"]])
    hooks = through_point_hooks(plan.spec, True)
    first = 0
    for k, c in enumerate(plan.curves):
        np.testing.assert_allclose(c.points_mm[[0, 3]], q[[k, k + 1]])
        assert c.hooks == [hooks[k], hooks[k], hooks[k + 1], hooks[k + 1]]
        np.testing.assert_allclose(plan.joints_mm[first], q[k], atol=1e-9)  # each through point is a joint
        first += c.n_bones
    np.testing.assert_allclose(plan.joints_mm[-1], q[-1])
    assert plan.weights.shape == (len(plan.tongue_vertices_mm), 12)
    np.testing.assert_allclose(plan.weights.sum(axis=1), 1.0, atol=1e-5)
    assert plan.has_jaw and not plan.hinge.fallback and plan.envelope_mm is None
    assert len(plan.mandible_faces) and len(plan.maxilla_faces)


def test_single_curve_plan_passes_through_coils(rec):
    plan = plan_rig(rec, _spec(rec, tongue_curve="single", skin_weights="envelope", chain_bones=7))
    (curve,) = plan.curves
    assert len(curve.points_mm) == len(plan.through_mm) and curve.n_bones == 7 == plan.n_bones
    dense = eval_nurbs(curve.points_mm, 4, 20000)
    gaps = np.linalg.norm(dense[None] - plan.through_mm[:, None], axis=2).min(axis=1)
    assert gaps.max() < 0.01
    rh, rt, dist = plan.envelope_mm
    assert np.all(rh > 0) and np.all(rt > 0) and np.all(dist >= plan.spec.envelope_distance_mm)
    assert np.all(plan.weights.sum(axis=1) > 0)


def test_no_jaw_and_never_valid_jaw(rec):
    nojaw = rec.select(["T1", "T2", "T3", "ref"])
    plan = plan_rig(nojaw, RigSpec.from_recording(nojaw))
    assert not plan.has_jaw and plan.hinge.fallback
    assert plan.curves[0].hooks[0] == {"tongue_dorsum": 1.0}
    valid = rec.valid.copy()
    valid[:, rec.index("jaw")] = False
    dead = rec.replace(valid=valid)
    plan = plan_rig(dead, RigSpec.from_recording(rec))
    assert not plan.has_jaw and "jaw" not in plan.roles and any("never valid" in n for n in plan.notes)


def test_plan_errors(rec, tmp_path):
    with pytest.raises(EmaFormatError, match="no such mesh"):
        plan_rig(rec, _spec(rec, maxilla_mesh=tmp_path / "none.ply"))
    with pytest.raises(ValueError, match="outside"):
        plan_rig(rec, _spec(rec, bind_frame=rec.n_frames))
    valid = rec.valid.copy()
    valid[5, 0] = False
    with pytest.raises(ValueError, match="not valid"):
        plan_rig(rec.replace(valid=valid), _spec(rec, bind_frame=5))
    with pytest.raises(ValueError, match="mesh parts"):
        plan_rig(rec, _spec(rec), meshes={"teeth": (np.zeros((3, 3)), np.zeros((1, 3), int))})
    with pytest.raises(ValueError, match="one bone per segment"):
        plan_rig(rec, _spec(rec, chain_bones=3))
    with pytest.raises(ValueError, match="not in the recording"):
        plan_rig(rec, RigSpec(roles={"tongue_tip": "T1", "tongue_blade": "T2", "tongue_dorsum": "T9"}))


def test_user_meshes_share_the_tongue_placement(rec, shared_data):
    art = shared_data / "artisynth"
    spec = _spec(rec, tongue_mesh=art / "badintongue.obj", tongue_axes="artisynth",
                 mandible_mesh=art / "badinjaw.obj", mandible_axes="artisynth",
                 maxilla_mesh=art / "badinmaxilla.obj", maxilla_axes="artisynth")
    plan = plan_rig(rec, spec)
    assert plan.placement is not None
    edges = np.linalg.norm(np.diff(plan.tongue_vertices_mm[plan.tongue_faces], axis=1), axis=2)
    assert np.median(edges) < 2.0  # the 6 mm ArtiSynth tongue was subdivided
    from ema_rig.rigging.mesh.io import load_mesh

    jaw, jaw_faces = load_mesh(art / "badinjaw.obj", axes="artisynth")
    maxilla, maxilla_faces = load_mesh(art / "badinmaxilla.obj", axes="artisynth")
    # one rigid motion for both: distances within and between the two meshes are kept
    i, j = np.arange(0, len(jaw), 97), np.arange(0, len(maxilla), 89)
    before = np.linalg.norm(jaw[i][:, None] - maxilla[j][None], axis=2)
    after = np.linalg.norm(plan.mandible_vertices_mm[i][:, None] - plan.maxilla_vertices_mm[j][None], axis=2)
    np.testing.assert_allclose(after, before, atol=1e-6)
    assert not np.allclose(plan.mandible_vertices_mm, jaw)
    # the same arrays given directly give the same plan
    again = plan_rig(rec, _spec(rec, tongue_mesh=art / "badintongue.obj", tongue_axes="artisynth"),
                     meshes={"mandible": (jaw, jaw_faces), "maxilla": (maxilla, maxilla_faces)})
    np.testing.assert_allclose(again.mandible_vertices_mm, plan.mandible_vertices_mm)
    np.testing.assert_array_equal(again.maxilla_faces, maxilla_faces)
    # a maxilla registered into the recording's frame stays where it is; the mandible still moves
    registered = plan_rig(rec, _spec(rec, tongue_mesh=art / "badintongue.obj", tongue_axes="artisynth",
                                     maxilla_frame="recording"),
                          meshes={"mandible": (jaw, jaw_faces), "maxilla": (maxilla, maxilla_faces)})
    np.testing.assert_array_equal(registered.maxilla_vertices_mm, maxilla)
    np.testing.assert_allclose(registered.mandible_vertices_mm, plan.mandible_vertices_mm)
    with pytest.raises(ValueError, match="maxilla_frame"):
        _spec(rec, maxilla_frame="scanner")


def test_plan_imports_without_bpy():
    import subprocess
    import sys

    code = "import sys; sys.modules['bpy'] = None; sys.modules['mathutils'] = None\nimport ema_rig.rigging.plan.rig_plan\n"
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
