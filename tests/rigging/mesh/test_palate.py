"""Palate contour from EMA: upper hull of the tongue coils, palate trace, export, real recordings."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from ema_rig.ema_bvh.errors import EmaFormatError
from ema_rig.ema_bvh.readers import read_recording
from ema_rig.ema_bvh.recording import Recording
from ema_rig.ema_bvh.synth import synthetic_speaker
from ema_rig.rigging.cli.mesh import add_mesh
from ema_rig.rigging.geometry.roles import ROLE_PRESETS
from ema_rig.rigging.mesh.palate import (
    load_contour,
    palate_contour,
    resample_polyline,
    save_contour,
    upper_envelope,
    upper_hull,
)


def _below(points_yz: np.ndarray, contour: np.ndarray) -> np.ndarray:
    """How far each (y, z) point lies below the contour polyline at its y (mm; ≥ 0 = below)."""
    return np.interp(points_yz[:, 0], contour[:, 1], contour[:, 2]) - points_yz[:, 1]


def _tongue_samples(rec: Recording, names=("T1", "T2", "T3")) -> np.ndarray:
    idx = [rec.index(c) for c in names]
    return rec.positions[:, idx][rec.valid[:, idx]]


def test_synthetic_speaker_hull_below_the_palate():
    rec, truth = synthetic_speaker(duration_s=8.0, head_motion=False, dropouts=True)
    contour = palate_contour(rec)
    samples = _tongue_samples(rec)
    assert np.all(np.isfinite(contour)) and contour.shape[1] == 3
    assert np.all(np.diff(contour[:, 1]) > 0)  # ordered front → back, monotone in y
    np.testing.assert_allclose(contour[:, 0], np.median(samples[:, 0]))
    # upper hull: every valid tongue sample on or below it, and its vertices are samples
    assert _below(samples[:, 1:], contour).min() > -1e-9
    d = np.linalg.norm(contour[:, None, 1:] - samples[None, :, 1:], axis=2).min(axis=1)
    assert d.max() < 1e-9
    # concave chain (upper hull): slopes decrease
    slopes = np.diff(contour[:, 2]) / np.diff(contour[:, 1])
    assert np.all(np.diff(slopes) < 1e-9)
    # the true palate is concave, so the hull stays below it, and reaches the closest approach
    inside = (contour[:, 1] >= truth.palate[0, 1]) & (contour[:, 1] <= truth.palate[-1, 1])
    gap = np.interp(contour[inside, 1], truth.palate[:, 1], truth.palate[:, 2]) - contour[inside, 2]
    sample_gap = np.interp(samples[:, 1], truth.palate[:, 1], truth.palate[:, 2]) - samples[:, 2]
    assert gap.min() >= 0 and gap.min() <= sample_gap.min() + 1e-9


def _touching_recording(rng: np.random.Generator) -> tuple[Recording, np.ndarray]:
    """Tongue coils under a concave palate z = 16 − (y − 35)²/80, some samples touching it."""
    n = 400
    y = rng.uniform([5, 20, 40], [30, 50, 65], (n, 3))
    palate = 16 - (y - 35) ** 2 / 80
    gap = rng.exponential(4.0, (n, 3))
    gap[rng.random((n, 3)) < 0.05] = 0.0
    pos = np.stack([rng.normal(1.0, 0.5, (n, 3)), y, palate - gap], axis=-1)
    touching = np.column_stack([y[gap == 0], palate[gap == 0]])
    rec = Recording(("T1", "T2", "T3"), np.arange(n) / 100.0, pos, None, np.ones((n, 3), bool), 100.0)
    return rec, touching


def test_contour_meets_the_palate_where_the_tongue_touched():
    rec, touching = _touching_recording(np.random.default_rng(3))
    contour = palate_contour(rec, ["T1", "T2", "T3"], x_mm=0.0)
    assert len(touching) > 10 and np.all(contour[:, 0] == 0.0)
    np.testing.assert_allclose(_below(touching, contour), 0.0, atol=1e-9)
    ys = np.linspace(contour[0, 1], contour[-1, 1], 200)
    assert np.all(np.interp(ys, contour[:, 1], contour[:, 2]) <= 16 - (ys - 35) ** 2 / 80 + 1e-9)


def test_palate_trace_and_resampling():
    rng = np.random.default_rng(1)
    _, truth = synthetic_speaker(duration_s=1.0)
    sweep = np.vstack([resample_polyline(truth.palate, 400)] * 2)  # forth and back along the palate
    n = len(sweep)
    noisy = sweep + rng.normal(0.0, 0.2, sweep.shape)
    noisy[::7, 2] -= rng.uniform(1, 5, len(noisy[::7]))  # the probe lifts off now and then
    trace = Recording(("PAL",), np.arange(n) / 100.0, noisy[:, None], None, np.ones((n, 1), bool), 100.0)
    for source in (trace, "PAL"):
        rec = trace if source == "PAL" else synthetic_speaker(duration_s=1.0)[0]
        contour = palate_contour(rec, trace=source, n_points=40)
        assert len(contour) == 40 and np.all(np.diff(contour[:, 1]) > 0)
        err = np.interp(contour[:, 1], truth.palate[:, 1], truth.palate[:, 2]) - contour[:, 2]
        assert np.abs(err[2:-2]).max() < 0.8 and abs(np.median(err)) < 0.3
    steps = np.linalg.norm(np.diff(contour, axis=0), axis=1)
    assert steps.std() < 0.01 * steps.mean()  # evenly spaced by arc length


def test_hull_and_envelope_helpers():
    pts = np.array([[0, 0], [1, 1], [2, 0], [1, 0.5], [0, -3], [2, -1]], dtype=float)
    np.testing.assert_allclose(upper_hull(pts), [[0, 0], [1, 1], [2, 0]])
    trace = np.array([[0.1, 1.0], [0.4, 3.0], [0.5, 2.6], [1.2, 2.0], [1.5, 0.0]])
    env = upper_envelope(trace, bin_mm=1.0, band_mm=0.5, smooth_bins=1)
    np.testing.assert_allclose(env, [[0.45, 2.8], [1.2, 2.0]])


def test_errors():
    rec, _ = synthetic_speaker(duration_s=0.5)
    with pytest.raises(ValueError, match="not in the recording"):
        palate_contour(rec, ["T1", "tongue"])
    with pytest.raises(ValueError, match="midsagittal"):
        palate_contour(rec, plane="coronal")
    with pytest.raises(ValueError, match="trace coil"):
        palate_contour(rec, trace="PAL")
    few = rec.replace(valid=np.zeros_like(rec.valid))
    with pytest.raises(ValueError, match="at least 3 valid samples"):
        palate_contour(few)


def test_save_and_load_contour(tmp_path):
    rec, _ = synthetic_speaker(duration_s=2.0, head_motion=False)
    contour = palate_contour(rec, n_points=25)
    for name in ("c.ply", "c.csv"):
        save_contour(tmp_path / name, contour)
        np.testing.assert_allclose(load_contour(tmp_path / name), contour, atol=1e-6)
    text = (tmp_path / "c.ply").read_text()
    assert "element vertex 25" in text and "element edge 24" in text
    assert (tmp_path / "c.csv").read_text().startswith("x_mm,y_mm,z_mm\n")
    (tmp_path / "bad.csv").write_text("x_mm,y_mm,z_mm\n1,2,3\n1,2\n")
    with pytest.raises(EmaFormatError, match="line 3"):
        load_contour(tmp_path / "bad.csv")
    with pytest.raises(ValueError, match=r"\.ply or \.csv"):
        save_contour(tmp_path / "c.txt", contour)


@pytest.mark.parametrize(("path", "kwargs", "coils"), [
    ("mocha/fsew0_001_reconstructed_binary.ema", {"layout": "mocha"}, None),
    ("ag501/0021.pos", {}, ROLE_PRESETS["ag501-reidy"]),
])
def test_real_recordings_plausible(shared_data, path, kwargs, coils):
    rec = read_recording(shared_data / path, **kwargs)
    contour = palate_contour(rec, coils)
    names = ["tt", "tb", "td"] if coils is None else [coils[r] for r in ("tongue_tip", "tongue_blade",
                                                                          "tongue_dorsum")]
    samples = _tongue_samples(rec, names)
    assert np.all(np.diff(contour[:, 1]) > 0) and len(contour) >= 4
    assert _below(samples[:, 1:], contour).min() > -1e-9
    for name in names:  # above each coil's mean position, by a few mm
        mean = np.nanmean(rec.position(name), axis=0)
        assert 1.0 < _below(mean[None, 1:], contour)[0] < 20.0
    assert contour[0, 1] <= samples[:, 1].min() + 1e-9 and contour[-1, 1] >= samples[:, 1].max() - 1e-9
    if rec.meta.get("dimensions") == 2:
        assert np.all(contour[:, 0] == 0.0)


def test_cli_palate(tmp_path, capsys, shared_data):
    parser = argparse.ArgumentParser()
    add_mesh(parser.add_subparsers(dest="command"))
    out = tmp_path / "palate.csv"
    args = parser.parse_args(["mesh", "palate", str(shared_data / "mocha" / "fsew0_001_reconstructed_binary.ema"),
                              str(out), "--layout", "mocha", "--n-points", "30"])
    assert args.func(args) == 0
    assert "points: 30" in capsys.readouterr().out
    assert load_contour(out).shape == (30, 3)
