"""Long mutation fuzz of every reader, plus issue 13's crafted worst cases.

    python benchmarks/bench_fuzz.py [--mutants 10000] [--formats bvh,est-ascii] [--no-crafted]

Fuzz: per format (seed files from ``tests/ema_bvh/fuzz_corpus.py``: the fixtures plus a
Carstens text table and AG500/AG50x amplitude files) ``--mutants`` seeded
mutants, each written under its seed's file name and read with
``read_recording``, once timed and once under tracemalloc (peak bytes of that
reading).  Prints per format: mutants/s, readings that gave a Recording or an
EmaFormatError, untyped errors (anything else), max read time (wall clock and
process CPU time: on a shared machine the wall clock also counts other jobs),
max memory, and how many readings broke issue 13's bounds (1 s of CPU; 10 x
file size + 50 MB).

Crafted: the issue's files (BVH with 1,000 same-name, 100,000 unique and
1,000-deep nodes; EST ascii with a 1 MB token; NumChannels 1,000,000; NDI with
10,000 sensor groups; random AG500 .amp and .pos), read once, time and peak
memory; BVH with 100,000 roots must read in under 2 s.  Asserts nothing.
"""

from __future__ import annotations

import argparse
import importlib.util
import tempfile
import time
import tracemalloc
import warnings
from itertools import islice
from pathlib import Path

import numpy as np

from ema_rig.ema_bvh import EmaFormatError, read_recording, write_bvh
from ema_rig.ema_bvh.synth import synthetic_recording

ROOT = Path(__file__).resolve().parents[1]
TIME_LIMIT_S = 1.0


