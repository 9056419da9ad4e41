"""NDI Wave TSV reader: the real ematoblender export, synthetic files and broken input."""

from __future__ import annotations

import numpy as np
import pytest

from ema_rig.ema_bvh.axes import quaternion_to_matrix
from ema_rig.ema_bvh.errors import EmaFormatError
from ema_rig.ema_bvh.ndi import read_ndi_tsv

COMPLETE = ["S0", "S8", "S9", "S10", "S13", "S14", "S15"]


def _tsv(rows: list[list[str]], n_sensors: int) -> str:
    head = ["AudioTime[s]", "MeasId", "WavId"]
    for k in range(n_sensors):
        head += [f"Sensor {k + 1} Id", f"Sensor {k + 1} Status", "X[mm]", "Y[mm]", "Z[mm]", "Q0", "Qx", "Qy", "Qz"]
    return "\n".join("\t".join(r) for r in [head, *rows]) + "\n"


def _row(t: float, sensors: list[tuple[int, list[float] | None]]) -> list[str]:
    row = [f"{t:.6f}", "1", f"{t * 22050:.6f}"]
    for sid, values in sensors:
        row += [str(sid), "55"] + ([f"{v:.6f}" for v in values] if values else [""] * 7)
    return row


@pytest.fixture(scope="module")
def example(shared_data):
    return read_ndi_tsv(shared_data / "ematoblender" / "Example3.tsv")


def test_example3_sensors(example):
    assert example.n_frames == 100 and example.sample_rate == 100.0
    assert example.source == "ndi-wave-tsv"
    assert example.coils == ("S0", *(f"S{i}" for i in range(2, 16)))
    complete = [c for c in example.coils if example.valid[:, example.index(c)].all()]
    assert complete == COMPLETE
    others = [example.index(c) for c in example.coils if c not in COMPLETE]
    assert not example.valid[:, others].any()
    assert sorted(example.meta["empty_sensors"], key=lambda s: int(s[1:])) == [
        c for c in example.coils if c not in COMPLETE]
    assert example.meta["dropped_first_line"] is False


def test_example3_values(example):
    ok = example.valid
    assert np.allclose(np.linalg.norm(example.orientations[ok], axis=-1), 1.0)
    assert example.times[0] == pytest.approx(0.0193)
    assert np.allclose(np.mean(example.position("S0"), axis=0), [44.9, 69.3, -170.9], atol=0.1)
    assert example.positions[0, 0] == pytest.approx([45.170494, 68.635109, -169.453570])
    status = example.extra["status"]
    assert status.shape == (100, 15) and set(np.unique(status)) == {55.0, 119.0}
    assert example.meta["meas_id"][0] == 7 and example.meta["meas_id"][-1] == 107
    assert np.allclose(example.meta["wav_id"], example.times * 22050, atol=22050 * 5e-5)
    q = np.stack([example.extra[k][0, 0] for k in ("q0", "qx", "qy", "qz")])
    assert np.allclose(example.orientations[0, 0], quaternion_to_matrix(q)[:, 2])


def test_example3_options(shared_data, example):
    path = shared_data / "ematoblender" / "Example3.tsv"
    dropped = read_ndi_tsv(path, drop_empty=True)
    assert list(dropped.coils) == COMPLETE and dropped.valid.all()
    assert dropped.extra["status"].shape == (100, 7)
    x_axis = read_ndi_tsv(path, coil_axis="x", drop_empty=True)
    dots = np.sum(x_axis.orientations * dropped.orientations, axis=-1)
    assert np.allclose(dots, 0.0, atol=1e-9)  # local x is perpendicular to local z
    swap = np.array([[0.0, 1, 0], [-1, 0, 0], [0, 0, 1]])
    turned = read_ndi_tsv(path, axes=swap, drop_empty=True)
    assert np.allclose(turned.positions, dropped.positions @ swap.T)
    assert np.allclose(turned.orientations, dropped.orientations @ swap.T)
    with pytest.raises(ValueError):
        read_ndi_tsv(path, coil_axis="w")


