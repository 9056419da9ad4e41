"""The Blender rig: hooks follow the coils, bones lie on the curves, the tongue mesh tracks, the jaw hinges.

Measured by stepping the scene to the exact (sub)frames of recording samples and
reading the evaluated curves (``to_curve(apply_modifiers=True)``), pose bones,
the evaluated tongue mesh and the jaw pivot's world matrix.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from ema_rig.ema_bvh import EmaFormatError, Recording, read_recording
from ema_rig.ema_bvh.synth import synthetic_speaker
from ema_rig.rigging.geometry.hinge import jaw_angle, rotate_about_hinge
from ema_rig.rigging.geometry.nurbs import blender_sample_count
from ema_rig.rigging.geometry.roles import ROLE_PRESETS, TONGUE_ROLES
from ema_rig.rigging.plan.spec import RigSpec

pytestmark = pytest.mark.blender

SYN_ROLES = {"T1": "tongue_tip", "T2": "tongue_blade", "T3": "tongue_dorsum", "jaw": "jaw"}
POOLS = ("objects", "meshes", "curves", "armatures", "actions", "collections", "node_groups")


@pytest.fixture
def br(bpy):
    from ema_rig.rigging.blender import rig as blender_rig

    return blender_rig


@pytest.fixture(scope="module")
def synth3() -> Recording:
    return synthetic_speaker(duration_s=3.0)[0]


def _goto(scene, frame: float) -> None:
    whole = math.floor(frame)
    scene.frame_set(int(whole), subframe=float(frame - whole))


def _loc(ob) -> np.ndarray:
    return np.array(ob.matrix_world.translation[:], dtype=np.float64)


def _control_points(bpy, ob) -> np.ndarray:
    dg = bpy.context.evaluated_depsgraph_get()
    ev = ob.evaluated_get(dg)
    crv = ev.to_curve(dg, apply_modifiers=True)
    pts = np.array([p.co[:3] for p in crv.splines[0].points], dtype=np.float64)
    ev.to_curve_clear()
    return pts


def _joints(rig) -> np.ndarray:
    pose = rig.armature.pose.bones
    mw = np.array(rig.armature.matrix_world)
    j = np.array([b.head[:] for b in pose] + [pose[-1].tail[:]])
    return j @ mw[:3, :3].T + mw[:3, 3]


def _pivot_angle(pivot) -> float:
    m = pivot.matrix_world
    return math.degrees(math.atan2(m[2][1], m[1][1]))  # direction of the pivot's +Y in the y-z plane


def _track(bpy, rig, coll, n_samples: int = 60) -> dict[str, np.ndarray]:
    """Coils, hooked points, nearest tongue vertices and jaw angles at evenly spread samples (metres)."""
    from ema_rig.rigging.blender.coils import find_coils
    from ema_rig.rigging.blender.rig_read import sample_frames

    scene = bpy.context.scene
    frames = sample_frames(coll)
    coils = find_coils(coll)
    roles = rig.spec.roles
    names = [roles[r] for r in TONGUE_ROLES]
    jaw = coils[roles["jaw"]] if rig.jaw_pivot is not None else None
    _goto(scene, rig.bind_scene_frame)
    rest = np.array([v.co[:] for v in rig.tongue.data.vertices])
    dist, near = cKDTree(rest).query(np.array([_loc(coils[c]) for c in names]))
    out: dict[str, list] = {k: [] for k in ("coil", "vertex", "points", "angle", "jaw", "mandible", "pivot")}
    mandible0 = np.array(rig.mandible.matrix_world) @ np.append(rig.mandible.data.vertices[0].co[:], 1.0)
    samples = np.unique(np.concatenate([[rig.bind_frame], np.linspace(0, len(frames) - 1, n_samples).astype(int)]))
    for k in samples:
        _goto(scene, float(frames[k]))
        ev = rig.tongue.evaluated_get(bpy.context.evaluated_depsgraph_get()).data
        out["vertex"].append([ev.vertices[i].co[:] for i in near])
        out["coil"].append([_loc(coils[c]) for c in names])
        out["points"].append([_control_points(bpy, c) for c in rig.curves])
        out["mandible"].append((np.array(rig.mandible.matrix_world)
                                @ np.append(rig.mandible.data.vertices[0].co[:], 1.0))[:3])
        if jaw is not None:
            out["angle"].append(_pivot_angle(rig.jaw_pivot))
            out["jaw"].append(_loc(jaw))
            out["pivot"].append(np.array(rig.jaw_pivot.matrix_world))
    res = {k: np.array(v) for k, v in out.items()}
    res["samples"], res["near_mm"], res["mandible0"] = samples, dist * 1000, mandible0[:3]
    res["bind_row"] = int(np.flatnonzero(samples == rig.bind_frame)[0])
    return res


def _correlations(track: dict[str, np.ndarray]) -> np.ndarray:
    """Per coil and axis Pearson r of coil vs nearest vertex (NaN where the coil moves < 0.1 mm std)."""
    c, v = track["coil"], track["vertex"]
    r = np.full((3, 3), np.nan)
    for j in range(3):
        for a in range(3):
            if c[:, j, a].std() * 1000 >= 0.1:
                r[j, a] = np.corrcoef(c[:, j, a], v[:, j, a])[0, 1]
    return r


def _through_targets(rig) -> list[list[int]]:
    """For each curve, the through-point index of each control point (segments: k, k, k+1, k+1)."""
    if len(rig.curves) == 1:
        return [list(range(5))]
    return [[k, k, k + 1, k + 1] for k in range(len(rig.curves))]


def _carried(track, point_bind: np.ndarray) -> np.ndarray:
    """Where a point fixed to the jaw pivot at the bind sample is at every tracked sample ``(F, 3)``."""
    piv = track["pivot"]
    rel = np.linalg.inv(piv[track["bind_row"]]) @ np.append(point_bind, 1.0)
    return (piv @ rel)[:, :3]


def _check_hooks(track, rig, has_jaw: bool, share: float = 0.5) -> None:
    """Tongue-coil points move exactly with their coil; root points by the hinge rotation and dorsum share."""
    b = track["bind_row"]
    coil_d = track["coil"] - track["coil"][b]  # (F, 3, 3): tip, blade, dorsum
    by_through = {2: coil_d[:, 2], 3: coil_d[:, 1], 4: coil_d[:, 0]}
    for k, through in enumerate(_through_targets(rig)):
        pts = track["points"][:, k]
        disp = pts - pts[b]
        for i, t in enumerate(through):
            if t in by_through:
                np.testing.assert_allclose(disp[:, i], by_through[t], atol=1e-6)
            elif has_jaw:  # carried by the mandible (rotation about the hinge, plus its translation with jaw="full")
                rot = _carried(track, pts[b, i]) - pts[b, i]
                np.testing.assert_allclose(disp[:, i], (1 - share) * rot + share * coil_d[:, 2], atol=1e-6)
            else:
                np.testing.assert_allclose(disp[:, i], coil_d[:, 2], atol=1e-6)


def _check_joints_on_curves(bpy, rig, frames: list[float]) -> float:
    """Largest distance (mm) from a chain joint to its evaluated curve, tessellated at resolution 400.

    The dense curves are copies of the rig's curves (same hooks), so the rig itself is not edited.
    """
    scene = bpy.context.scene
    dense_obs = []
    for crv_ob in rig.curves:
        copy = crv_ob.copy()
        copy.data = crv_ob.data.copy()
        copy.data.resolution_u = copy.data.splines[0].resolution_u = 400
        scene.collection.objects.link(copy)
        dense_obs.append(copy)
    counts = [next(c for b in rig.armature.pose.bones for c in b.constraints if c.target == crv).chain_count
              for crv in rig.curves]
    worst = 0.0
    try:
        for f in frames:
            _goto(scene, f)
            joints = _joints(rig)
            first = 0
            for dense_ob, count in zip(dense_obs, counts, strict=True):
                ev = dense_ob.evaluated_get(bpy.context.evaluated_depsgraph_get())
                me = ev.to_mesh()
                dense = np.array([v.co[:] for v in me.vertices]) @ np.array(dense_ob.matrix_world)[:3, :3].T
                ev.to_mesh_clear()
                assert len(dense) == blender_sample_count(len(dense_ob.data.splines[0].points), 4, 400)
                a, b = dense[:-1], dense[1:]
                for p in joints[first:first + count + 1]:
                    t = np.clip(np.einsum("ij,ij->i", p - a, b - a) / np.einsum("ij,ij->i", b - a, b - a), 0, 1)
                    worst = max(worst, float(np.linalg.norm(a + t[:, None] * (b - a) - p, axis=1).min()))
                first += count
    finally:
        for ob in dense_obs:
            data = ob.data
            bpy.data.objects.remove(ob)
            bpy.data.curves.remove(data)
    return worst * 1000


def _counts(bpy) -> dict[str, int]:
    return {k: len(getattr(bpy.data, k)) for k in POOLS}


# ----------------------------------------------------------------------------- synthetic speaker
@pytest.mark.parametrize("dims", [3, 2])
def test_synthetic_rig_tracks_coils(bpy, br, synth3, dims):
    from ema_rig.rigging.blender.coils import add_recording

    rec = synth3
    if dims == 2:  # midsagittal data: x = 0 for every coil, no orientations
        pos = rec.positions.copy()
        pos[..., 0] = 0.0
        rec = rec.replace(positions=pos, orientations=None)
    coll = add_recording(rec, name="syn", roles=SYN_ROLES)
    scene = bpy.context.scene
    scene.frame_set(37)
    rig = br.build_rig(coll)  # roles from the coils' ema_role
    assert scene.frame_current == 37 and scene.frame_subframe == 0.0
    assert rig.collection.name == "EMA rig syn" and rig.collection.name in coll.children
    parts = {o.name: o["ema_rig_part"] for o in rig.collection.objects}
    assert parts["EMA tongue rig"] == "armature" and parts["EMA tongue"] == "tongue"
    assert parts["EMA mandible"] == "mandible" and parts["EMA maxilla"] == "maxilla"
    assert parts["EMA jaw hinge"] == "jaw_pivot" and parts["EMA marker T1"] == "marker"
    assert [c.name for c in rig.curves] == [f"EMA tongue curve {k}" for k in range(1, 5)]
    assert all(o["ema_recording"] == "syn" for o in rig.collection.objects)
    assert set(rig.markers) == set(rec.coils)
    assert {m.data.name for m in rig.markers.values()} == {"EMA marker"}  # one shared sphere
    _goto(scene, 250.5)
    for coil, marker in rig.markers.items():
        np.testing.assert_allclose(_loc(marker), _loc(coll.all_objects[f"EMA {coil}"]), atol=1e-9)
    scene.frame_set(37)
    assert RigSpec.from_dict(__import__("json").loads(rig.collection["ema_rig_spec"])) == rig.spec
    assert rig.spec.roles == {v: k for k, v in SYN_ROLES.items()}
    assert len(rig.armature.data.bones) == rig.spec.chain_bones == 10
    assert rig.mandible.parent == rig.jaw_pivot and rig.maxilla.parent is None
    bones = [b.name for b in rig.armature.data.bones]
    groups = [g.name for g in rig.tongue.vertex_groups]
    assert groups[:len(bones)] == bones  # then the collision's own groups, which no bone uses
    assert set(groups[len(bones):]) == ({"EMA collision", "EMA collision facing"} if rig.spec.collision else set())
    assert rig.tongue.modifiers[0].type == "ARMATURE" and rig.tongue.modifiers[0].object == rig.armature

    track = _track(bpy, rig, coll)
    _check_hooks(track, rig, has_jaw=True)
    # the pivot turns exactly as the jaw coil about the hinge (relative to the bind sample)
    b = track["bind_row"]
    expect = jaw_angle(track["jaw"], rig.hinge.center_mm * rig.scale, rest_mm=track["jaw"][b])
    delta = track["angle"] - track["angle"][b]
    np.testing.assert_allclose(np.mod(delta - expect + 180, 360) - 180, 0, atol=0.01)
    # the mandible moves with it, and (jaw="full", the default) its incisor point lands on the coil
    np.testing.assert_allclose(track["mandible"], _carried(track, track["mandible"][b]), atol=1e-6)
    np.testing.assert_allclose(_carried(track, track["jaw"][b]), track["jaw"], atol=1e-6)
    assert np.ptp(track["angle"]) > 1.0  # the jaw really moved
    r = _correlations(track)
    assert np.nanmin(r) >= 0.95, r
    if dims == 2:
        assert np.isnan(r[:, 0]).all()
    err = np.linalg.norm(track["coil"] - track["vertex"], axis=2).mean(axis=0) * 1000
    assert err.max() < 1.5, err
    frames = [rig.bind_scene_frame, *(float(f) for f in np.linspace(1, scene.frame_end, 4))]
    assert _check_joints_on_curves(bpy, rig, frames) < 0.05


def test_hinge_option_is_a_pure_rotation(bpy, br, synth3):
    """``jaw="hinge"`` keeps the LOCKED_TRACK hinge: the mandible only turns about the hinge axis."""
    from ema_rig.rigging.blender.coils import add_recording

    coll = add_recording(synth3, name="syn", roles=SYN_ROLES)
    spec = RigSpec(roles={v: k for k, v in SYN_ROLES.items()}, references=("ref", "nose", "head_left", "head_right"),
                   jaw="hinge", collision=False)
    rig = br.build_rig(coll, spec)
    assert [c.type for c in rig.jaw_pivot.constraints] == ["LOCKED_TRACK"]
    track = _track(bpy, rig, coll, 30)
    _check_hooks(track, rig, has_jaw=True)
    expect = jaw_angle(track["jaw"], rig.hinge.center_mm * rig.scale)
    np.testing.assert_allclose(np.mod(track["angle"] - expect + 180, 360) - 180, 0, atol=0.01)
    delta = track["angle"] - track["angle"][track["bind_row"]]
    mand = rotate_about_hinge(track["mandible"][track["bind_row"]][None], rig.hinge.center_mm * rig.scale, delta)
    np.testing.assert_allclose(track["mandible"], mand[:, 0], atol=1e-6)


def test_recording_input_single_curve_envelope(bpy, br, synth3):
    rec = synth3.frames(slice(0, 400))
    spec = RigSpec.from_recording(rec, tongue_curve="single", skin_weights="envelope", volume_preserve=True,
                                  chain_bones=8, markers=False)
    rig = br.build_rig(rec, spec)
    from ema_rig.rigging.blender.coils import recording_collections

    (coll,) = recording_collections()
    assert [c.name for c in rig.curves] == ["EMA tongue curve"] and not rig.markers
    (con,) = [c for b in rig.armature.pose.bones for c in b.constraints]
    assert (con.type, con.chain_count, con.xz_scale_mode) == ("SPLINE_IK", 8, "VOLUME_PRESERVE")
    bones = rig.armature.data.bones
    assert all(b.head_radius > 0 and b.envelope_distance >= 0.01 - 1e-9 for b in bones)
    track = _track(bpy, rig, coll, 40)
    _check_hooks(track, rig, has_jaw=True)
    assert _check_joints_on_curves(bpy, rig, [rig.bind_scene_frame, 120.0]) < 0.05
    r = _correlations(track)
    assert np.nanmin(r) >= 0.8, r  # one curve + envelopes: the coils' vertices average several bones


def test_without_jaw_coil(bpy, br, synth3):
    from ema_rig.rigging.blender.coils import add_recording

    rec = synth3.frames(slice(0, 300)).select(["T1", "T2", "T3", "upperlip", "ref"])
    coll = add_recording(rec, name="nojaw")
    rig = br.build_rig(coll)
    assert rig.jaw_pivot is None and "jaw" not in rig.spec.roles
    assert rig.mandible.parent is None and rig.hinge.fallback
    assert not [o for o in rig.collection.objects if o.get("ema_rig_part") == "jaw_pivot"]
    for crv in rig.curves:
        assert {m.object.name for m in crv.modifiers} <= {"EMA hook T1", "EMA hook T2", "EMA hook T3"}
    track = _track(bpy, rig, coll, 30)
    _check_hooks(track, rig, has_jaw=False)
    np.testing.assert_allclose(track["mandible"] - track["mandible"][0], 0.0, atol=1e-9)  # static
    assert np.nanmin(_correlations(track)) >= 0.95


def test_rebuild_replaces_and_names(bpy, br, synth3):
    from ema_rig.rigging.blender.coils import add_recording

    rec = synth3.frames(slice(0, 200))
    coll = add_recording(rec, name="a", roles=SYN_ROLES)
    first = br.build_rig(coll)
    after_first = _counts(bpy)
    second = br.build_rig(coll, RigSpec.from_recording(rec, chain_bones=8))
    assert br.rig_collections(coll) == [second.collection]
    assert second.tongue.name == "EMA tongue" and second.armature.name == "EMA tongue rig"
    assert second.collection.name == "EMA rig a" and len(second.armature.data.bones) == 8
    assert _counts(bpy) == after_first
    with pytest.raises(ReferenceError):
        first.tongue.name  # noqa: B018 - the old rig is gone
    found = br.find_rig(coll)
    assert found.tongue == second.tongue and found.curves == second.curves and found.spec == second.spec
    other = add_recording(rec, name="b", roles=SYN_ROLES)
    rig_b = br.build_rig(other)
    assert rig_b.tongue.name == "EMA tongue.001" and rig_b.collection.name == "EMA rig b"
    assert second.tongue.name == "EMA tongue"
    assert br.remove_rig(coll) == 1 and br.find_rig(coll) is None
    assert len(bpy.data.armatures) == 1


def test_failed_build_leaves_scene_unchanged(bpy, br, synth3, tmp_path, monkeypatch):
    from ema_rig.rigging.blender import parts as blender_parts
    from ema_rig.rigging.blender.coils import add_recording

    rec = synth3.frames(slice(0, 200))
    coll = add_recording(rec, name="a", roles=SYN_ROLES)
    old = br.build_rig(coll)
    scene = bpy.context.scene
    scene.frame_set(12)
    before = _counts(bpy)
    with pytest.raises(EmaFormatError, match="no such mesh"):
        br.build_rig(coll, RigSpec.from_recording(rec, tongue_mesh=tmp_path / "missing.obj"))
    with pytest.raises(ValueError, match="tongue"):
        br.build_rig(coll, RigSpec(roles={"tongue_tip": "T1", "jaw": "jaw"}))

    def boom(*args, **kwargs):
        raise RuntimeError("failure in the middle of the build")

    monkeypatch.setattr(blender_parts, "write_vertex_groups", boom)
    with pytest.raises(RuntimeError, match="middle"):
        br.build_rig(coll)
    with pytest.raises(RuntimeError, match="middle"):
        br.build_rig(rec.frames(slice(0, 50)))  # a Recording: its collection goes too
    monkeypatch.undo()
    from ema_rig.rigging.blender import collision_nodes

    monkeypatch.setattr(collision_nodes, "_set_moved", boom)  # the collision's node group half built
    with pytest.raises(RuntimeError, match="middle"):
        br.build_rig(coll)
    assert _counts(bpy) == before
    assert scene.frame_current == 12 and bpy.context.mode == "OBJECT"
    assert br.find_rig(coll).tongue == old.tongue and old.tongue.name == "EMA tongue"


def test_rig_on_bvh_armature_coils(bpy, br, tmp_path):
    from ema_rig.ema_bvh.bvh import write_bvh
    from ema_rig.rigging.blender.armature_coils import coils_from_armature

    rec = synthetic_speaker(duration_s=1.0)[0].select(["T1", "T2", "T3", "jaw", "ref"])
    write_bvh(rec, tmp_path / "s.bvh")
    bpy.ops.import_anim.bvh(filepath=str(tmp_path / "s.bvh"), target="ARMATURE", global_scale=0.001,
                            use_fps_scale=False, update_scene_fps=False, rotate_mode="NATIVE")
    arm = next(o for o in bpy.context.scene.objects if o.type == "ARMATURE")
    coll = coils_from_armature(arm, roles=SYN_ROLES)
    rig = br.build_rig(coll)
    track = _track(bpy, rig, coll, 30)
    _check_hooks(track, rig, has_jaw=True)
    assert np.nanmin(_correlations(track)) >= 0.95
    # the BVH's coils land where the recording had them (mm)
    _goto(bpy.context.scene, rig.bind_scene_frame)
    np.testing.assert_allclose(_loc(rig.hooks["tongue_tip"]) * 1000, rec.positions[rig.bind_frame, 0], atol=0.01)


# ----------------------------------------------------------------------------- real data
def _model_blend_meshes(bpy, path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Tongue, Mandible and Maxilla of artimate's model.blend as triangles in canonical mm (1 unit = 1 cm)."""
    from ema_rig.rigging.blender.parts import blend_file_meshes

    got = blend_file_meshes(path, ["Tongue", "Mandible", "Maxilla"], scale_mm=10.0, axes="artimate")
    return {name.lower(): mesh for name, mesh in got.items()}


