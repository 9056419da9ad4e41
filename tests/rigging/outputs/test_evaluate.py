"""Tracking evaluation (coil vs followed vertex): metrics, JSON schema and the Figure-4 plot."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ema_rig.rigging.outputs.evaluate import (
    evaluate_tracking,
    nearest_vertices,
    pearson_axes,
    plot_tracking,
    write_json,
)

TONGUE = ("tongue_tip", "tongue_blade", "tongue_dorsum")
COIL_KEYS = {"vertex", "r", "offset_mm", "rmse_mm"}


def trajectories(n: int = 500, seed: int = 0, flat_x: bool = False) -> tuple[np.ndarray, dict]:
    """Times (s) and smooth coil trajectories (mm) per tongue role."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 200.0
    coils = {}
    for i, role in enumerate(TONGUE):
        ph = rng.uniform(0, 2 * np.pi, 3)
        amp = np.array([0.0 if flat_x else 1.5, 6.0, 4.0])
        coils[role] = np.stack([a * np.sin(2 * np.pi * (1.3 + i + k) * t + p)
                                for k, (a, p) in enumerate(zip(amp, ph, strict=True))], axis=1)
        coils[role] += [0.0, 10.0 * i, -5.0]
    return t, coils


def test_constant_offset_gives_r_one_offset_norm_rmse_zero():
    _t, coils = trajectories()
    shift = np.array([1.0, -2.0, 2.0])  # |shift| = 3 mm
    verts = {r: c + shift for r, c in coils.items()}
    res = evaluate_tracking(coils, verts, {r: 10 + i for i, r in enumerate(coils)})
    assert set(res["coils"]) == set(TONGUE)
    for i, role in enumerate(TONGUE):
        c = res["coils"][role]
        assert c["vertex"] == 10 + i
        assert c["r"] == pytest.approx([1.0, 1.0, 1.0], abs=1e-12)
        assert c["offset_mm"] == pytest.approx(3.0, abs=1e-12)
        assert c["rmse_mm"] == pytest.approx(0.0, abs=1e-9)
    assert res["mean_r"] == pytest.approx(1.0) and res["mean_offset_mm"] == pytest.approx(3.0)
    assert res["frames"] == 500 and res["valid_frames"] == dict.fromkeys(TONGUE, 500)


def test_offset_is_the_mean_distance_not_the_norm_of_the_mean():
    coil = np.zeros((4, 3))
    coil[:, 1] = [0, 1, 2, 3]
    vert = coil.copy()
    vert[:, 2] = [1, -1, 1, -1]  # distance 1 every frame, mean difference 0
    c = evaluate_tracking({"tongue_tip": coil}, {"tongue_tip": vert}, {"tongue_tip": 0})["coils"]["tongue_tip"]
    assert c["offset_mm"] == pytest.approx(1.0)
    assert c["rmse_mm"] == pytest.approx(1.0)
    assert c["r"][0] is None and c["r"][1] == pytest.approx(1.0) and c["r"][2] is None


def test_noise_lowers_r_as_expected():
    _t, coils = trajectories(n=4000, seed=1)
    rng = np.random.default_rng(5)
    sigma = 2.0
    verts = {r: c + rng.normal(0, sigma, c.shape) for r, c in coils.items()}
    res = evaluate_tracking(coils, verts, dict.fromkeys(coils, 0))
    for role in TONGUE:
        s = coils[role].std(axis=0)
        expected = s / np.sqrt(s**2 + sigma**2)  # r of a signal against signal + independent noise
        r = np.array(res["coils"][role]["r"])
        assert np.all(r < 0.999)
        np.testing.assert_allclose(r, expected, atol=0.03)
        # rmse of pure noise: sqrt(3) sigma; mean distance of 3-D Gaussian: sigma sqrt(8/pi)
        assert res["coils"][role]["rmse_mm"] == pytest.approx(math.sqrt(3) * sigma, rel=0.03)
        assert res["coils"][role]["offset_mm"] == pytest.approx(sigma * math.sqrt(8 / math.pi), rel=0.03)
    all_r = [x for role in TONGUE for x in res["coils"][role]["r"]]
    assert res["mean_r"] == pytest.approx(np.mean(all_r))


