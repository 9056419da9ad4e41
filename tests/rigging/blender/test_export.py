"""glTF export: the exact TRS split of sheared poses, a valid .glb whose animation matches the live rig.

The .glb is checked three ways: the Khronos validator (node + npm ``gltf-validator``,
found through ``EMA_GLTF_VALIDATOR_DIR`` or ``<repo>/.ci/node``), an independent
numpy evaluation of its skin and animation (glTF 2.0 spec: joint matrix =
global joint transform · inverse bind matrix, Y-up), and Blender's importer in a
fresh scene.  Both evaluations must match the live rig's evaluated mesh within 0.1 mm.
"""

from __future__ import annotations

import json
import os
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from ema_rig.ema_bvh import write_est
from ema_rig.ema_bvh.synth import synthetic_recording, synthetic_speaker
from ema_rig.rigging.outputs.trs_split import continuous_quaternions, matrix_to_quaternion, split_shear

ROOT = Path(__file__).resolve().parents[3]
VALIDATE_JS = Path(__file__).with_name("gltf_validate.mjs")
TOL_MM = 0.1


# ----------------------------------------------------------------------------- pure: the TRS split
def _quat_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], -2)


def _rebuild(loc, qp, scale, qc) -> np.ndarray:
    m = np.zeros((*loc.shape[:-1], 4, 4))
    m[..., :3, :3] = _quat_matrix(qp) * scale[..., None, :] @ _quat_matrix(qc)
    m[..., :3, 3] = loc
    m[..., 3, 3] = 1.0
    return m


