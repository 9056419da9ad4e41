"""Seed files of every format and seeded mutations of them, for the fuzz test and benchmarks/bench_fuzz.py.

``seeds(fixtures_dir)`` gives ``{format: [(file name, bytes), …]}``: the fixtures
in ``fixtures/`` plus files made here for the formats that have no fixture
(a Carstens text table, AG500 and AG50x amplitude files).  ``mutants(data,
rng)`` yields ``(label, bytes)`` without end; every mutation is cheap and keeps
the result small (at most a few times the seed).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from pathlib import Path

import numpy as np

#: format -> fixture files in fixtures/
FIXTURES = {
    "est-binary": ["synthetic_le.ema", "synthetic_be.ema"],
    "est-ascii": ["synthetic_ascii.ema"],
    "ag500-pos": ["synthetic_ag500.pos"],
    "ag50x-pos": ["synthetic_ag501.pos"],
    "ndi-tsv": ["synthetic_ndi.tsv"],
    "bvh": ["synthetic.bvh", "synthetic_single_root.bvh"],
}

#: tokens that broke readers before (huge integers, denormals, odd numbers, long tokens)
NASTY_TOKENS = [b"18446744073709551616", b"99999999999999999999999", b"1e-308", b"5e-324", b"1e308", b"-1e308",
                b"nan", b"-inf", b"inf", b"-0", b"0", b"-1", b"1_0", b"0x10", b"", b"\x00", b"\xff\xfe",
                b"1" * 400, b"9" * 40, b"{", b"}", b"ROOT", b"JOINT", b"End", b"MOTION", b"CHANNELS", b"6",
                b"Frames:", b"EST_Header_End", b"\t\t\t", b"\n", b"\r\n"]


def _carstens_text(pos: bytes) -> bytes:
    """A Carstens text table (header row, 12 x 7 tab-separated columns) of a headerless AG500 .pos."""
    raw = np.frombuffer(pos, dtype="<f4").reshape(-1, 84)[:10]
    names = [f"Ch{c}_{f}" for c in range(1, 13) for f in ("X", "Y", "Z", "phi", "theta", "RMS", "Extra")]
    lines = ["\t".join(names)] + ["\t".join(f"{v:.2f}" for v in row) for row in raw]
    return ("\n".join(lines) + "\n").encode()


def _ag500_amp() -> bytes:
    """Three frames of AG500 amplitudes of the synthetic speaker (model amplitudes, 10 coils + 2 empty)."""
    from ema_rig.ema_bvh.ag500_model import forward_amplitudes
    from ema_rig.ema_bvh.axes import CARSTENS_TO_CANONICAL, to_canonical
    from ema_rig.ema_bvh.synth import synthetic_recording

    rec = synthetic_recording(duration_s=0.015, sample_rate=200.0, head_motion=False)
    back = CARSTENS_TO_CANONICAL.T
    pos = to_canonical(rec.positions, back)
    pos = pos - np.nanmean(pos, axis=(0, 1))
    amps = np.zeros((rec.n_frames, 12, 6))
    amps[:, :rec.n_coils] = forward_amplitudes(pos, to_canonical(rec.orientations, back))
    return amps.astype("<f4").tobytes()


def _ag50x_amp() -> bytes:
    """A small AG50x amplitude file (V003 header with Calf_Channel lines, 2 channels x 9 transmitters)."""
    text = "NumberOfChannels=2\nSamplingFrequencyHz=1250\n"
    text += "".join(f"Calf_Channel_{i}=[ 1 1 1 1 1 1 1 1 1 ]\n" for i in range(2))
    head = f"AG50xDATA_V003\n{512:08d}\n{text}".encode()
    return head + b"\0" * (512 - len(head)) + np.full((4, 2, 9), 0.5, "<f4").tobytes()


def seeds(fixtures_dir: Path) -> dict[str, list[tuple[str, bytes]]]:
    """``{format: [(file name, bytes), …]}`` for every format the readers know."""
    out = {fmt: [(name, (fixtures_dir / name).read_bytes()) for name in names] for fmt, names in FIXTURES.items()}
    out["carstens-text"] = [("table.txt", _carstens_text(out["ag500-pos"][0][1]))]
    out["ag500-amp"] = [("take.amp", _ag500_amp())]
    out["ag50x-amp"] = [("sweep.amp", _ag50x_amp())]
    return out


def _flip_bits(data: bytes, rng: np.random.Generator) -> bytes:
    buf = bytearray(data)
    for pos in rng.integers(0, len(buf), size=int(rng.integers(1, 5))):
        buf[pos] ^= 1 << int(rng.integers(0, 8))
    return bytes(buf)


def _random_block(data: bytes, rng: np.random.Generator) -> bytes:
    buf = bytearray(data)
    n = int(rng.integers(1, 65))
    start = int(rng.integers(0, max(1, len(buf) - n)))
    buf[start:start + n] = rng.integers(0, 256, size=min(n, len(buf) - start), dtype=np.uint8).tobytes()
    return bytes(buf)


def _splice(data: bytes, rng: np.random.Generator) -> bytes:
    """Delete, duplicate or insert a span of bytes."""
    n = len(data)
    a = int(rng.integers(0, n + 1))
    b = min(n, a + int(rng.integers(1, 129)))
    kind = int(rng.integers(0, 3))
    if kind == 0:
        return data[:a] + data[b:]
    if kind == 1:
        return data[:b] + data[a:b] + data[b:]
    return data[:a] + rng.integers(0, 256, size=b - a, dtype=np.uint8).tobytes() + data[a:]


def _token_swap(data: bytes, rng: np.random.Generator) -> bytes:
    """Replace one whitespace-separated token (text formats and headers) by a nasty one."""
    space = np.isin(np.frombuffer(data, np.uint8), list(b" \t\r\n\f\v"))
    starts = np.flatnonzero(~space & np.concatenate(([True], space[:-1])))
    if not starts.size:
        return data
    a = int(starts[int(rng.integers(0, starts.size))])
    rest = space[a:]
    b = a + (int(np.argmax(rest)) if rest.any() else rest.size)
    return data[:a] + NASTY_TOKENS[int(rng.integers(0, len(NASTY_TOKENS)))] + data[b:]


def _header_edit(data: bytes, rng: np.random.Generator) -> bytes:
    """Replace a number in the first 600 bytes (header counts, sizes, rates) by a nasty token."""
    head = data[:600]
    digits = [i for i in range(len(head)) if 48 <= head[i] <= 57 and (i == 0 or not 48 <= head[i - 1] <= 57)]
    if not digits:
        return _flip_bits(data, rng)
    a = digits[int(rng.integers(0, len(digits)))]
    b = a
    while b < len(data) and 48 <= data[b] <= 57:
        b += 1
    return data[:a] + NASTY_TOKENS[int(rng.integers(0, 12))] + data[b:]


_MUTATORS = (_flip_bits, _flip_bits, _random_block, _splice, _token_swap, _header_edit)


def mutants(data: bytes, rng: np.random.Generator) -> Iterator[tuple[str, bytes]]:
    """Endless seeded mutants of ``data``: a few fixed ones first, then random (stacked) mutations."""
    n = len(data)
    for cut in sorted({0, 1, 7, 8, 9, 20, 64, n // 3, n // 2, n - 5, n - 1}):
        if 0 <= cut < n:
            yield f"truncated at {cut}", data[:cut]
    yield "trailing bytes", data + b"\x00\x01\x02\x03garbage"
    yield "random bytes", rng.integers(0, 256, size=n, dtype=np.uint8).tobytes()
    yield "random text", bytes(rng.choice(list(b"0123456789 .-\t\neE"), size=n))
    for k in itertools.count():
        blob = data
        names = []
        for _ in range(1 + int(rng.integers(0, 3) == 0)):  # a third of them stack two mutations
            mutate = _MUTATORS[int(rng.integers(0, len(_MUTATORS)))]
            blob = mutate(blob, rng) if blob else blob
            names.append(mutate.__name__.strip("_"))
        yield f"mutant {k} ({'+'.join(names)})", blob