def _corpus():
    spec = importlib.util.spec_from_file_location("fuzz_corpus", ROOT / "tests" / "ema_bvh" / "fuzz_corpus.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _memory_limit(size: int) -> int:
    return 10 * size + 50 * 2**20


def read_once(path: Path) -> str:
    """'ok', 'format error' or the name of the untyped exception."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            read_recording(path)
    except EmaFormatError:
        return "format error"
    except Exception as exc:  # what the fuzz is looking for
        return type(exc).__name__
    return "ok"


def traced(path: Path) -> int:
    """Peak traced bytes of one reading of ``path``."""
    tracemalloc.start()
    try:
        read_once(path)
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def fuzz_format(name_blobs: list[tuple[str, bytes]], n_mutants: int, tmp: Path, seed: int) -> dict:
    corpus = _corpus()
    per_seed = -(-n_mutants // len(name_blobs))
    stats = {"mutants": 0, "ok": 0, "format error": 0, "untyped": 0, "examples": [], "max_s": 0.0,
             "max_cpu": 0.0, "max_peak": 0, "over_time": 0, "over_memory": 0, "seconds": 0.0}
    for i, (name, data) in enumerate(name_blobs):
        rng = np.random.default_rng(seed + i)
        path = tmp / name
        for label, blob in islice(corpus.mutants(data, rng), per_seed):
            path.write_bytes(blob)
            t0, c0 = time.perf_counter(), time.process_time()
            outcome = read_once(path)
            elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
            peak = traced(path)
            stats["mutants"] += 1
            stats["seconds"] += elapsed
            if outcome in ("ok", "format error"):
                stats[outcome] += 1
            else:
                stats["untyped"] += 1
                if len(stats["examples"]) < 5:
                    stats["examples"].append(f"{name} {label}: {outcome}")
            stats["max_s"] = max(stats["max_s"], elapsed)
            stats["max_cpu"] = max(stats["max_cpu"], cpu)
            stats["max_peak"] = max(stats["max_peak"], peak)
            stats["over_time"] += cpu > TIME_LIMIT_S
            stats["over_memory"] += peak > _memory_limit(len(blob))
    return stats


# ---------------------------------------------------------------- crafted cases
def _roots(n: int, same: bool = False) -> bytes:
    node = "ROOT {}\n{{\n\tOFFSET 0 0 0\n\tCHANNELS 3 Xposition Yposition Zposition\n}}\n"
    head = "HIERARCHY\n" + "".join(node.format("coil" if same else f"c{i}") for i in range(n))
    return (head + "MOTION\nFrames: 1\nFrame Time: 0.01\n" + " ".join(["1.5"] * 3 * n) + "\n").encode()


def _deep(depth: int) -> bytes:
    lines = ["HIERARCHY", "ROOT j0", "{", "OFFSET 0 0 0", "CHANNELS 6 Xposition Yposition Zposition "
             "Zrotation Xrotation Yrotation"]
    for k in range(1, depth):
        lines += [f"JOINT j{k}", "{", "OFFSET 0 1 0", "CHANNELS 3 Zrotation Xrotation Yrotation"]
    lines += ["End Site", "{", "OFFSET 0 1 0", "}"] + ["}"] * depth
    lines += ["MOTION", "Frames: 1", "Frame Time: 0.01", " ".join(["1 2 3 0 0 5"] + ["1 2 3"] * (depth - 1))]
    return ("\n".join(lines) + "\n").encode()


def _est_token() -> bytes:
    """20,000 frames of one coil (T1_x, T1_y, T1_z) with one 1 MB token among the values."""
    rows = [b"%d 1 1 2 3\n" % k for k in range(20000)]
    rows[10000] = b"10000 1 1 %s 3\n" % (b"7" * 1_000_000)
    head = (b"EST_File Track\nDataType ascii\nNumFrames 20000\nNumChannels 3\nBreaksPresent true\n"
            b"Channel_0 T1_x\nChannel_1 T1_y\nChannel_2 T1_z\nunits mm\nEST_Header_End\n")
    return head + b"".join(rows)


def _mocha_token() -> bytes | None:
    """MOCHA fsew0_001 (ascii EST, ../shared/data) with one value replaced by a 1 MB token, if present."""
    path = ROOT.parent / "shared" / "data" / "mocha" / "fsew0_001_reconstructed_ascii.ema"
    if not path.is_file():
        return None
    head, body = path.read_bytes().split(b"EST_Header_End", 1)
    lines = body.split(b"\n")
    fields = lines[500].split(b" ")
    fields[3] = b"7" * 1_000_000
    lines[500] = b" ".join(fields)
    return head + b"EST_Header_End" + b"\n".join(lines)


def _ndi(groups: int) -> bytes:
    header = "AudioTime[s]\tMeasId\tWavId" + "".join(
        f"\tSensor {k} Id\tSensor {k} Status\tX[mm]\tY[mm]\tZ[mm]\tQ0\tQx\tQy\tQz" for k in range(groups))
    row = "\t".join(f"{k}\t0\t1\t2\t3\t1\t0\t0\t0" for k in range(groups))
    return (header + "".join(f"\n{t / 100:.6f}\t1\t1\t{row}" for t in range(3)) + "\n").encode()


def _written_roots(tmp: Path, n: int) -> bytes:
    """A 100,000-coil BVH as write_bvh writes it (6 channels, End Site), 2 frames."""
    rec = synthetic_recording(duration_s=0.01, sample_rate=200.0)
    reps = -(-n // rec.n_coils)
    big = rec.replace(coils=tuple(f"{c}_{k}" for k in range(reps) for c in rec.coils),
                      positions=np.tile(rec.positions, (1, reps, 1)),
                      orientations=np.tile(rec.orientations, (1, reps, 1)),
                      valid=np.tile(rec.valid, (1, reps)), meta={})
    path = tmp / "written.bvh"
    write_bvh(big.select(big.coils[:n]), path)
    return path.read_bytes()


def crafted_cases(tmp: Path) -> list[tuple[str, str, bytes]]:
    rng = np.random.default_rng(13)
    mocha = _mocha_token()
    return [
        ("BVH 1,000 ROOTs, one name", "same.bvh", _roots(1000, same=True)),
        ("BVH 3,000 ROOTs, one name", "same3.bvh", _roots(3000, same=True)),
        ("BVH 1,000 unique ROOTs", "r1k.bvh", _roots(1000)),
        ("BVH 100,000 unique ROOTs", "r100k.bvh", _roots(100_000)),
        ("BVH 100,000 coils by write_bvh", "w100k.bvh", _written_roots(tmp, 100_000)),
        ("BVH 1,000-deep nesting", "deep.bvh", _deep(1000)),
        ("EST ascii, 1 MB token in 20k frames", "token.ema", _est_token()),
        *([("MOCHA ascii EST with a 1 MB token", "mocha.ema", mocha)] if mocha else []),
        ("EST NumChannels 1e6, NumFrames 0", "wide.ema", b"EST_File Track\nDataType ascii\nNumFrames 0\n"
         b"NumChannels 1000000\nEST_Header_End\n" + b" " * 1_000_000),
        ("NDI 10,000 sensor groups", "wide.tsv", _ndi(10_000)),
        ("AG500 .amp, 1,000 random frames", "noise.amp", rng.integers(0, 256, 288_000, dtype=np.uint8).tobytes()),
        ("AG500 .pos, 336,000 random bytes", "noise.pos", rng.integers(0, 256, 336_000, dtype=np.uint8).tobytes()),
    ]


def run_crafted(tmp: Path) -> None:
    print(f"\n{'crafted file':38s} {'size':>9s} {'seconds':>8s} {'peak MB':>8s}  outcome", flush=True)
    for title, name, data in crafted_cases(tmp):
        path = tmp / name
        path.write_bytes(data)
        times = []
        for _ in range(3):
            t0 = time.perf_counter()
            outcome = read_once(path)
            times.append(time.perf_counter() - t0)
        peak = traced(path)
        note = ""
        if "100,000" in title and "BVH" in title:
            note = "  (target < 2 s: " + ("met" if min(times) < 2.0 else "MISSED") + ")"
        print(f"{title:38s} {len(data) / 1e6:7.2f}MB {min(times):8.3f} {peak / 2**20:8.1f}  {outcome}{note}",
              flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mutants", type=int, default=10_000, help="mutants per format (default 10,000)")
    ap.add_argument("--formats", help="comma-separated subset of the formats")
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--no-crafted", action="store_true")
    args = ap.parse_args()

    seeds = _corpus().seeds(ROOT / "fixtures")
    wanted = args.formats.split(",") if args.formats else sorted(seeds)
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        if not args.no_crafted:
            run_crafted(tmp)
        print(f"\n{'format':14s} {'mutants':>8s} {'mut/s':>7s} {'read':>6s} {'EmaFmtErr':>9s} {'untyped':>7s} "
              f"{'max ms':>7s} {'cpu ms':>7s} {'max MB':>7s} {'>1 s':>5s} {'>mem':>5s}")
        examples = []
        for fmt in wanted:
            s = fuzz_format(seeds[fmt], args.mutants, tmp, args.seed)
            rate = s["mutants"] / s["seconds"] if s["seconds"] else float("inf")
            print(f"{fmt:14s} {s['mutants']:8d} {rate:7.0f} {s['ok']:6d} {s['format error']:9d} {s['untyped']:7d} "
                  f"{1000 * s['max_s']:7.1f} {1000 * s['max_cpu']:7.1f} {s['max_peak'] / 2**20:7.2f} "
                  f"{s['over_time']:5d} {s['over_memory']:5d}",
                  flush=True)
            examples += s["examples"]
        print("\nmut/s: timed readings per second (the traced second reading not counted); max ms / cpu ms: "
              "slowest reading, wall clock / process CPU; max MB: tracemalloc peak of one reading; >1 s: readings "
              "over 1 s of CPU; >mem: readings above 10 x file size + 50 MB")
        for line in examples:
            print("untyped:", line)


if __name__ == "__main__":
    main()
