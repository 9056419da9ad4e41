"""The fixed-layout fast path of BVH motion parsing: bit for bit what np.loadtxt gives, or None (never a wrong value)."""

from __future__ import annotations

import io
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ema_rig.ema_bvh import EmaFormatError, Recording
from ema_rig.ema_bvh._fixed_rows import fixed_rows
from ema_rig.ema_bvh.bvh import read_bvh, write_bvh


def _loadtxt(body: bytes) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return np.loadtxt(io.BytesIO(body), dtype=np.float64, comments=None, ndmin=2)


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and np.array_equal(a.view(np.int64), b.view(np.int64))


def _motion_body(path) -> tuple[bytes, int, int]:
    """What read_bvh hands to the motion parser: the bytes after the Frame Time value, frames, columns."""
    data = path.read_bytes()
    at = data.index(b"Frame Time:") + len(b"Frame Time:")
    value = data[at:].split()[0]
    end = data.index(value, at) + len(value)
    frames = int(data[data.index(b"Frames:") + 7:].split()[0])
    return data[end:], frames, len(_loadtxt(data[end:])[0])


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 30), st.integers(1, 4), st.integers(0, 2**31), st.sampled_from([1e-3, 1.0, 50.0, 3e4, 1e6]))
def test_write_bvh_output_takes_the_fast_path_bit_for_bit(tmp_path_factory, n_frames, n_coils, seed, spread):
    rng = np.random.default_rng(seed)
    pos = rng.normal(scale=spread, size=(n_frames, n_coils, 3))
    pos[rng.random(pos.shape) < 0.2] = 0.0  # zeros, whole zero columns, and -0.000 after rounding
    pos[rng.random(pos.shape) < 0.1] *= 1e-6
    ori = rng.normal(size=(n_frames, n_coils, 3))
    ori /= np.linalg.norm(ori, axis=-1, keepdims=True)
    rec = Recording(coils=tuple(f"c{i}" for i in range(n_coils)), times=np.arange(n_frames) / 100.0,
                    positions=pos, orientations=ori, valid=np.ones((n_frames, n_coils), bool), sample_rate=100.0)
    path = tmp_path_factory.mktemp("fixed") / "r.bvh"
    write_bvh(rec, path)
    body, frames, cols = _motion_body(path)
    got = fixed_rows(body, frames, cols)
    assert got is not None
    assert _same_bits(got, _loadtxt(body))


@pytest.mark.parametrize("body", [
    b"\n  1.50 -2.25\n -0.00 10.00\n-12.75  0.00\n",
    b"  \t\n 8.03\t 35.01\t-3\n-7.81\t 35.10\t12\n",  # tabs, a value without decimals
    b"\n123456789012.345 -0.5\n000000000001.000 -9.5\n\n\n",  # 15 digits, leading zeros, blank lines after
    b"\n1.\n2.\n",  # a point without decimals
])
def test_hand_written_fixed_layouts_match_loadtxt(body):
    ref = _loadtxt(body)
    got = fixed_rows(body, *ref.shape)
    assert got is not None and _same_bits(got, ref)


@pytest.mark.parametrize("body", [
    b"\n1.5 2.5\n1.25 2.5\n",  # ragged rows
    b"\n1.5e1 2.5\n1.5e2 2.5\n",  # exponent
    b"\n+1.5 2.5\n+1.5 2.5\n",  # explicit plus
    b"\nnan 2.5\n1.5 2.5\n",
    b"\n  15 2.5\n 1-5 2.5\n",  # sign inside the digits
    b"\n -5 2.5\n- 5 2.5\n",  # sign before a blank
    b"\n -5 2.5\n--5 2.5\n",  # two signs
    b"\n 15 2.5\n5 5 2.5\n",  # a blank inside the digits
    b"\n1.5 2.5\r\n1.5 2.5\r\n",  # CRLF
    b"\n1.5 2.5\n1.5 2.5",  # no final line end
    b"\n1.5 2.5\n1.5 2.5\n1.5 2.5\n",  # a row more than declared
    b"\n1.5 2.5\n\n1.5 2.5\n",  # a blank line between rows
    b"\n1234567890123456 2.5\n1234567890123456 2.5\n",  # 16 digits
    b"\n1.5.2 2.5\n1.5.2 2.5\n",
    b"x\n1.5 2.5\n1.5 2.5\n",  # something after the frame time
    b"\n1.5 2.5\n1.5 2\xff5\n",
])
def test_anything_else_is_left_to_the_general_parser(body):
    assert fixed_rows(body, 2, 2) is None


