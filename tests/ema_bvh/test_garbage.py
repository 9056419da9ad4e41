"""Garbage in, one error type out: mutated files never leak numpy/struct tracebacks.

A bounded, seeded mutation fuzz over a seed file of every format (the fixtures,
plus a Carstens text table and AG500/AG50x amplitude files made in
``fuzz_corpus``): truncations, bit flips, random blocks, splices, nasty tokens
and header numbers, read through ``read_recording`` under the file's own name.
The only exception allowed is EmaFormatError naming the file and a line or
byte offset, and reading
must not allocate far beyond the file size.  (Speed is measured in
``benchmarks/bench_fuzz.py``, which runs >= 10,000 mutants per format.)
"""

from __future__ import annotations

import importlib.util
import tracemalloc
import warnings
from itertools import islice
from pathlib import Path

import numpy as np
import pytest

from ema_rig.ema_bvh import EmaFormatError, read_recording

MUTANTS_PER_SEED = 60


def _corpus():
    """tests/ema_bvh/fuzz_corpus.py (tests are imported with --import-mode=importlib, so not on sys.path)."""
    spec = importlib.util.spec_from_file_location("fuzz_corpus", Path(__file__).with_name("fuzz_corpus.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


corpus = _corpus()
SEEDS = corpus.seeds(Path(__file__).resolve().parents[2] / "fixtures")


@pytest.mark.parametrize("fmt", sorted(SEEDS))
def test_mutated_files_raise_only_ema_format_error(fmt, tmp_path):
    errors = 0
    for name, data in SEEDS[fmt]:
        rng = np.random.default_rng(sum(name.encode()))
        path = tmp_path / name
        for label, blob in islice(corpus.mutants(data, rng), MUTANTS_PER_SEED):
            path.write_bytes(blob)
            tracemalloc.start()
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    read_recording(path)
            except EmaFormatError as exc:
                errors += 1
                assert name in str(exc), f"{label}: error does not name the file: {exc}"
                assert exc.line is not None or exc.offset is not None, f"{label}: error names no place: {exc}"
            except Exception as exc:
                pytest.fail(f"{name}, {label}: {type(exc).__name__} escaped: {exc}")
            finally:
                _, peak = tracemalloc.get_traced_memory()
                tracemalloc.stop()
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
