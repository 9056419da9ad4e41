"""Gesture landmarks (MVIEW lp_findgest convention): a hand-computed case, synthetic movements, tables, TextGrid."""

from __future__ import annotations

import csv

import numpy as np
import pytest
from scipy.optimize import brentq

from ema_rig.ema_bvh.labels import Label, read_tiers
from ema_rig.ema_bvh.landmark_output import write_landmarks_csv, write_landmarks_textgrid
from ema_rig.ema_bvh.landmarks import (
    LANDMARKS,
    GestureFinder,
    Thresholds,
    TrackSignal,
    gestures_for_labels,
    landmark_signal,
)
from ema_rig.ema_bvh.recording import Recording


def _track(values, rate):
    v = np.asarray(values, dtype=float)
    v = v[:, None] if v.ndim == 1 else v
    return TrackSignal("s", np.arange(len(v)) / rate, v, tuple("xyz"[: v.shape[1]]), rate)


def test_hand_computed_case():
    # 1 sample per second, so |v| is half the central difference:
    # p  0 0 0 0 1 3 7 10 11 11.5 11 9 6 3 1 .5 .5 .5 1 2 3
    # v  0 0 0 .5 1.5 3 3.5 2 .75 0 1.25 2.5 3 2.5 1.25 .25 0 .25 .75 1 1
    # minima of v: 2, 9, 16; MAXC = 9 (nearest the middle, 10); limits 2 and 16 (the ranges 3.5 and 3 exceed
    # 20 % / 15 % of the window's peak 3.5).  PVEL = 6 (3.5), PVEL2 = 12 (3).
    # GONS: first v > 0.2·3.5 = 0.7 after 2 → 4;  NONS: last v > 0.15·3.5 = 0.525 before 9 → 8;
    # NOFFS: first v > 0.15·3 = 0.45 after 9 → 10;  GOFFS: last v > 0.2·3 = 0.6 before 16 → 14.
    p = [0, 0, 0, 0, 1, 3, 7, 10, 11, 11.5, 11, 9, 6, 3, 1, 0.5, 0.5, 0.5, 1, 2, 3]
    g = GestureFinder(_track(p, 1.0), smooth=None).find((0, 20))
    assert g.found, g.note
    assert g.index == dict(zip(LANDMARKS, (4, 6, 8, 9, 10, 12, 14), strict=True))
    assert g.speed["pvel"] == pytest.approx(3.5) and g.speed["pvel2"] == pytest.approx(3.0)
    assert g.peak_displacement == pytest.approx(10.5) and g.peak_displacement2 == pytest.approx(10.5)
    assert g.position["maxc"][0] == pytest.approx(11.5)


def _minjerk(t, t0, t1, a, b):
    tau = np.clip((t - t0) / (t1 - t0), 0, 1)
    return a + (b - a) * (10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5)


def _expected(t0, t1, t2, th: Thresholds):
    """Landmark times of a minimum-jerk closing (t0→t1) and opening (t1→t2) movement, solved analytically."""
    bell = lambda tau: 16 * tau ** 2 * (1 - tau) ** 2  # noqa: E731  speed / peak speed
    cross = lambda level, lo, hi: brentq(lambda x: bell(x) - level, lo, hi)  # noqa: E731
    at = lambda a, b, tau: a + (b - a) * tau  # noqa: E731
    return {"gons": at(t0, t1, cross(th.gons, 0, 0.5)), "pvel": at(t0, t1, 0.5),
            "nons": at(t0, t1, cross(th.nons, 0.5, 1)), "maxc": t1, "noffs": at(t1, t2, cross(th.noffs, 0, 0.5)),
            "pvel2": at(t1, t2, 0.5), "goffs": at(t1, t2, cross(th.goffs, 0.5, 1))}


@pytest.mark.parametrize("rate, t0, t1, t2, amp, back, th", [
    (200.0, 0.50, 0.80, 1.15, 10.0, 8.0, Thresholds()),
    (250.0, 0.31, 0.52, 0.90, 6.0, 6.0, Thresholds()),
    (500.0, 0.40, 0.62, 0.81, 3.0, 2.0, Thresholds.mview()),
    (100.0, 0.60, 1.00, 1.30, 12.0, 4.0, Thresholds(gons=0.1, nons=0.3, noffs=0.25, goffs=0.1)),
])
def test_synthetic_movements_within_one_sample(rate, t0, t1, t2, amp, back, th):
    t = np.arange(0, 2.0, 1 / rate)
    z = np.where(t < t1, _minjerk(t, t0, t1, 0, amp), _minjerk(t, t1, t2, amp, amp - back))
    g = GestureFinder(_track(z, rate), th).find((0.2, 1.6))
    assert g.found, g.note
    expected = _expected(t0, t1, t2, th)
    for k in LANDMARKS:
        assert abs(g.time[k] - expected[k]) <= 1 / rate + 1e-9, (k, g.time[k], expected[k])