def test_wrong_column_count_is_left_to_the_general_parser():
    assert fixed_rows(b"\n1.5 2.5\n1.5 2.5\n", 2, 3) is None


def test_a_malformed_row_in_a_fixed_layout_file_still_names_its_line(tmp_path):
    rec = Recording(coils=("a",), times=np.arange(4) / 100.0, positions=np.arange(12.0).reshape(4, 1, 3) - 5,
                    orientations=None, valid=np.ones((4, 1), bool), sample_rate=100.0)
    path = tmp_path / "r.bvh"
    write_bvh(rec, path)
    lines = path.read_bytes().split(b"\n")
    row = len(lines) - 3  # the second to last motion row
    lines[row] = lines[row].replace(b".", b"x", 1)
    path.write_bytes(b"\n".join(lines))
    with pytest.raises(EmaFormatError, match=rf"line {row + 1}\b.*not a number") as exc:
        read_bvh(path)
    assert len(str(exc.value).splitlines()) == 1


@pytest.mark.parametrize("scan", [None, 1000, 4097])
def test_a_long_file_laid_out_block_by_block_takes_the_fast_path_bit_for_bit(tmp_path, monkeypatch, scan):
    """write_bvh lays out each block of rows on its own; a file longer than one block has runs of other row
    lengths, each run parsed on its own (it used to fall back to the general parser, several times slower).
    ``scan``: line ends searched in blocks of so many bytes (block edges inside rows and runs)."""
    import ema_rig.ema_bvh._fixed_rows as fixed
    from ema_rig.ema_bvh.bvh_write import _CHUNK_ROWS

    if scan:
        monkeypatch.setattr(fixed, "_SCAN_BYTES", scan)

    n = _CHUNK_ROWS + 300
    pos = np.zeros((n, 1, 3))
    pos[:, 0, 0] = np.linspace(-5.0, 5.0, n)
    pos[_CHUNK_ROWS:, 0, 1] = -123.456  # wider values in the second block only
    rec = Recording(coils=("a",), times=np.arange(n) / 100.0, positions=pos, orientations=None,
                    valid=np.ones((n, 1), bool), sample_rate=100.0)
    path = tmp_path / "long.bvh"
    write_bvh(rec, path)
    body, frames, cols = _motion_body(path)
    lengths = {len(line) for line in body.split(b"\n")[1:-1]}
    assert len(lengths) == 2  # a real test: two runs of different row lengths
    got = fixed_rows(body, frames, cols)
    assert got is not None and _same_bits(got, _loadtxt(body))


_TWO_RUNS = b"\n" + b"1.5 2.5\n" * 300 + b"11.5 2.5\n" * 300


def test_two_runs_of_rows_take_the_fast_path():
    got = fixed_rows(_TWO_RUNS, 600, 2)
    assert got is not None and _same_bits(got, _loadtxt(_TWO_RUNS))


@pytest.mark.parametrize("body", [
    _TWO_RUNS.replace(b"\n11.5", b"\n\n11.5", 1),  # a blank line where the runs meet
    _TWO_RUNS[:-9] + b"11.5 2x5\n",  # a bad byte in the second run
    _TWO_RUNS + b"3\n",  # something after the rows
])
def test_runs_of_rows_still_refuse_anything_else(body):
    assert fixed_rows(body, 600, 2) is None


def test_runs_whose_lengths_add_up_to_one_row_length_each_are_still_runs():
    """Rows of 9, 10 and 8 bytes, as many of the longer as of the shorter: together as long as if every row had
    the first row's length, which the single-run check tries first."""
    body = b"\n" + b" 1.5 2.50\n" * 300 + b" 11.5 2.50\n" * 300 + b"1.5 2.50\n" * 300
    ref = _loadtxt(body)
    got = fixed_rows(body, *ref.shape)
    assert got is not None and _same_bits(got, ref)