REAL = {
    "ag501-badin": ("ag501/0021.pos", {"tongue_mesh": "artisynth/badintongue.obj", "tongue_axes": "artisynth",
                                       "mandible_mesh": "artisynth/badinjaw.obj", "mandible_axes": "artisynth",
                                       "maxilla_mesh": "artisynth/badinmaxilla.obj", "maxilla_axes": "artisynth"}),
    "ag501-artimate-ply": ("ag501/0021.pos", {"tongue_mesh": "artimate/Tongue.ply", "tongue_axes": "artimate"}),
    "mocha-procedural": ("mocha/fsew0_001_reconstructed_binary.ema", {}),
    "mocha-model-blend": ("mocha/fsew0_001_reconstructed_binary.ema", {"blend": "artimate/model.blend"}),
}


@pytest.mark.parametrize("case", list(REAL))
def test_real_data_rig_tracks_coils(bpy, br, shared_data, case):
    path, options = REAL[case]
    options = dict(options)
    if path.startswith("ag501"):
        rec = read_recording(shared_data / path).time_slice(5.0, 10.0)
        roles = ROLE_PRESETS["ag501-reidy"]
    else:
        rec = read_recording(shared_data / path, layout="mocha")
        roles = None
    meshes = _model_blend_meshes(bpy, shared_data / options.pop("blend")) if "blend" in options else None
    for key in ("tongue_mesh", "mandible_mesh", "maxilla_mesh"):
        if key in options:
            options[key] = shared_data / options[key]
    spec = RigSpec.from_recording(rec, **({"roles": roles} if roles else {}), **options)
    rig = br.build_rig(rec, spec, meshes=meshes)
    from ema_rig.rigging.blender.coils import recording_collections

    (coll,) = recording_collections()
    track = _track(bpy, rig, coll, 80)
    _check_hooks(track, rig, has_jaw=rig.jaw_pivot is not None)
    r = _correlations(track)
    err = np.linalg.norm(track["coil"] - track["vertex"], axis=2).mean(axis=0) * 1000
    print(f"\n{case}: tongue {len(rig.tongue.data.vertices)} vertices, nearest {np.round(track['near_mm'], 2)} mm, "
          f"r (tip/blade/dorsum x y z) {np.round(r, 4).tolist()}, mean error {np.round(err, 2)} mm, "
          f"hinge fallback {rig.hinge.fallback}")
    assert np.nanmin(r) >= 0.95, r
    assert err.max() < 2.0
    if rec.dimensions == 2:
        assert np.isnan(r[:, 0]).all()


