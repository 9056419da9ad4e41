"""Garbage in, one error type out: mutated files never leak numpy/struct tracebacks.

Every reader is fed truncated, bit-flipped and random versions of the fixtures
through ``read_recording``; the only exception allowed is EmaFormatError, it
must come quickly, and reading must not allocate far beyond the file size.
"""

from __future__ import annotations

import time
import tracemalloc
import warnings

import numpy as np
import pytest

from ema_rig.ema_bvh import EmaFormatError, read_recording

NAMES = [
    "synthetic_le.ema",
    "synthetic_be.ema",
    "synthetic_ascii.ema",
    "synthetic_ag500.pos",
    "synthetic_ag501.pos",
    "synthetic_ndi.tsv",
    "synthetic.bvh",
    "synthetic_single_root.bvh",
]


def _mutations(data: bytes, rng: np.random.Generator):
    n = len(data)
    for cut in sorted({0, 1, 7, 8, 9, 20, 64, n // 3, n // 2, n - 5, n - 1}):
        if 0 <= cut < n:
            yield f"truncated at {cut}", data[:cut]
    yield "trailing bytes", data + b"\x00\x01\x02\x03garbage"
    for k in range(25):
        buf = bytearray(data)
        for pos in rng.integers(0, n, size=1 + k % 4):
            buf[pos] ^= 1 << int(rng.integers(0, 8))
        yield f"bit flip {k}", bytes(buf)
    for k in range(5):
        buf = bytearray(data)
        start = int(rng.integers(0, max(1, n - 64)))
        buf[start : start + 64] = rng.integers(0, 256, size=min(64, n - start), dtype=np.uint8).tobytes()
        yield f"random block {k}", bytes(buf)
    yield "random bytes", rng.integers(0, 256, size=n, dtype=np.uint8).tobytes()
    yield "random text", bytes(rng.choice(list(b"0123456789 .-\t\neE"), size=n))


@pytest.mark.parametrize("name", NAMES)
def test_mutated_files_raise_only_ema_format_error(name, fixtures_dir, tmp_path):
    data = (fixtures_dir / name).read_bytes()
    rng = np.random.default_rng(abs(hash(name)) % 2**32)
    path = tmp_path / name
    errors = 0
    for label, blob in _mutations(data, rng):
        path.write_bytes(blob)
        tracemalloc.start()
        start = time.perf_counter()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                read_recording(path)
        except EmaFormatError as exc:
            errors += 1
            assert name in str(exc), f"{label}: error does not name the file: {exc}"
        except Exception as exc:
            pytest.fail(f"{name}, {label}: {type(exc).__name__} escaped: {exc}")
        finally:
            _, peak = tracemalloc.get_traced_memory()
            tracemalloc.stop()
        elapsed = time.perf_counter() - start
        assert elapsed < 5.0, f"{label}: took {elapsed:.1f} s"
        assert peak < 64 * len(blob) + 16 * 2**20, f"{label}: peak {peak} bytes for a {len(blob)}-byte file"
    assert errors > 0  # the mutations really were bad input


def test_empty_and_missing_files(tmp_path):
    empty = tmp_path / "empty.ema"
    empty.write_bytes(b"")
    with pytest.raises(EmaFormatError, match="empty"):
        read_recording(empty)
    with pytest.raises(EmaFormatError, match="no such file"):
        read_recording(tmp_path / "missing.pos")
    with pytest.raises(EmaFormatError, match="directory"):
        read_recording(tmp_path)