def _rotation(axis, angle) -> np.ndarray:
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def test_matrix_to_quaternion_round_trip():
    rng = np.random.default_rng(1)
    q = rng.normal(size=(500, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[:4] = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]  # half turns: trace = -1
    back = matrix_to_quaternion(_quat_matrix(q))
    assert np.allclose(np.abs(np.einsum("ij,ij->i", back, q)), 1.0, atol=1e-12)


def _slerp(a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
    dot = np.clip(np.einsum("...i,...i->...", a, b), -1.0, 1.0)[..., None]
    theta = np.arccos(dot)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = (np.sin((1 - t) * theta) * a + np.sin(t * theta) * b) / np.sin(theta)
    return np.where(theta < 1e-9, a, out)


def _sheared_pose(k: float) -> np.ndarray:
    """Rotation · y-stretch · a shear whose direction turns and passes through zero."""
    shear = np.eye(3)
    shear[0, 1], shear[2, 1] = 0.08 * np.sin(k), 0.05 * np.cos(1.3 * k) * np.sin(k)
    m = np.eye(4)
    m[:3, :3] = _rotation([np.sin(k), 1.0, 0.3], 0.8 * np.sin(k)) @ np.diag([1.0, 1.1 + 0.05 * np.sin(2 * k), 1.0]) \
        @ shear
    m[:3, 3] = [np.sin(k), 0.2, np.cos(k)]
    return m


def test_split_shear_is_exact_and_interpolates_smoothly():
    t = np.linspace(0, 2 * np.pi, 200)
    a = np.array([_sheared_pose(k) for k in t])[:, None]
    a = np.concatenate([a, np.broadcast_to(np.eye(4), a.shape)], axis=1)  # bone 2: the rest pose throughout
    loc, qp, scale, qc = split_shear(a)
    assert np.abs(_rebuild(loc, qp, scale, qc) - a).max() < 1e-12  # exact at every key
    for q in (qp, qc):
        assert (np.einsum("fbi,fbi->fb", q[1:], q[:-1]) > 0).all()  # sign-continuous
    # between keys, as a glTF player interpolates (lerp, slerp): close to the true mid pose
    mid = _rebuild((loc[1:] + loc[:-1]) / 2, _slerp(qp[:-1], qp[1:], 0.5), (scale[1:] + scale[:-1]) / 2,
                   _slerp(qc[:-1], qc[1:], 0.5))[:, 0]
    truth = np.array([_sheared_pose(k) for k in (t[1:] + t[:-1]) / 2])
    naive = (a[1:, 0] + a[:-1, 0]) / 2  # matrix lerp: the error any key interpolation makes
    err, err_naive = np.abs(mid - truth).max(axis=(1, 2)), np.abs(naive - truth).max(axis=(1, 2))
    assert np.median(err) < 1.5 * np.median(err_naive)
    # where the shear vanishes its direction turns within one step: bounded by the (small) shear there
    assert err.max() < 1e-3
    np.testing.assert_allclose(qp[:, 1], [[1, 0, 0, 0]] * len(t), atol=1e-12)  # rest: identity factors
    np.testing.assert_allclose(scale[:, 1], 1.0, atol=1e-12)
    assert (scale > 0).all()


def test_split_shear_refuses_mirrored_poses():
    a = np.eye(4)[None, None].repeat(2, axis=0)
    a[1, 0, 0, 0] = -1.0
    with pytest.raises(ValueError, match="mirrored"):
        split_shear(a)


def test_continuous_quaternions_flips_signs():
    q = np.array([[1.0, 0, 0, 0], [-0.999, -0.0447, 0, 0], [0.99, 0.141, 0, 0]])
    out = continuous_quaternions(q)
    assert (np.einsum("fi,fi->f", out[1:], out[:-1]) > 0).all() and out[1, 0] > 0


def test_glb_round_trip_and_weights_channel(tmp_path):
    from ema_rig.rigging.outputs.glb import add_weights_animation, read_glb, write_glb

    times = np.array([0.0, 0.5, 1.0], np.float32)
    doc = {"asset": {"version": "2.0"}, "buffers": [{"byteLength": 0}],
           "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 12}],
           "accessors": [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "SCALAR", "min": [0.0],
                          "max": [1.0]}],
           "meshes": [{"name": "m", "primitives": [{"attributes": {}, "targets": [{}, {}]}]}],
           "nodes": [{"name": "m", "mesh": 0}],
           "animations": [{"samplers": [{"input": 0, "output": 0}],
                           "channels": [{"sampler": 0, "target": {"node": 0, "path": "scale"}}]}]}
    path = tmp_path / "t.glb"
    write_glb(path, doc, times.tobytes())
    back, blob = read_glb(path)
    assert back["buffers"][0]["byteLength"] == 12 and bytes(blob) == times.tobytes()
    # weights given at 0 and 1 s are resampled onto the file's key times (0, 0.5, 1)
    add_weights_animation(path, "m", [0.0, 1.0], [[1.0, 0.0], [0.0, 1.0]])
    doc, blob = read_glb(path)
    (channel,) = [c for c in doc["animations"][0]["channels"] if c["target"]["path"] == "weights"]
    out = doc["accessors"][doc["animations"][0]["samplers"][channel["sampler"]]["output"]]
    view = doc["bufferViews"][out["bufferView"]]
    values = np.frombuffer(bytes(blob), np.float32, out["count"], view["byteOffset"]).reshape(3, 2)
    np.testing.assert_allclose(values, [[1, 0], [0.5, 0.5], [0, 1]])
    with pytest.raises(ValueError, match="morph targets"):
        add_weights_animation(path, "m", [0.0, 1.0], [[1.0], [0.0]])
    (tmp_path / "bad.glb").write_bytes(b"glTF" + b"\x00" * 30)
    with pytest.raises(ValueError, match=r"bad\.glb"):
        read_glb(tmp_path / "bad.glb")


# ----------------------------------------------------------------------------- glTF helpers
def _validator() -> tuple[str, Path]:
    node = shutil.which("node")
    base = Path(os.environ.get("EMA_GLTF_VALIDATOR_DIR", ROOT / ".ci" / "node" / "node_modules"))
    found = next((d for d in (base, base / "node_modules") if (d / "gltf-validator").is_dir()), None)
    if node is None or found is None:
        if os.environ.get("CI"):  # .ci/run installs it: in CI a missing validator is a failure
            pytest.fail("CI: the glTF validator is missing (.ci/run installs it with npm)")
        pytest.skip("glTF validator not installed: `npm install --prefix .ci/node gltf-validator` "
                    "(or set EMA_GLTF_VALIDATOR_DIR) and put node on PATH")
    return node, found


def _validate(path: Path) -> dict:
    node, modules = _validator()
    run = subprocess.run([node, str(VALIDATE_JS), str(path)], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "EMA_GLTF_VALIDATOR_DIR": str(modules)})
    assert run.returncode in (0, 1), run.stderr
    return json.loads(run.stdout)


