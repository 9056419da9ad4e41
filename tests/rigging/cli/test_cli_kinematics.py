"""``ema-rig kinematics`` and ``ema-rig landmarks``: tables, TextGrid, plot, corpus, errors, real recordings."""

from __future__ import annotations

import csv
import itertools

import numpy as np
import pytest

from ema_rig.ema_bvh.est_write import write_est
from ema_rig.ema_bvh.labels import read_tiers
from ema_rig.ema_bvh.synth import synthetic_recording
from ema_rig.rigging.cli import main


@pytest.fixture(scope="module")
def speaker(tmp_path_factory):
    """A 3 s synthetic EST recording with a label file of 0.25 s intervals beside it."""
    d = tmp_path_factory.mktemp("spk")
    rec = synthetic_recording(duration_s=3.0, head_motion=False)
    write_est(rec, d / "spk.ema")
    edges = np.arange(0.0, 3.0001, 0.25)
    (d / "spk.lab").write_text("".join(f"{a:.2f} {b:.2f} {'c' if k % 2 else 'v'}\n"
                                       for k, (a, b) in enumerate(itertools.pairwise(edges))))
    return d / "spk.ema"


def test_kinematics_csv(tmp_path, speaker, capsys):
    out = tmp_path / "k.csv"
    assert main(["kinematics", str(speaker), "--signals", "T1.speed,upperlip-lowerlip,jaw.opening",
                 "--csv", str(out)]) == 0
    rows = list(csv.reader(out.open()))
    assert rows[0] == ["time (s)", "T1.speed (mm/s)", "upperlip-lowerlip (mm)", "jaw.opening (mm)"]
    assert len(rows) == 601
    assert "600 rows" in capsys.readouterr().out


