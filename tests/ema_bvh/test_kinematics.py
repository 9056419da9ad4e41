"""Kinematic signals: the differentiator, speeds, distances, palate distance, specs and the CSV table."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from ema_rig.ema_bvh.kinematics import (
    Palate,
    compute_signals,
    derivative,
    distance,
    jaw_opening,
    palate_distance,
    parse_signal,
    speed,
    velocity,
    write_signals_csv,
)
from ema_rig.ema_bvh.recording import Recording


def _rec(positions, rate=100.0, coils=("A", "B"), valid=None):
    p = np.asarray(positions, dtype=float)
    f = p.shape[0]
    v = np.isfinite(p).all(-1) if valid is None else valid
    return Recording(coils=coils, times=np.arange(f) / rate, positions=p, orientations=None, valid=v,
                     sample_rate=rate)


def test_derivative_is_central_differences_like_np_gradient(synthetic):
    rec, _ = synthetic
    np.testing.assert_allclose(velocity(rec), np.gradient(rec.positions, rec.times, axis=0), atol=1e-9)


def test_derivative_never_crosses_a_gap():
    t = np.arange(10) / 10.0
    y = t ** 2
    y[4] = np.nan
    d = derivative(y, t)
    assert np.isnan(d[4])
    assert d[3] == pytest.approx((y[3] - y[2]) / 0.1)  # backward: its right neighbour is missing
    assert d[5] == pytest.approx((y[6] - y[5]) / 0.1)  # forward
    assert d[6] == pytest.approx((y[7] - y[5]) / 0.2)  # central
    lone = np.array([np.nan, 1.0, np.nan, 2.0, 3.0])
    assert np.isnan(derivative(lone, np.arange(5.0))[1])  # no valid neighbour: no velocity


def test_speed_of_a_circle_is_constant_and_2d_drops_x():
    rate, r, w = 200.0, 10.0, 2 * np.pi * 2
    t = np.arange(400) / rate
    a = np.stack([np.zeros_like(t), r * np.cos(w * t), r * np.sin(w * t)], -1)
    b = np.stack([5 * t, np.zeros_like(t), np.zeros_like(t)], -1)  # moves along x only
    rec = _rec(np.stack([a, b], 1), rate)
    s = speed(rec, "A")
    np.testing.assert_allclose(s[1:-1], r * w, rtol=2e-3)  # central differences: error ~ (w/rate)²/6
    np.testing.assert_allclose(speed(rec, "B")[1:-1], 5.0, rtol=1e-9)
    np.testing.assert_allclose(speed(rec, "B", dims=2), 0.0, atol=1e-12)


def test_distance_jaw_opening_and_invalid_samples():
    p = np.zeros((5, 2, 3))
    p[:, 1, 2] = [-10, -12, -15, -11, np.nan]
    rec = _rec(p)
    np.testing.assert_allclose(distance(rec, "A", "B")[:4], [10, 12, 15, 11])
    assert np.isnan(distance(rec, "A", "B")[4])
    np.testing.assert_allclose(jaw_opening(rec, "B")[:4], [0, 2, 5, 1])
    assert np.isnan(jaw_opening(rec, "B")[4])


def test_palate_distance_contour_points_and_trace():
    p = np.zeros((3, 2, 3))
    p[:, 0] = [[0, 5, -3], [0, 20, 1], [3, 5, -3]]
    rec = _rec(p)
    contour = np.array([[0.0, 0.0], [30.0, 0.0]])  # a flat palate at z = 0 (y, z)
    np.testing.assert_allclose(palate_distance(rec, "A", contour), [3, 1, 3])
    cloud = Palate(np.array([[0.0, 5.0, 0.0], [0.0, 20.0, 0.0]]), kind="points")
    np.testing.assert_allclose(palate_distance(rec, "A", cloud), [3, 1, np.hypot(3, 3)])
    trace = _rec(np.array([[[0.0, 5.0, 0.0]], [[0.0, 20.0, 0.0]]]), coils=("P",))
    np.testing.assert_allclose(palate_distance(rec, "A", Palate.from_trace(trace, "P")), [3, 1, np.hypot(3, 3)])


@pytest.mark.parametrize("text, coils, quantity", [
    ("A.speed", ("A",), "speed"), ("A", ("A",), "pos"), ("A.z", ("A",), "z"), ("A.vz", ("A",), "vz"),
    ("A-B", ("A", "B"), "dist"), ("A-B.2d", ("A", "B"), "2d"), ("head-left-B", ("head-left", "B"), "dist"),
])
def test_parse_signal(text, coils, quantity):
    s = parse_signal(text, ("A", "B", "head-left"))
    assert (s.coils, s.quantity) == (coils, quantity)


@pytest.mark.parametrize("text, message", [
    ("C.speed", "no coil 'C'"), ("A.spede", "unknown quantity"), ("A-B.speed", "a coil pair takes"),
    ("A-A", "to itself"), ("", "empty"),
])
def test_parse_signal_errors(text, message):
    with pytest.raises(ValueError, match=message):
        parse_signal(text, ("A", "B"))


def test_signals_csv_has_units_and_empty_cells_for_invalid(tmp_path, synthetic):
    rec, _ = synthetic
    rec = rec.time_slice(0, 0.5)
    valid = rec.valid.copy()
    valid[10:14, rec.index("T1")] = False
    rec = rec.replace(valid=valid)
    sigs = compute_signals(rec, "T1.speed,upperlip-lowerlip,T1,T1.accel", filter_hz=20)
    out = write_signals_csv(tmp_path / "k.csv", rec, sigs)
    rows = list(csv.reader(out.open()))
    assert rows[0] == ["time (s)", "T1.speed (mm/s)", "upperlip-lowerlip (mm)", "T1.x (mm)", "T1.y (mm)",
                       "T1.z (mm)", "T1.accel (mm/s^2)"]
    assert len(rows) == rec.n_frames + 1
    assert rows[1 + 11][1] == "" and rows[1 + 11][3] == ""  # invalid stays invalid
    assert rows[1 + 11][2] != ""  # the lips were valid
    assert float(rows[1 + 50][1]) > 0


def test_filter_above_nyquist_is_refused(synthetic):
    rec, _ = synthetic
    with pytest.raises(ValueError, match="Nyquist"):
        compute_signals(rec, "T1.speed", filter_hz=150)


def test_csv_cells_keep_times_to_the_microsecond():
    from ema_rig.ema_bvh.kinematics import csv_cell

    assert csv_cell(3599.995, seconds=True) == "3599.995000"
    assert csv_cell(123.4567891) == "123.457" and csv_cell(float("nan")) == "" and csv_cell(None) == ""
    assert csv_cell('a,"b"') == '"a,""b"""'