_CT = {5121: np.uint8, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_NC = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def _load_glb(path: Path) -> tuple[dict, bytes]:
    data = path.read_bytes()
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    assert (magic, version, length) == (b"glTF", 2, len(data))
    json_len, json_type = struct.unpack_from("<I4s", data, 12)
    assert json_type == b"JSON"
    gltf = json.loads(data[20:20 + json_len])
    bin_len, bin_type = struct.unpack_from("<I4s", data, 20 + json_len)
    assert bin_type == b"BIN\x00"
    return gltf, data[28 + json_len:28 + json_len + bin_len]


def _accessor(gltf: dict, blob: bytes, index: int) -> np.ndarray:
    """An accessor as float64 ``(count, components)``, strided or sparse (glTF 2.0 §3.6.2)."""
    acc = gltf["accessors"][index]
    dtype, n = np.dtype(_CT[acc["componentType"]]), _NC[acc["type"]]
    out = np.zeros((acc["count"], n))
    if "bufferView" in acc:
        view = gltf["bufferViews"][acc["bufferView"]]
        start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
        stride = view.get("byteStride") or dtype.itemsize * n
        raw = np.frombuffer(blob, np.uint8, stride * (acc["count"] - 1) + dtype.itemsize * n, start)
        rows = np.lib.stride_tricks.as_strided(raw, (acc["count"], dtype.itemsize * n), (stride, 1))
        out[:] = np.ascontiguousarray(rows).view(dtype).reshape(acc["count"], n)
    sparse = acc.get("sparse")
    if sparse:
        ind, val = sparse["indices"], sparse["values"]
        iv, vv = gltf["bufferViews"][ind["bufferView"]], gltf["bufferViews"][val["bufferView"]]
        idx = np.frombuffer(blob, _CT[ind["componentType"]], sparse["count"],
                            iv.get("byteOffset", 0) + ind.get("byteOffset", 0))
        out[idx.astype(np.int64)] = np.frombuffer(blob, dtype, sparse["count"] * n, vv.get("byteOffset", 0)
                                                  + val.get("byteOffset", 0)).reshape(-1, n)
    return out


def _trs(t, r, s) -> np.ndarray:
    x, y, z, w = r
    m = np.eye(4)
    m[:3, :3] = _quat_matrix(np.array([w, x, y, z])) * np.asarray(s)[None, :]
    m[:3, 3] = t
    return m


def _gltf_positions(path: Path, time_s: float) -> dict[str, np.ndarray]:
    """World vertex positions of every mesh node at a key time, skinned per the glTF spec, in Blender axes."""
    gltf, blob = _load_glb(path)
    nodes = gltf["nodes"]
    trs = {i: [n.get("translation", [0, 0, 0]), n.get("rotation", [0, 0, 0, 1]), n.get("scale", [1, 1, 1])]
           for i, n in enumerate(nodes)}
    weights = {i: np.asarray(gltf["meshes"][n["mesh"]].get("weights", []), float) for i, n in enumerate(nodes)
               if "mesh" in n}
    (anim,) = gltf["animations"]
    for ch in anim["channels"]:
        sampler = anim["samplers"][ch["sampler"]]
        times = _accessor(gltf, blob, sampler["input"])[:, 0]
        k = int(np.argmin(np.abs(times - time_s)))
        assert abs(times[k] - time_s) < 1e-4, (times[k], time_s)
        node, path, values = ch["target"]["node"], ch["target"]["path"], _accessor(gltf, blob, sampler["output"])
        if path == "weights":  # one value per morph target per key
            weights[node] = values[:, 0].reshape(len(times), -1)[k]
        else:
            trs[node][("translation", "rotation", "scale").index(path)] = values[k]
    parent = {c: i for i, n in enumerate(nodes) for c in n.get("children", [])}

    def world(i: int) -> np.ndarray:
        m = _trs(*trs[i])
        return world(parent[i]) @ m if i in parent else m

    y_up_to_z_up = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)
    out = {}
    for i, node in enumerate(nodes):
        if "mesh" not in node:
            continue
        prim = gltf["meshes"][node["mesh"]]["primitives"][0]
        v = _accessor(gltf, blob, prim["attributes"]["POSITION"])
        for w, target in zip(weights[i], prim.get("targets", []), strict=True):  # morph targets: before the skin
            if w:
                v = v + w * _accessor(gltf, blob, target["POSITION"])
        vh = np.column_stack([v, np.ones(len(v))])
        if "skin" in node:  # the node's own transform does not apply to a skinned mesh
            skin = gltf["skins"][node["skin"]]
            ibm = _accessor(gltf, blob, skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)
            joint = np.array([world(j) @ ibm[k] for k, j in enumerate(skin["joints"])])
            pos = np.zeros((len(v), 4))
            k = 0
            while f"JOINTS_{k}" in prim["attributes"]:
                jj = _accessor(gltf, blob, prim["attributes"][f"JOINTS_{k}"]).astype(int)
                ww = _accessor(gltf, blob, prim["attributes"][f"WEIGHTS_{k}"])
                for c in range(4):
                    pos += ww[:, c:c + 1] * np.einsum("vij,vj->vi", joint[jj[:, c]], vh)
                k += 1
        else:
            pos = vh @ world(i).T
        out[node["name"]] = pos[:, :3] @ y_up_to_z_up.T
    return out


