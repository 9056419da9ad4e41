"""Carstens AG500/AG50x readers and writer: real AG501 sweep, ArTK vectors, synthetic and broken files."""

from __future__ import annotations

import numpy as np
import pytest

from ema_rig.ema_bvh.axes import CARSTENS_TO_CANONICAL, phi_theta_to_axis, to_canonical
from ema_rig.ema_bvh.carstens import read_amplitudes, read_pos
from ema_rig.ema_bvh.carstens_text import read_carstens_text
from ema_rig.ema_bvh.carstens_write import write_pos
from ema_rig.ema_bvh.errors import EmaFormatError
from ema_rig.ema_bvh.recording import Recording


def _raw_positions(rec: Recording) -> np.ndarray:
    """Positions back in Carstens axes, to compare with file values."""
    return to_canonical(rec.positions, CARSTENS_TO_CANONICAL.T)


def _headered(n_channels: int, rate: str, extra_lines: str = "", size: int | None = None,
              version: str = "V003") -> bytes:
    text = f"NumberOfChannels={n_channels}\nSamplingFrequencyHz={rate}\n{extra_lines}".encode()
    size = size if size is not None else 24 + len(text) + 10
    head = f"AG50xDATA_{version}\n{size:08d}\n".encode() + text
    return head + b"\0" * (size - len(head))


# ---------------------------------------------------------------- real AG501 sweep
@pytest.fixture(scope="module")
def sweep(shared_data):
    return read_pos(shared_data / "ag501" / "0021.pos")


def test_ag501_sweep_shape_and_header(sweep):
    assert sweep.n_frames == 5021
    assert sweep.sample_rate == 250.0
    assert sweep.coils == tuple(f"Ch{i}" for i in range(1, 17))
    assert sweep.meta["inactive_channels"] == [f"Ch{i}" for i in range(9, 17)]
    assert not sweep.valid[:, 8:].any() and sweep.valid[:, :8].all()
    assert sweep.meta["version"] == "AG50xDATA_V003" and sweep.meta["header_size"] == 402
    assert sweep.meta["header"]["normpos.FIR_kaiserd_P_40_50_60_250"] == "3,4,5,6,7,8"
    assert sweep.source == "carstens-ag50x-pos" and sweep.meta["units"] == "mm"
    assert np.allclose(np.diff(sweep.times), 1 / 250)


def test_ag501_first_frame_mapped_to_canonical(sweep):
    # Carstens x=23.905 (front), y=38.923 (left), z=3.870 → canonical (left, back, up)
    assert np.allclose(sweep.positions[0, 0], [38.923, -23.905, 3.870], atol=5e-4)
    assert sweep.extra["phi"][0, 0] == pytest.approx(-80.57, abs=5e-3)
    assert sweep.extra["theta"][0, 0] == pytest.approx(78.29, abs=5e-3)
    assert sweep.extra["rms"][0, 0] == pytest.approx(4.856, abs=5e-4)
    expected = CARSTENS_TO_CANONICAL @ phi_theta_to_axis(-80.56973, 78.29404)
    assert np.allclose(sweep.orientations[0, 0], expected, atol=1e-5)
    assert np.allclose(np.linalg.norm(sweep.orientations[:, :8], axis=-1), 1.0)


def test_ag501_anatomy_in_canonical_axes(sweep):
    mean = {c: np.mean(sweep.position(c), axis=0) for c in sweep.coils[:8]}
    hl, hr, tb, td, tt, ul, ll = (mean[f"Ch{i}"] for i in range(1, 8))
    assert tt[1] < td[1] < tb[1]  # tongue tip in front (smaller y = further forward)
    assert ul[2] > ll[2]  # upper lip above lower lip
    assert hl[0] > hr[0]  # head-left at the subject's left (+x)
    assert ul[1] < td[1]  # lips in front of the tongue


def test_ag501_text_equals_pos(shared_data, sweep):
    txt = read_carstens_text(shared_data / "ag501" / "0021.txt", like_pos=shared_data / "ag501" / "0021.pos")
    assert txt.n_frames == sweep.n_frames and txt.sample_rate == 250.0
    assert txt.meta["inactive_channels"] == sweep.meta["inactive_channels"]
    assert np.nanmax(np.abs(txt.positions - sweep.positions)) <= 0.005 + 1e-6
    for key in ("phi", "theta", "rms"):
        assert np.max(np.abs(txt.extra[key] - sweep.extra[key])) <= 0.005 + 1e-6
    assert read_carstens_text(shared_data / "ag501" / "0021.txt").sample_rate == 250.0