def test_constant_axis_is_null_and_left_out_of_mean():
    _t, coils = trajectories(flat_x=True)
    rng = np.random.default_rng(2)
    verts = {r: c + rng.normal(0, 0.5, c.shape) * [0, 1, 1] for r, c in coils.items()}
    res = evaluate_tracking(coils, verts, dict.fromkeys(coils, 0))
    defined = []
    for role in TONGUE:
        r = res["coils"][role]["r"]
        assert r[0] is None and all(isinstance(v, float) for v in r[1:])
        defined += r[1:]
    assert res["mean_r"] == pytest.approx(np.mean(defined))


def test_pearson_matches_numpy():
    rng = np.random.default_rng(9)
    a, b = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    b += a * [0.2, 1.0, -3.0]
    r = pearson_axes(a, b)
    for k in range(3):
        assert r[k] == pytest.approx(np.corrcoef(a[:, k], b[:, k])[0, 1], abs=1e-12)
    assert pearson_axes(a[:1], b[:1]) == [None, None, None]


def test_valid_mask_and_nonfinite_frames_are_left_out():
    _t, coils = trajectories()
    shift = np.array([0.0, 0.0, 1.5])
    verts = {r: c + shift for r, c in coils.items()}
    valid = {}
    for i, role in enumerate(TONGUE):
        bad = np.zeros(500, bool)
        bad[50 + 40 * i : 120 + 40 * i] = True
        verts[role][bad] += 100.0  # garbage where the coil was invalid
        valid[role] = ~bad
    verts["tongue_tip"][300] = np.nan  # a non-finite sample is always excluded
    res = evaluate_tracking(coils, verts, dict.fromkeys(coils, 0), valid=valid)
    for role in TONGUE:
        assert res["coils"][role]["offset_mm"] == pytest.approx(1.5)
        assert res["coils"][role]["r"] == pytest.approx([1.0] * 3)
    assert res["valid_frames"] == {"tongue_tip": 429, "tongue_blade": 430, "tongue_dorsum": 430}
    # without the mask the garbage shows
    assert evaluate_tracking(coils, verts, dict.fromkeys(coils, 0))["coils"]["tongue_blade"]["offset_mm"] > 10


def test_jaw_reported_but_not_averaged():
    _t, coils = trajectories()
    verts = {r: c + np.array([0.0, 0.0, 1.0]) for r, c in coils.items()}
    jaw_coil = np.stack([np.zeros(500), np.zeros(500), -np.abs(np.sin(np.arange(500) / 30))], axis=1) * 8
    jaw_vert = jaw_coil * 0.5 + [0, 4, 0]  # follows at half amplitude: r = 1 on z, offset varies
    res = evaluate_tracking(coils, verts, dict.fromkeys(coils, 3), jaw=(jaw_coil, jaw_vert, 1234))
    assert res["coils"]["jaw"]["vertex"] == 1234
    assert res["coils"]["jaw"]["r"][:2] == [None, None] and res["coils"]["jaw"]["r"][2] == pytest.approx(1.0)
    assert res["coils"]["jaw"]["rmse_mm"] > 0.5
    assert res["mean_roles"] == list(TONGUE)
    assert res["mean_offset_mm"] == pytest.approx(1.0)
    only_jaw = evaluate_tracking({"jaw": jaw_coil}, {"jaw": jaw_vert}, {"jaw": 7})
    assert only_jaw["mean_roles"] == ["jaw"] and only_jaw["mean_r"] == pytest.approx(1.0)


def test_input_errors():
    c = np.zeros((10, 3))
    with pytest.raises(ValueError, match="no vertex"):
        evaluate_tracking({"tongue_tip": c}, {}, {})
    with pytest.raises(ValueError, match=r"shape \(F, 3\)"):
        evaluate_tracking({"tongue_tip": np.zeros((10, 2))}, {"tongue_tip": c}, {"tongue_tip": 0})
    with pytest.raises(ValueError, match="differ in shape"):
        evaluate_tracking({"tongue_tip": c}, {"tongue_tip": c[:5]}, {"tongue_tip": 0})
    with pytest.raises(ValueError, match="valid has 3 frames"):
        evaluate_tracking({"tongue_tip": c}, {"tongue_tip": c}, {"tongue_tip": 0}, valid={"tongue_tip": [1, 1, 1]})
    none_valid = evaluate_tracking({"tongue_tip": c}, {"tongue_tip": c}, {"tongue_tip": 0},
                                   valid={"tongue_tip": np.zeros(10, bool)})
    assert none_valid["coils"]["tongue_tip"]["offset_mm"] is None and none_valid["mean_r"] is None