def _world_vertices(bpy, ob) -> np.ndarray:
    ev = ob.evaluated_get(bpy.context.evaluated_depsgraph_get())
    buf = np.empty(len(ev.data.vertices) * 3, np.float32)
    ev.data.attributes["position"].data.foreach_get("vector", buf)
    m = np.array(ev.matrix_world)
    return buf.reshape(-1, 3).astype(np.float64) @ m[:3, :3].T + m[:3, 3]


def _counts(bpy) -> tuple[int, ...]:
    d = bpy.data
    return (len(d.objects), len(d.meshes), len(d.armatures), len(d.actions), len(d.collections),
            len(d.shape_keys))


@pytest.fixture(scope="module")
def synth3():
    rec = synthetic_speaker(duration_s=3.0)[0]
    rec.meta["name"] = "synthetic"
    return rec


def _build(bpy, rec):
    from ema_rig.rigging.blender.scene import build_scene
    from ema_rig.rigging.plan.spec import RigSpec

    coll, rig = build_scene(rec, RigSpec.from_recording(rec), name="synthetic", scene=bpy.context.scene)
    return coll, rig


# ----------------------------------------------------------------------------- export
@pytest.mark.blender
def test_export_is_valid_and_matches_the_live_rig(bpy, synth3, tmp_path):
    from ema_rig.rigging.blender.export import export_frames, export_gltf
    from ema_rig.rigging.blender.export_residual import extra_modifiers

    _, rig = _build(bpy, synth3)
    scene = bpy.context.scene
    scene.frame_set(17)
    rig.maxilla.select_set(True)
    before = _counts(bpy)
    live_17 = _world_vertices(bpy, rig.tongue)
    out = export_gltf(rig, tmp_path / "rig.glb")
    assert out == (tmp_path / "rig.glb").resolve() and out.is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rig.glb"]  # no temporary file left
    # the live rig is untouched: nothing added or left, same frame, same selection, same shape
    assert _counts(bpy) == before and scene.frame_current == 17
    assert rig.maxilla.select_get() and not rig.tongue.select_get()
    assert np.array_equal(_world_vertices(bpy, rig.tongue), live_17)

    report = _validate(out)
    assert report["issues"]["numErrors"] == 0, report["issues"]["messages"]
    assert report["info"]["animationCount"] == 1 and report["info"]["hasSkins"]
    # a collision Shrinkwrap (or any modifier after the Armature) comes as morph targets
    assert report["info"]["hasMorphTargets"] == bool(extra_modifiers(rig.tongue))

    gltf, _ = _load_glb(out)
    names = {n["name"] for n in gltf["nodes"]}
    assert {"tongue", "mandible", "maxilla", "tongue_armature", "coil T1"} <= names
    assert not any("curve" in n or "hook" in n for n in names)
    frames = export_frames(rig)
    fps = scene.render.fps / scene.render.fps_base
    assert frames[0] == 1 and frames[-1] == 72  # 600 samples at 200 Hz end at t = 2.995 s: frame 72.88

    check = [1, 9, 23, 40, 58, 72]
    live = {}
    for f in check:
        scene.frame_set(f)
        live[f] = {"tongue": _world_vertices(bpy, rig.tongue), "mandible": _world_vertices(bpy, rig.mandible),
                   "maxilla": _world_vertices(bpy, rig.maxilla),
                   "coil T1": np.array(rig.markers["T1"].matrix_world.translation)}
    moved = np.linalg.norm(live[23]["tongue"] - live[58]["tongue"], axis=1).max() * 1000
    assert moved > 5.0  # the comparison is not trivial: the tongue moves by millimetres
    for f in check:
        baked = _gltf_positions(out, (f - frames[0]) / fps)
        for part in ("tongue", "mandible", "maxilla"):
            err = np.linalg.norm(baked[part] - live[f][part], axis=1).max() * 1000
            assert err <= TOL_MM, (f, part, err)
        centre = baked["coil T1"].mean(axis=0)
        assert np.linalg.norm(centre - live[f]["coil T1"]) * 1000 < 0.5  # sphere centre vs marker origin

    # Blender's own importer, in a fresh scene at the same frame rate
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.context.scene.render.fps, bpy.context.scene.render.fps_base = int(fps), 1.0
    assert bpy.ops.import_scene.gltf(filepath=str(out)) == {"FINISHED"}
    imported = {ob.name: ob for ob in bpy.context.scene.objects}
    tongue, mandible = imported["tongue"], imported["mandible"]
    bpy.context.scene.frame_set(0)  # glTF time 0 = exported frame 1
    match = cKDTree(_world_vertices(bpy, tongue)).query(live[1]["tongue"])[1]
    for f in check:
        bpy.context.scene.frame_set(int(f - frames[0]))
        err_t = np.linalg.norm(_world_vertices(bpy, tongue)[match] - live[f]["tongue"], axis=1).max() * 1000
        err_m = np.linalg.norm(_world_vertices(bpy, mandible) - live[f]["mandible"], axis=1).max() * 1000
        assert err_t <= TOL_MM and err_m <= TOL_MM, (f, err_t, err_m)