def test_kinematics_corpus_and_one_bad_file(tmp_path, speaker, fixtures_dir, capsys):
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    (corpus / "a.ema").write_bytes(speaker.read_bytes())
    (corpus / "b.mat").write_bytes((fixtures_dir / "synthetic_mview.mat").read_bytes())
    (corpus / "c.ema").write_bytes(b"EST_File Track\nbroken")
    code = main(["kinematics", str(corpus), "--signals", "T1.speed", "--out-dir", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 1
    assert (tmp_path / "out" / "a.csv").is_file() and not (tmp_path / "out" / "c.csv").exists()
    assert "b.mat" in err and "c.ema" in err  # the MVIEW file has TT, not T1
    assert len([ln for ln in err.splitlines() if ln.startswith("ema-rig: error:")]) == 2


@pytest.mark.parametrize("argv, message", [
    (["--signals", "T9.speed", "--csv", "{out}/k.csv"], "no coil 'T9'"),
    (["--signals", "T1.speed", "--csv", "{out}/k.txt"], "expected a .csv file"),
    (["--signals", "T1.palate", "--csv", "{out}/k.csv"], "needs a palate"),
    (["--signals", "T1.speed", "--csv", "{out}/k.csv", "--filter", "150"], "Nyquist"),
])
def test_kinematics_errors_are_one_line_and_write_nothing(tmp_path, speaker, capsys, argv, message):
    argv = [a.replace("{out}", str(tmp_path)) for a in argv]
    assert main(["kinematics", str(speaker), *argv]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ema-rig: error:") and message in err[0]
    assert not list(tmp_path.iterdir())


def test_landmarks_from_labels_csv_textgrid_plot(tmp_path, speaker, capsys):
    out, tg, png = tmp_path / "lm.csv", tmp_path / "lm.TextGrid", tmp_path / "lm.png"
    assert main(["landmarks", str(speaker), "--signal", "T1.speed", "--signal", "upperlip-lowerlip",
                 "--labels", str(speaker.with_suffix(".lab")), "--label-match", "^c$", "--csv", str(out),
                 "--textgrid", str(tg), "--plot", str(png)]) == 0
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 12 and {r["signal"] for r in rows} == {"T1.speed", "upperlip-lowerlip"}
    assert {r["label"] for r in rows} == {"c"}
    found = [r for r in rows if r["maxc (s)"]]
    assert len(found) >= 8
    for r in found:
        t = [float(r[f"{k} (s)"]) for k in ("gons", "pvel", "nons", "maxc", "noffs", "pvel2", "goffs")]
        assert t == sorted(t)
        assert float(r["pvel speed (mm/s)"]) > 0
    tiers = read_tiers(tg)
    assert [t.name for t in tiers] == ["T1.speed", "upperlip-lowerlip"] and all(t.kind == "point" for t in tiers)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "gestures found" in capsys.readouterr().out


def test_landmarks_in_a_window(tmp_path, speaker):
    out = tmp_path / "w.csv"
    assert main(["landmarks", str(speaker), "--signal", "T1.z", "--signal", "T1.speed", "--window", "0.5,1.5",
                 "--window", "1.5,2.5", "--thresholds", "0.2,0.2,0.2,0.2", "--extremum", "max", "--csv", str(out)]) == 0
    rows = list(csv.DictReader(out.open()))
    assert [float(r["window start (s)"]) for r in rows] == [0.5, 1.5, 0.5, 1.5]
    assert "maxc z (mm)" in rows[0]


@pytest.mark.parametrize("argv, message", [
    (["--signal", "T1.speed", "--csv", "{out}/x.csv"], "give --window START,END or --labels FILE"),
    (["--signal", "T1.speed", "--window", "2,1", "--csv", "{out}/x.csv"], None),  # argparse: exit 2
    (["--signal", "T1.accel", "--window", "0,1", "--csv", "{out}/x.csv"], "not an acceleration"),
    (["--signal", "T1.speed", "--labels", "{out}/none.lab", "--csv", "{out}/x.csv"], "no such label file"),
    (["--signal", "T1.speed", "--labels", "LAB", "--tier", "words", "--csv", "{out}/x.csv"], "no tier named"),
    (["--signal", "T1.speed", "--window", "0,1", "--textgrid", "{out}/x.csv"], "TextGrid"),
])
def test_landmarks_errors(tmp_path, speaker, capsys, argv, message):
    argv = [a.replace("{out}", str(tmp_path)).replace("LAB", str(speaker.with_suffix(".lab"))) for a in argv]
    if message is None:
        with pytest.raises(SystemExit):
            main(["landmarks", str(speaker), *argv])
        return
    assert main(["landmarks", str(speaker), *argv]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ema-rig: error:") and message in err[0], err
    assert not list(tmp_path.iterdir())


def test_landmarks_on_mocha_with_its_labels(tmp_path, shared_data):
    rec = shared_data / "mocha" / "fsew0_001_reconstructed_binary.ema"
    out, tg = tmp_path / "m.csv", tmp_path / "m.TextGrid"
    assert main(["landmarks", str(rec), "--signal", "tt.speed", "--signal", "ul-ll", "--labels",
                 str(shared_data / "mocha" / "fsew0_001.lab"), "--csv", str(out), "--textgrid", str(tg)]) == 0
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 2 * 18  # every label of the utterance, for both signals
    assert sum(bool(r["maxc (s)"]) for r in rows) >= 0.7 * len(rows)
    assert [t.kind for t in read_tiers(tg)] == ["point", "point"]


def test_landmarks_on_ag501_word_windows(tmp_path, shared_data):
    out = tmp_path / "a.csv"
    # no label file comes with 0021; its word intervals (spala, skavi) are in the ag501 package's README
    assert main(["landmarks", str(shared_data / "ag501" / "0021.pos"), "--signal", "Ch6-Ch7", "--signal",
                 "Ch5.speed", "--window", "6.455,7.382", "--window", "15.328,16.315", "--csv", str(out)]) == 0
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 4 and all(r["maxc (s)"] for r in rows)


def test_landmarks_over_a_corpus_find_each_recordings_labels(tmp_path, speaker):
    corpus = tmp_path / "corpus"
    (corpus / "b").mkdir(parents=True)
    for target in (corpus / "a.ema", corpus / "b" / "c.ema"):
        target.write_bytes(speaker.read_bytes())
        target.with_suffix(".lab").write_text(speaker.with_suffix(".lab").read_text())
    (corpus / "lonely.ema").write_bytes(speaker.read_bytes())  # no labels beside it: one error line
    out, tg = tmp_path / "all.csv", tmp_path / "tg"
    assert main(["landmarks", str(corpus), "--signal", "T1.speed", "--label-match", "^c$", "--csv", str(out),
                 "--textgrid", str(tg)]) == 1
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 12 and {r["source"] for r in rows} == {str(corpus / "a.ema"), str(corpus / "b" / "c.ema")}
    assert sorted(p.relative_to(tg).as_posix() for p in tg.rglob("*.TextGrid")) == [
        "a.landmarks.TextGrid", "b/c.landmarks.TextGrid"]
