"""The committed fixtures: every format holds the same synthetic speaker, and the script reproduces them."""

from __future__ import annotations

import numpy as np
import pytest

from ema_rig.ema_bvh import read_recording, sniff_format

CASES = {
    "synthetic_le.ema": ("est", None),
    "synthetic_be.ema": ("est", None),
    "synthetic_ascii.ema": ("est", None),
    "synthetic_ag500.pos": ("ag500-pos", "carstens"),
    "synthetic_ag501.pos": ("ag50x-pos", "carstens"),
    "synthetic_ndi.tsv": ("ndi-tsv", "ndi"),
    "synthetic.bvh": ("bvh", None),
    "synthetic_single_root.bvh": ("bvh", None),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_fixture_holds_the_synthetic_speaker(name, fixtures_dir, maker):
    fmt, naming = CASES[name]
    path = fixtures_dir / name
    assert sniff_format(path) == fmt
    rec = read_recording(path)
    if naming == "carstens":
        ref = maker.fixture_recording(rec.sample_rate).select(maker.CARSTENS_COILS)
        rec = rec.select([f"Ch{i + 1}" for i in range(len(maker.CARSTENS_COILS))])
    elif naming == "ndi":
        ref = maker.fixture_recording().select(["T1", "T2", "T3", "jaw", "ref"])
    else:
        ref = maker.fixture_recording()
        assert rec.coils == ref.coils
    assert rec.n_frames == ref.n_frames
    assert rec.sample_rate == pytest.approx(ref.sample_rate)
    np.testing.assert_allclose(rec.positions, ref.positions, atol=2e-3)
    if rec.orientations is not None:
        cos = np.clip(np.sum(rec.orientations * ref.orientations, axis=-1), -1, 1)
        assert np.degrees(np.arccos(cos)).max() < 0.05


def test_script_reproduces_committed_fixtures(tmp_path, fixtures_dir, maker):
    for path in maker.main(tmp_path):
        assert path.read_bytes() == (fixtures_dir / path.name).read_bytes(), path.name
