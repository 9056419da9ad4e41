"""ema2bvh end to end: single files, corpora, info, errors that do not stop a batch."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ema_rig.ema_bvh import cli
from ema_rig.ema_bvh.bvh import read_bvh
from ema_rig.ema_bvh.synth import synthetic_recording


def test_synthetic_to_bvh(tmp_path):
    out = tmp_path / "speaker.bvh"
    assert cli.main(["--synthetic", "-o", str(out)]) == 0
    rec = read_bvh(out)
    ref = synthetic_recording()
    assert rec.coils == ref.coils
    assert rec.n_frames == ref.n_frames
    np.testing.assert_allclose(rec.positions, ref.positions, atol=1e-3)


def test_corpus_directory_with_a_broken_file(tmp_path, capsys):
    from ema_rig.ema_bvh.est_write import write_est

    corpus = tmp_path / "corpus" / "spk1"
    corpus.mkdir(parents=True)
    rec = synthetic_recording(duration_s=0.5)
    write_est(rec, corpus / "a.ema")
    write_est(rec.select(["T1", "T2", "T3"]), corpus / "b.ema", binary=False)
    (corpus / "broken.ema").write_bytes(b"EST_File Track\nDataType binary\nNumFrames 99\n")
    out_dir = tmp_path / "bvh"
    status = cli.main([str(tmp_path / "corpus"), "--out-dir", str(out_dir), "--jobs", "2", "--units", "mm"])
    err = capsys.readouterr().err
    assert status == 1
    assert (out_dir / "spk1" / "a.bvh").is_file()
    assert (out_dir / "spk1" / "b.bvh").is_file()
    assert not (out_dir / "spk1" / "broken.bvh").exists()
    error_lines = [line for line in err.splitlines() if "error:" in line]
    assert len(error_lines) == 1 and "broken.ema" in error_lines[0]
    back = read_bvh(out_dir / "spk1" / "b.bvh")
    assert back.coils == ("T1", "T2", "T3")
    np.testing.assert_allclose(back.positions, rec.select(["T1", "T2", "T3"]).positions, atol=2e-3)


def test_info_json(tmp_path, capsys):
    from ema_rig.ema_bvh.est_write import write_est

    path = tmp_path / "x.ema"
    write_est(synthetic_recording(duration_s=1.0), path)
    assert cli.main(["--info", "--json", str(path), "--units", "mm"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["frames"] == 200
    assert info["sample_rate_hz"] == pytest.approx(200.0)
    assert info["has_orientation"] is True
    assert set(info["invalid_fraction"]) == set(info["coils"])


def test_missing_file_is_one_line_error(tmp_path, capsys):
    status = cli.main([str(tmp_path / "nope.ema"), "-o", str(tmp_path / "x.bvh")])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 1
    assert len(err) == 1 and "nope.ema" in err[0] and "Traceback" not in err[0]
    assert not (tmp_path / "x.bvh").exists()


def test_usage_errors_exit_2(tmp_path):
    with pytest.raises(SystemExit) as exc:
        cli.main([])
    assert exc.value.code == 2
    with pytest.raises(SystemExit) as exc:
        cli.main(["a.ema", "b.ema", "-o", "x.bvh"])
    assert exc.value.code == 2


def test_never_valid_coils_left_out_unless_asked(tmp_path, capsys):
    from ema_rig.ema_bvh.est_write import write_est

    rec = synthetic_recording(duration_s=0.2)
    valid = rec.valid.copy()
    valid[:, rec.index("nose")] = False
    src = tmp_path / "gappy.ema"
    write_est(rec.replace(valid=valid), src)
    assert cli.main([str(src), "-o", str(tmp_path / "a.bvh")]) == 0
    assert "nose" in capsys.readouterr().err
    assert "nose" not in read_bvh(tmp_path / "a.bvh").coils
    assert cli.main([str(src), "-o", str(tmp_path / "b.bvh"), "--keep-empty"]) == 0
    assert "nose" in read_bvh(tmp_path / "b.bvh").coils


def test_amplitude_file_solved_head_corrected_and_filtered(tmp_path):
    """The issue's example: ema2bvh raw.amp -o out.bvh --head-correct ... --filter 20."""
    from ema_rig.ema_bvh import forward_amplitudes, write_amp
    from ema_rig.ema_bvh.axes import CARSTENS_TO_CANONICAL, to_canonical

    rec = synthetic_recording(duration_s=0.5)
    centred = rec.positions - rec.positions.reshape(-1, 3).mean(axis=0)
    pos_c = to_canonical(centred, CARSTENS_TO_CANONICAL.T)  # canonical -> Carstens axes
    axes_c = to_canonical(rec.orientations, CARSTENS_TO_CANONICAL.T)
    amps = forward_amplitudes(pos_c, axes_c)
    raw = tmp_path / "raw.amp"
    write_amp(raw, amps)
    calib = tmp_path / "calib.txt"
    calib.write_text("# unit factors\n" + "\n".join(["1 1 1 1 1 1"] * 12) + "\n")

    plain = tmp_path / "plain.bvh"
    assert cli.main([str(raw), "-o", str(plain), "--calibration", str(calib)]) == 0
    solved = read_bvh(plain)
    assert solved.coils == tuple(f"Ch{i}" for i in range(1, 11))  # the two empty channels are left out
    np.testing.assert_allclose(solved.positions, centred, atol=2e-3)

    out = tmp_path / "out.bvh"
    refs = ",".join(f"Ch{rec.index(c) + 1}" for c in ("ref", "nose", "head_left", "head_right"))
    assert cli.main([str(raw), "-o", str(out), "--head-correct", refs, "--filter", "20"]) == 0
    clean = read_bvh(out)
    head = [rec.index(c) for c in ("ref", "nose", "head_left", "head_right")]
    # after head correction the head references are still
    assert clean.positions[:, head].std(axis=0).max() < 0.05