def test_3d_movement_uses_tangential_velocity_and_a_recording_spec():
    rate = 200.0
    t = np.arange(0, 2.0, 1 / rate)
    direction = np.array([0.3, -0.8, 0.52]) / np.linalg.norm([0.3, -0.8, 0.52])
    s = np.where(t < 0.9, _minjerk(t, 0.6, 0.9, 0, 9), _minjerk(t, 0.9, 1.2, 9, 0))
    pos = np.zeros((len(t), 2, 3))
    pos[:, 0] = s[:, None] * direction
    pos[:, 1] = -20.0 * direction  # on the line of motion: the distance is 20 + s
    rec = Recording(coils=("UL", "LL"), times=t, positions=pos, orientations=None,
                    valid=np.ones((len(t), 2), bool), sample_rate=rate)
    exp = _expected(0.6, 0.9, 1.2, Thresholds())
    for spec in ("UL.speed", "UL-LL"):
        g = GestureFinder(landmark_signal(rec, spec)).find((0.4, 1.5))
        assert g.found, (spec, g.note)
        for k in LANDMARKS:
            assert abs(g.time[k] - exp[k]) <= 1 / rate + 1e-9, (spec, k)
    assert landmark_signal(rec, "UL.speed").components == ("x", "y", "z")
    with pytest.raises(ValueError, match="acceleration"):
        landmark_signal(rec, "UL.accel")


def _two_gestures():
    rate = 200.0
    t = np.arange(0, 3.0, 1 / rate)
    z = np.where(t < 0.8, _minjerk(t, 0.5, 0.8, 0, 8), _minjerk(t, 0.8, 1.1, 8, 0))
    z = z + np.where(t < 2.0, _minjerk(t, 1.7, 2.0, 0, 5), _minjerk(t, 2.0, 2.3, 5, 0))
    return _track(z, rate)


def test_label_tier_batch_tables_and_textgrid(tmp_path):
    finder = GestureFinder(_two_gestures())
    labels = [Label(0.0, 0.7, "a"), Label(0.7, 0.9, "p"), Label(0.9, 1.9, "a"), Label(1.9, 2.1, "b"),
              Label(2.1, 3.0, "sil")]
    gestures = gestures_for_labels(finder, labels, match=r"^[pb]$", pad_s=0.3)
    assert [g.label for g in gestures] == ["p", "b"]
    assert all(g.found for g in gestures)
    assert gestures[0].time["maxc"] == pytest.approx(0.8, abs=0.005)
    assert gestures[1].time["maxc"] == pytest.approx(2.0, abs=0.005)
    # a token without a gesture still gets its row, with the reason
    gestures += gestures_for_labels(finder, [Label(2.5, 2.9, "p")], pad_s=0.0)
    assert not gestures[-1].found and gestures[-1].note
    out = write_landmarks_csv(tmp_path / "lm.csv", gestures)
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 3
    assert float(rows[0]["maxc (s)"]) == pytest.approx(gestures[0].time["maxc"])
    assert float(rows[1]["pvel speed (mm/s)"]) > 0 and rows[1]["maxc x (mm)"] != ""
    assert rows[2]["gons (s)"] == "" and rows[2]["note"]
    tg = write_landmarks_textgrid(tmp_path / "lm.TextGrid", gestures, xmin=0.0, xmax=3.0)
    tiers = read_tiers(tg)
    assert [(t.name, t.kind) for t in tiers] == [("s", "point")]
    marks = [(lab.start_s, lab.text) for lab in tiers[0].labels]
    assert len(marks) == 14
    assert [m for _, m in marks[:7]] == [k.upper() for k in LANDMARKS]
    assert marks[3][0] == pytest.approx(gestures[0].time["maxc"])
    empty = write_landmarks_textgrid(tmp_path / "none.TextGrid", [], xmin=0.0, xmax=3.0)
    assert read_tiers(empty) == []


def test_extremum_picks_the_closure_not_the_opening():
    rate = 200.0
    t = np.arange(0, 2.0, 1 / rate)
    # lip aperture: 12 mm, fast closing to 2 mm (a /p/), opening to 20 mm (a vowel), closing back to 12 mm;
    # the widest speed valley is the vowel's plateau, but a closure is a minimum of the aperture
    d = (12 - _minjerk(t, 0.1, 0.5, 0, 10) + _minjerk(t, 0.5, 0.65, 0, 18) - _minjerk(t, 0.95, 1.15, 0, 8))
    track = _track(d, rate)
    anywhere = GestureFinder(track).find((0.05, 1.5))
    closure = GestureFinder(track, extremum="min").find((0.05, 1.5))
    assert anywhere.time["maxc"] == pytest.approx(0.8, abs=0.16)  # the opening's plateau
    assert closure.time["maxc"] == pytest.approx(0.5, abs=1 / rate + 1e-9)
    assert closure.position["maxc"][0] == pytest.approx(2.0, abs=0.01)
    assert GestureFinder(track, extremum="max").find((0.05, 1.5)).position["maxc"][0] > 19
    with pytest.raises(ValueError, match="one-dimensional"):
        GestureFinder(_track(np.zeros((50, 2)), rate), extremum="min")


def test_window_without_a_gesture_says_why():
    finder = GestureFinder(_two_gestures())
    assert "fewer than 5" in finder.find((1.0, 1.01)).note
    assert not finder.find((2.6, 2.9)).found


def test_thresholds_are_checked():
    with pytest.raises(ValueError, match="fraction"):
        Thresholds(gons=20)