def test_ag501_options(shared_data):
    path = shared_data / "ag501" / "0021.pos"
    names = ["HL", "HR", "TB", "TD", "TT", "UL", "LL"]
    rec = read_pos(path, channel_names=names, drop_inactive=True, rms_max=5.0)
    assert rec.coils == (*names, "Ch8")
    assert rec.meta["sockets"] == list(range(1, 9))
    rms = rec.extra["rms"]
    assert np.array_equal(rec.valid, rms <= 5.0)
    assert 0 < (~rec.valid).sum() < rec.valid.size
    assert read_pos(path, channel_names={5: "TT"}).coils[4] == "TT"


def test_ag501_rewrite_keeps_values(shared_data, sweep, tmp_path):
    out = tmp_path / "copy.pos"
    write_pos(sweep, out, version="ag50x")
    again = read_pos(out)
    assert again.meta["header"]["recorded"] == sweep.meta["header"]["recorded"]
    assert again.meta["inactive_channels"] == sweep.meta["inactive_channels"]
    assert np.nanmax(np.abs(again.positions - sweep.positions)) < 1e-4
    assert np.nanmax(np.abs(again.orientations - sweep.orientations)) < 1e-5
    assert np.array_equal(again.extra["rms"], sweep.extra["rms"])


# ---------------------------------------------------------------- ArTK vectors
def test_artk_ag500_counting_values(shared_data):
    rec = read_pos(shared_data / "artk" / "ag500.pos")
    expected = np.arange(1, 841, dtype=float).reshape(10, 12, 7)
    assert rec.n_frames == 10 and rec.n_coils == 12 and rec.sample_rate == 200.0
    assert rec.source == "carstens-ag500-pos" and rec.meta["version"] == "AG500"
    assert np.allclose(_raw_positions(rec), expected[..., :3])
    for k, key in enumerate(("phi", "theta", "rms", "extra"), start=3):
        assert np.array_equal(rec.extra[key], expected[..., k])
    txt = read_carstens_text(shared_data / "artk" / "ag500.txt")
    assert txt.sample_rate == 200.0
    assert np.allclose(txt.positions, rec.positions, atol=0.005)
    assert np.allclose(txt.orientations, rec.orientations, atol=1e-4)


def test_artk_ag501_v002(shared_data):
    rec = read_pos(shared_data / "artk" / "ag501.pos")
    expected = np.arange(1, 1121, dtype=float).reshape(10, 16, 7)
    assert rec.meta["version"] == "AG50xDATA_V002" and rec.meta["header_size"] == 70
    assert rec.n_coils == 16 and rec.sample_rate == 250.0
    assert np.allclose(_raw_positions(rec), expected[..., :3])
    assert np.array_equal(rec.extra["rms"], expected[..., 5])
    txt = read_carstens_text(shared_data / "artk" / "ag501.txt", like_pos=shared_data / "artk" / "ag501.pos")
    assert np.allclose(txt.positions, rec.positions, atol=0.005)
    assert np.array_equal(txt.extra["extra"], rec.extra["extra"])