def test_synthetic_bogus_first_line(tmp_path):
    q = [1.0, 0.0, 0.0, 0.0]
    rows = [_row(5000.0 if i == 0 else 0.01 * i, [(3, [1, 2, 3, *q]), (7, None)]) for i in range(6)]
    path = tmp_path / "w.tsv"
    path.write_text(_tsv(rows, 2))
    rec = read_ndi_tsv(path)
    assert rec.meta["dropped_first_line"] is True
    assert rec.n_frames == 5 and rec.sample_rate == 100.0 and rec.times[0] == pytest.approx(0.01)
    assert rec.coils == ("S3", "S7") and rec.valid[:, 0].all() and not rec.valid[:, 1].any()
    assert np.allclose(rec.orientations[:, 0], [0, 0, 1])
    rows[0] = _row(0.0, [(3, [1, 2, 3, *q]), (7, None)])
    path.write_text(_tsv(rows, 2))
    assert read_ndi_tsv(path).n_frames == 6


@pytest.mark.parametrize(("mutate", "line", "match"), [
    (lambda rows: rows[2].pop(), 4, "columns"),
    (lambda rows: rows[1].__setitem__(5, "1.2.3"), 3, "column 6"),
    (lambda rows: rows[3].__setitem__(0, "0.0"), 5, "does not increase"),
    (lambda rows: rows[2].__setitem__(3, "4"), 4, "Id changes"),
])
def test_bad_rows(tmp_path, mutate, line, match):
    rows = [_row(0.01 * i, [(3, [1, 2, 3, 1, 0, 0, 0])]) for i in range(5)]
    mutate(rows)
    path = tmp_path / "bad.tsv"
    path.write_text(_tsv(rows, 1))
    with pytest.raises(EmaFormatError, match=match) as err:
        read_ndi_tsv(path)
    assert err.value.line == line and str(path) in str(err.value)


@pytest.mark.parametrize("header", [
    "Time\tMeasId\tWavId\tSensor 1 Id\tSensor 1 Status\tX[mm]\tY[mm]\tZ[mm]\tQ0\tQx\tQy\tQz",
    "AudioTime[s]\tMeasId\tWavId\tSensor 1 Id\tSensor 1 Status\tX[mm]\tY[mm]\tZ[mm]\tQ0\tQx\tQy",
    "AudioTime[s]\tMeasId\tWavId\tSensor 1 Id\tSensor 1 Status\tX[mm]\tZ[mm]\tY[mm]\tQ0\tQx\tQy\tQz",
])
def test_bad_header(tmp_path, header):
    path = tmp_path / "h.tsv"
    path.write_text(header + "\n")
    with pytest.raises(EmaFormatError) as err:
        read_ndi_tsv(path)
    assert err.value.line == 1


def test_garbage_only_raises_format_error(shared_data, tmp_path):
    original = (shared_data / "ematoblender" / "Example3.tsv").read_bytes()[:12000]
    rng = np.random.default_rng(3)
    path = tmp_path / "g.tsv"
    for trial in range(150):
        data = bytearray(original)
        if trial % 3 == 0:
            data = data[: rng.integers(0, len(data))]
        elif trial % 3 == 1:
            for _ in range(rng.integers(1, 6)):
                data[rng.integers(0, len(data))] ^= 1 << int(rng.integers(0, 8))
        else:
            data = bytearray(rng.bytes(int(rng.integers(0, 2000))))
        path.write_bytes(bytes(data))
        try:
            read_ndi_tsv(path)
        except EmaFormatError:
            pass


def test_fast_line_numbers_and_empty_fields_match_the_regular_expressions():
    """The plain-replacement path of _data_lines gives what the regular expressions give (issue 16)."""
    import random

    from ema_rig.ema_bvh import ndi

    rnd = random.Random(3)
    alphabet = ["1", "\t", "\r", "\n", " ", "-", ".", "\x1c", "é", "\t\t"]
    fast = 0
    for _ in range(20000):
        body = "".join(rnd.choice(alphabet) for _ in range(rnd.randint(0, 14)))
        raw = ("HEAD\n" + body).encode("utf-8")
        lines, filled = ndi._data_lines(body, raw, len(raw) - len(body))
        assert list(lines) == [n for n, ln in enumerate(body.split("\n"), start=2) if ln.strip()], repr(body)
        assert filled == ndi._EMPTY_FIELD.sub("nan", ndi._BLANK_LINE.sub("", body)), repr(body)
        fast += isinstance(lines, range)
    assert fast > 1000  # the fast path was taken often