@pytest.mark.blender
def test_modifiers_after_the_armature_become_morph_targets(bpy, tmp_path):
    from ema_rig.rigging.blender.export import export_frames, export_gltf, export_notes

    rec = synthetic_speaker(duration_s=1.0)[0]
    rec.meta["name"] = "synthetic"
    _, rig = _build(bpy, rec)
    for mod in rig.tongue.modifiers[1:]:
        mod.show_viewport = False
    bulge = rig.tongue.modifiers.new("bulge", "DISPLACE")  # up to 0.5 mm along the deformed normals
    bulge.strength, bulge.mid_level = 0.5 * rig.scale, 0.0
    bulge.vertex_group = rig.tongue.vertex_groups[5].name  # only where one bone weighs in
    assert "morph targets" in export_notes(rig)[0] and "left out" in export_notes(rig, residual=False)[0]
    frames = export_frames(rig)
    scene = bpy.context.scene
    with_residual, skin_only = export_gltf(rig, tmp_path / "a.glb"), export_gltf(rig, tmp_path / "b.glb",
                                                                                residual=False)
    assert _validate(with_residual)["issues"]["numErrors"] == 0
    gltf, _ = _load_glb(with_residual)
    (tongue_mesh,) = [m for m in gltf["meshes"] if m["name"] == "tongue"]
    assert len(tongue_mesh["primitives"][0]["targets"]) == len(frames)  # the bulge moves vertices every frame
    for f in (frames[0], frames[len(frames) // 2], frames[-1]):
        scene.frame_set(int(f))
        live = _world_vertices(bpy, rig.tongue)
        t = (f - frames[0]) / (scene.render.fps / scene.render.fps_base)
        err = np.linalg.norm(_gltf_positions(with_residual, t)["tongue"] - live, axis=1) * 1000
        off = np.linalg.norm(_gltf_positions(skin_only, t)["tongue"] - live, axis=1) * 1000
        assert err.max() <= TOL_MM and 0.2 < off.max() <= 0.5 + 1e-6, (f, err.max(), off.max())


@pytest.mark.blender
def test_failed_export_leaves_nothing(bpy, synth3, tmp_path, monkeypatch):
    from ema_rig.rigging.blender import export

    _, rig = _build(bpy, synth3)
    before = _counts(bpy)
    with pytest.raises(ValueError, match="does not exist"):
        export.export_gltf(rig, tmp_path / "missing" / "rig.glb")
    with pytest.raises(ValueError, match=r"\.glb"):
        export.export_gltf(rig, tmp_path / "rig.gltf")
    with pytest.raises(ValueError, match="frame step"):
        export.export_gltf(rig, tmp_path / "rig.glb", frame_step=0)

    def broken(*_args):
        raise RuntimeError("bake broke")

    monkeypatch.setattr(export, "split_shear", broken)  # fails halfway through the bake
    bpy.context.scene.frame_set(5)
    with pytest.raises(RuntimeError, match="bake broke"):
        export.export_gltf(rig, tmp_path / "rig.glb")
    assert list(tmp_path.iterdir()) == []
    assert _counts(bpy) == before and bpy.context.scene.frame_current == 5
    assert "EMA glTF export" not in bpy.data.collections


@pytest.fixture(scope="module")
def est_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "utt.ema"
    write_est(synthetic_recording(duration_s=1.0), path)
    return path


@pytest.mark.blender
def test_cli_export(bpy, est_file, tmp_path, capsys):
    from ema_rig.rigging.cli import main

    out = tmp_path / "utt.glb"
    assert main(["export", str(est_file), "-o", str(out), "--frame-step", "2", "--no-coil-markers"]) == 0
    assert str(out) in capsys.readouterr().out
    gltf, _ = _load_glb(out)
    names = {n["name"] for n in gltf["nodes"]}
    assert "tongue" in names and not any(n.startswith("coil ") for n in names)
    times = _accessor(gltf, _load_glb(out)[1], gltf["animations"][0]["samplers"][0]["input"])[:, 0]
    assert np.allclose(np.diff(times)[:-1], 2 / 24)  # every second frame (the last key may be closer)
    assert main(["export", str(est_file), "-o", str(tmp_path / "utt.fbx")]) == 1
    assert ".glb" in capsys.readouterr().err and not (tmp_path / "utt.fbx").exists()


@pytest.mark.blender
def test_export_operator(bpy, installed_extension, est_file, tmp_path):
    assert bpy.ops.ema.import_recording(filepath=str(est_file)) == {"FINISHED"}
    assert not bpy.ops.ema.export_gltf.poll()  # no rig yet
    assert bpy.ops.ema.build_rig() == {"FINISHED"}
    out = tmp_path / "op.glb"
    assert bpy.ops.ema.export_gltf(filepath=str(out), frame_step=3) == {"FINISHED"}
    assert _load_glb(out)[0]["asset"]["version"] == "2.0"
    with pytest.raises(RuntimeError, match="does not exist"):
        bpy.ops.ema.export_gltf(filepath=str(tmp_path / "nope" / "op.glb"))
    assert not (tmp_path / "nope").exists()