def test_nearest_vertices():
    verts = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10], [np.nan, 0, 0]], float)
    got = nearest_vertices(verts, {"tongue_tip": [9, 1, 0], "tongue_dorsum": (0.1, 0.2, 8.0), "jaw": [-1, -1, -1]})
    assert got == {"tongue_tip": 1, "tongue_dorsum": 3, "jaw": 0}
    rng = np.random.default_rng(0)
    cloud = rng.normal(size=(2000, 3))
    p = rng.normal(size=3)
    assert nearest_vertices(cloud, {"x": p})["x"] == int(np.argmin(np.linalg.norm(cloud - p, axis=1)))
    with pytest.raises(ValueError):
        nearest_vertices(np.zeros((0, 3)), {"x": p})
    with pytest.raises(ValueError):
        nearest_vertices(cloud, {"x": [np.nan, 0, 0]})


def test_json_schema(tmp_path):
    _t, coils = trajectories(flat_x=True)
    verts = {r: c + 1.0 for r, c in coils.items()}
    res = evaluate_tracking(coils, verts, {r: np.int64(i) for i, r in enumerate(coils)},
                            jaw=(coils["tongue_tip"], coils["tongue_tip"] + 2.0, 99))
    res["recording"] = "fsew0_001"
    res["extra_nan"] = float("nan")
    path = tmp_path / "out" / "eval.json"
    write_json(res, path)
    text = path.read_text(encoding="utf-8")
    assert "NaN" not in text and "null" in text
    data = json.loads(text)
    assert isinstance(data["mean_r"], float) and isinstance(data["mean_offset_mm"], float)
    assert data["recording"] == "fsew0_001" and data["extra_nan"] is None
    assert set(data["coils"]) == {*TONGUE, "jaw"}
    for entry in data["coils"].values():
        assert set(entry) == COIL_KEYS
        assert isinstance(entry["vertex"], int)
        assert len(entry["r"]) == 3 and entry["r"][0] is None
        assert all(isinstance(v, float) for v in entry["r"][1:])
        assert isinstance(entry["offset_mm"], float) and isinstance(entry["rmse_mm"], float)
    assert data["coils"]["jaw"]["offset_mm"] == pytest.approx(2.0 * math.sqrt(3))
    assert [p.name for p in path.parent.iterdir()] == ["eval.json"]  # no temporary left behind


def test_plot_is_a_readable_png(tmp_path):
    from matplotlib.image import imread

    t, coils = trajectories(n=400, flat_x=True)
    rng = np.random.default_rng(4)
    verts = {r: c + np.array([0.0, 1.0, -1.0]) + rng.normal(0, 0.3, c.shape) for r, c in coils.items()}
    valid = {"tongue_tip": np.arange(400) % 100 > 10}
    path = tmp_path / "fig" / "tracking.png"
    plot_tracking(t, coils, verts, path, title="synthetic: coils vs vertices", valid=valid)
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(data) > 40_000  # 9 panels of lines and text, not an empty canvas
    img = imread(path)
    assert img.shape == (700, 1000, 4)
    assert img[..., :3].std() > 0.05  # there is something drawn
    assert [p.name for p in path.parent.iterdir()] == ["tracking.png"]
    # a single row (e.g. the jaw alone) gives a smaller figure; mismatched times are an error
    plot_tracking(t, {"jaw": coils["tongue_tip"]}, {"jaw": verts["tongue_tip"]}, tmp_path / "jaw.png")
    assert imread(tmp_path / "jaw.png").shape[:2] == (300, 1000)
    with pytest.raises(ValueError, match="do not match"):
        plot_tracking(t[:10], coils, verts, tmp_path / "bad.png")
    assert not (tmp_path / "bad.png").exists()