def test_blend_file_meshes_reads_world_space_and_leaves_nothing(bpy, tmp_path):
    from ema_rig.rigging.blender.parts import blend_file_meshes, new_mesh_object

    coll = bpy.context.scene.collection
    v, f = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.0]]), np.array([[0, 1, 2], [0, 2, 3]])
    ob = new_mesh_object("Plate", "maxilla", "x", v, f, coll, [])
    ob.location = (0.0, 0.0, 2.0)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "model.blend"))
    bpy.ops.wm.read_homefile(use_empty=True)
    got = blend_file_meshes(tmp_path / "model.blend", ["Plate"], scale_mm=10.0)
    np.testing.assert_allclose(got["Plate"][0], (v + np.array([0.0, 0.0, 2.0])) * 10.0, atol=1e-6)
    np.testing.assert_array_equal(np.sort(got["Plate"][1], axis=1), np.sort(f, axis=1))
    assert not bpy.data.objects and not bpy.data.meshes
    with pytest.raises(ValueError, match=r"no object.*'Nope'"):
        blend_file_meshes(tmp_path / "model.blend", ["Plate", "Nope"])
    assert not bpy.data.objects and not bpy.data.meshes


def test_the_recording_is_handed_over_once(bpy, br, synth3, monkeypatch):
    """build_scene gives the Recording to build_rig: nothing reads it back from the F-curves, the Rig holds
    it with its collection, and a rig found in the file later reads it once from the collection."""
    from ema_rig.rigging.blender import rig_read
    from ema_rig.rigging.blender.scene import build_scene

    def no_read_back(*args, **kwargs):
        raise AssertionError("the recording was read back from the collection")

    monkeypatch.setattr(rig_read, "recording_from_collection", no_read_back)
    monkeypatch.setattr(br, "recording_from_collection", no_read_back)
    spec = RigSpec.from_recording(synth3, collision=False, head_correct=False)
    coll, rig = build_scene(synth3, spec, name="handover")
    assert rig.recording_collection is coll and rig.recording is synth3
    rec, frames = rig_read.rig_recording(rig)
    assert rec is synth3 and len(frames) == synth3.n_frames
    monkeypatch.undo()
    found = br.find_rig(coll)
    assert found.recording is None and found.recording_collection is coll
    back, frames_back = rig_read.rig_recording(found)
    np.testing.assert_array_equal(frames_back, frames)
    np.testing.assert_allclose(back.positions[back.valid], synth3.positions[synth3.valid], atol=1e-4)
    assert rig_read.rig_recording(found)[0] is back  # read once, then kept on the rig


def test_roles_come_from_the_stored_medians(bpy, br, synth3, monkeypatch):
    """Choosing roles for a recording collection reads the medians it was made with, not its F-curves."""
    from ema_rig.rigging.blender import rig_read
    from ema_rig.rigging.blender.coils import add_recording
    from ema_rig.rigging.geometry.roles import coil_medians

    coll = add_recording(synth3, name="medians")
    monkeypatch.setattr(rig_read, "recording_from_collection", lambda *a, **k: pytest.fail("F-curves read"))
    names, med = rig_read.coil_positions(coll)
    assert names == list(synth3.coils)
    np.testing.assert_allclose(med, coil_medians(synth3))
    assert rig_read.default_spec(coll).roles == RigSpec.from_recording(synth3).roles
