"""Real files of one recording in several formats agree once read (../shared/data)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from ema_rig.ema_bvh import EmaFormatError, read_bvh, read_pos, read_recording, write_bvh


def test_artk_vectors_agree_across_est_pos_and_text(shared_data):
    artk = shared_data / "artk"
    est = read_recording(artk / "esttrack.bin")
    est_ascii = read_recording(artk / "esttrack.txt")
    # ArTK's ag500.pos counts 1 … 840 (angles up to 838°): a test pattern, not a recording, so
    # sniffing refuses it as a headerless AG500 file; read as AG500 on purpose it agrees with the rest
    with pytest.raises(EmaFormatError, match=r"not a recognised EMA file.*theta"):
        read_recording(artk / "ag500.pos")
    pos = read_pos(artk / "ag500.pos")
    txt = read_recording(artk / "ag500.txt")
    assert est.coils == pos.coils == txt.coils == tuple(f"Ch{i}" for i in range(1, 13))
    for other in (est_ascii, pos, txt):
        np.testing.assert_allclose(other.positions, est.positions, atol=0.005)
        np.testing.assert_allclose(other.orientations, est.orientations, atol=1e-4)
    np.testing.assert_allclose(pos.extra["rms"], est.extra["rms"], atol=0.005)


def test_mocha_binary_ascii_and_original_layout_agree(shared_data):
    mocha = shared_data / "mocha"
    binary = read_recording(mocha / "fsew0_001_reconstructed_binary.ema")
    ascii_ = read_recording(mocha / "fsew0_001_reconstructed_ascii.ema")
    original = read_recording(mocha / "fsew0_001_mochalayout_LE.ema")
    assert binary.coils == ascii_.coils == original.coils
    np.testing.assert_array_equal(original.positions, binary.positions)
    np.testing.assert_allclose(ascii_.positions, binary.positions, atol=1e-4)
    assert binary.dimensions == 2 and binary.sample_rate == 500


@pytest.mark.parametrize(
    "relpath",
    ["ag501/0021.pos", "mocha/fsew0_001_reconstructed_binary.ema", "ematoblender/Example3.tsv",
     "artk/ag501.pos"],
)
def test_real_files_survive_bvh_round_trip(shared_data, tmp_path, relpath):
    rec = read_recording(shared_data / relpath)
    keep = [c for c, ok in zip(rec.coils, rec.valid.any(axis=0), strict=True) if ok]
    rec = rec.select(keep)
    out = tmp_path / "x.bvh"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        write_bvh(rec, out)
    held = [w for w in caught if "held" in str(w.message)]
    assert bool(held) == (not rec.valid.all())  # gaps are reported, clean data is not
    back = read_bvh(out)
    v = rec.valid
    np.testing.assert_allclose(back.positions[v], rec.positions[v], atol=1e-3)
    if rec.orientations is not None:
        cos = np.clip(np.sum(back.orientations[v] * rec.orientations[v], axis=-1), -1, 1)
        assert np.degrees(np.arccos(np.abs(cos))).max() < 0.01