# ---------------------------------------------------------------- synthetic round trips
def _random_recording(rng, n_coils: int, rate: float, n_frames: int = 40) -> Recording:
    axes = rng.normal(size=(n_frames, n_coils, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    valid = rng.random((n_frames, n_coils)) > 0.1
    pos = rng.uniform(-150, 150, size=(n_frames, n_coils, 3))
    return Recording(
        coils=tuple(f"Ch{i + 1}" for i in range(n_coils)), times=np.arange(n_frames) / rate,
        positions=pos, orientations=axes, valid=valid, sample_rate=rate, source="synthetic",
        meta={"extra": {"rms": rng.uniform(0, 30, size=(n_frames, n_coils))}},
    )


@pytest.mark.parametrize(("version", "n_coils", "rate"), [("ag500", 5, 200.0), ("ag500", 12, 200.0),
                                                         ("ag50x", 16, 250.0), ("ag50x", 3, 1250.5)])
def test_write_read_round_trip(tmp_path, version, n_coils, rate):
    rng = np.random.default_rng(n_coils)
    rec = _random_recording(rng, n_coils, rate)
    path = tmp_path / "x.pos"
    write_pos(rec, path, version=version)
    back = read_pos(path)
    assert back.sample_rate == rate
    assert back.n_coils == (12 if version == "ag500" else n_coils)
    assert back.meta["inactive_channels"] == [f"Ch{i}" for i in range(n_coils + 1, back.n_coils + 1)]
    c = slice(0, n_coils)
    assert np.array_equal(back.valid[:, c], rec.valid)
    v = rec.valid
    assert np.max(np.abs(back.positions[:, c][v] - rec.positions[v])) <= 1e-3
    dots = np.sum(back.orientations[:, c][v] * rec.orientations[v], axis=-1)
    assert np.degrees(np.arccos(np.clip(dots, -1, 1))).max() <= 0.01
    assert np.allclose(back.extra["rms"][:, c][v], rec.extra["rms"][v], atol=1e-4)
    assert np.isnan(back.extra["rms"][:, c][~v]).all()
    if version == "ag50x":
        size = int(path.read_bytes().split(b"\n")[1])
        assert size % 512 == 0 and path.stat().st_size == size + rec.n_frames * n_coils * 28


def test_write_raw_array_and_argument_checks(tmp_path):
    raw = np.arange(2 * 12 * 7, dtype=float).reshape(2, 12, 7)
    write_pos(raw, tmp_path / "raw.pos")
    assert (tmp_path / "raw.pos").read_bytes() == raw.astype("<f4").tobytes()
    rec = _random_recording(np.random.default_rng(0), 13, 200.0)
    with pytest.raises(ValueError, match="12 channels"):
        write_pos(rec, tmp_path / "a.pos")
    with pytest.raises(ValueError, match="200 Hz"):
        write_pos(_random_recording(np.random.default_rng(0), 2, 250.0), tmp_path / "a.pos")
    assert not (tmp_path / "a.pos").exists()


def test_read_amplitudes_ag500(tmp_path):
    values = np.arange(3 * 72, dtype=np.float32)
    path = tmp_path / "a.amp"
    path.write_bytes(values.astype("<f4").tobytes())
    amp = read_amplitudes(path)
    assert amp.amps.shape == (3, 12, 6) and amp.n_transmitters == 6 and amp.sample_rate == 200.0
    assert amp.calibration is None
    assert amp.amps[2, 4, 5] == 2 * 72 + 4 * 6 + 5
    path.write_bytes(values.astype("<f4").tobytes()[:-4])
    with pytest.raises(EmaFormatError, match="288-byte") as err:
        read_amplitudes(path)
    assert err.value.offset == 2 * 288


def test_read_amplitudes_ag50x(tmp_path):
    calf = "".join(f"Calf_Channel_{c}=[ " + " ".join(f"{c + t / 10:.1f}" for t in range(9)) + " ]\n"
                   for c in range(2))
    head = _headered(2, "1250", calf)
    body = np.arange(4 * 2 * 9, dtype="<f4")
    path = tmp_path / "b.amp"
    path.write_bytes(head + body.tobytes())
    amp = read_amplitudes(path)
    assert amp.amps.shape == (4, 2, 9) and amp.n_transmitters == 9 and amp.sample_rate == 1250.0
    assert amp.amps[3, 1, 8] == 3 * 18 + 9 + 8
    assert np.allclose(amp.calibration[1], 1 + np.arange(9) / 10)
    with pytest.raises(EmaFormatError, match="amplitude"):
        read_pos(path)
    path.write_bytes(_headered(2, "1250", "Calf_Channel_0=[ 1 2 ]\n") + body.tobytes())
    with pytest.raises(EmaFormatError, match=r"expected .Calf_Channel_0=\[ v1 … v9 \]") as err:
        read_amplitudes(path)
    assert err.value.line == 5


# ---------------------------------------------------------------- broken input
@pytest.mark.parametrize(("head", "line", "match"), [
    (b"AG50xDATA_V007\n00000040\nNumberOfChannels=1\nSamplingFrequencyHz=1\n", 1, "version"),
    (b"AG50xDATA_V003\n0000x040\nNumberOfChannels=1\nSamplingFrequencyHz=1\n", 2, "digits"),
    (b"AG50xDATA_V003\n00009999\nNumberOfChannels=1\nSamplingFrequencyHz=1\n", 2, "beyond"),
    (b"AG50xDATA_V003\n00000064\nNumberOfChannels=-3\nSamplingFrequencyHz=250\n", 3, "positive integer"),
    (b"AG50xDATA_V003\n00000064\nNumberOfChannels=1.5\nSamplingFrequencyHz=250\n", 3, "positive integer"),
    (b"AG50xDATA_V003\n00000064\nNumberOfChannels=16\nSamplingRate=250\n\0\0\0\0\0\0\0\0\0\0\0\0\0\0", 3,
     "SamplingFrequencyHz"),
    (b"AG50xDATA_V003\n00000064\nNumberOfChannels=16\nSamplingFrequencyHz=abc\n", 4, "Hz"),
])
def test_bad_headers(tmp_path, head, line, match):
    path = tmp_path / "bad.pos"
    path.write_bytes(head.ljust(64, b"\0") + b"\0" * 28)
    with pytest.raises(EmaFormatError, match=match) as err:
        read_pos(path)
    assert err.value.line == line and str(path) in str(err.value)


def test_partial_frame_offset(tmp_path):
    path = tmp_path / "p.pos"
    path.write_bytes(_headered(2, "250", size=64) + b"\0" * (3 * 56 + 10))
    with pytest.raises(EmaFormatError, match="partial frame") as err:
        read_pos(path)
    assert err.value.offset == 64 + 3 * 56
    path.write_bytes(b"\0" * (336 + 5))
    with pytest.raises(EmaFormatError) as err:
        read_pos(path)
    assert err.value.offset == 336


def test_text_errors(tmp_path):
    path = tmp_path / "t.txt"
    path.write_text("1\t2\t3\t4\t5\t6\t7\n1\t2\t3\n")
    with pytest.raises(EmaFormatError, match="expected 7") as err:
        read_carstens_text(path)
    assert err.value.line == 2
    path.write_text("1\t2\t3\t4\t5\t6\t7\n1\t2\t3\tfoo\t5\t6\t7\n")
    with pytest.raises(EmaFormatError, match="column 4") as err:
        read_carstens_text(path)
    assert err.value.line == 2
    path.write_text("1\t2\t3\t4\t5\t6\n")
    with pytest.raises(EmaFormatError, match="multiple of 7"):
        read_carstens_text(path)


def _reads_or_format_error(path, reader) -> None:
    try:
        reader(path)
    except EmaFormatError:
        pass


def test_garbage_only_raises_format_error(shared_data, tmp_path):
    rng = np.random.default_rng(7)
    original = (shared_data / "artk" / "ag501.pos").read_bytes()
    sweep_head = (shared_data / "ag501" / "0021.pos").read_bytes()[:402 + 448 * 3]
    path = tmp_path / "g.pos"
    for trial in range(300):
        source = original if trial % 2 else sweep_head
        data = bytearray(source)
        kind = trial % 3
        if kind == 0:
            data = data[: rng.integers(0, len(data))]
        elif kind == 1:
            for _ in range(rng.integers(1, 6)):
                pos = rng.integers(0, min(len(data), 420))
                data[pos] ^= 1 << int(rng.integers(0, 8))
        else:
            data = bytearray(rng.bytes(int(rng.integers(0, 3000))))
            if trial % 2:
                data[:11] = b"AG50xDATA_V"
        path.write_bytes(bytes(data))
        for reader in (read_pos, read_amplitudes, read_carstens_text):
            _reads_or_format_error(path, reader)


# ------------------------------------------------- field-by-field mapping (issue 16)
def _bits(a):
    return np.ascontiguousarray(a).view(np.uint64)


@pytest.mark.parametrize("matrix", [CARSTENS_TO_CANONICAL, np.eye(3), -np.eye(3)[[2, 0, 1]],
                                    np.array([[0.6, 0.8, 0.0], [-0.8, 0.6, 0.0], [0.0, 0.0, 1.0]])])
@pytest.mark.filterwarnings("ignore:invalid value")
def test_to_canonical_components_is_einsum_bit_for_bit(matrix):
    from ema_rig.ema_bvh.axes import to_canonical, to_canonical_components

    rng = np.random.default_rng(5)
    v = rng.normal(0, 50, (400, 7, 3))
    special = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 1e308, -1e308, 5e-324])
    mask = rng.random(v.shape) < 0.2
    v[mask] = rng.choice(special, int(mask.sum()))
    out, finite = to_canonical_components((v[..., 0].copy(), v[..., 1].copy(), v[..., 2].copy()), matrix)
    assert np.array_equal(_bits(out), _bits(to_canonical(v, matrix)))
    assert np.array_equal(finite, np.isfinite(v).all(axis=-1))
    # not only the same as to_canonical (which a matrix that is no signed permutation goes through): the map
    with np.errstate(over="ignore", invalid="ignore"):
        np.testing.assert_allclose(out[finite], (v @ matrix.T)[finite], rtol=1e-12, atol=1e-300)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_inactive_channels_is_all_zero_over_frames_and_fields(monkeypatch, dtype):
    import ema_rig.ema_bvh.carstens_fields as fields

    monkeypatch.setattr(fields, "_HEAD_FRAMES", 3)
    raw = np.zeros((30, 8, 7), dtype)
    raw[:, 0] = 1.0
    raw[20, 1, 4] = -2.0  # zero in the first frames, a value late
    raw[29, 2, 6] = np.nan  # NaN is not zero
    raw[5, 3, 0] = -0.0  # -0 is
    raw[2, 4, 2] = 7.0
    raw[9, 6, 1] = np.finfo(dtype).tiny / 4  # a subnormal is not zero either
    expected = np.all(raw == 0.0, axis=(0, 2)).tolist()
    assert expected == [False, False, False, True, False, True, False, True]
    assert fields.inactive_channels(raw).tolist() == expected
    assert fields.inactive_channels(raw[:, ::-1]).tolist() == expected[::-1]  # strided channels
    assert fields.inactive_channels(raw[:0]).tolist() == [False] * 8
