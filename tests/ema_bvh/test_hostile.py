"""Issue 13: hostile and odd input.  One test (or group) per numbered finding, crafted files made here.

Nothing here times itself; memory is checked with tracemalloc against the file size.
"""

from __future__ import annotations

import gzip
import io
import os
import signal
import subprocess
import sys
import tracemalloc
import warnings
import wave
import zipfile

import numpy as np
import pytest

from ema_rig.ema_bvh import (
    EmaFormatError,
    Recording,
    cli,
    read_amplitudes,
    read_bvh,
    read_carstens_text,
    read_est_track,
    read_ndi_tsv,
    read_pos,
    read_recording,
    write_bvh,
    write_est,
    write_pos,
)
from ema_rig.ema_bvh.atomic import atomic_write, check_output_path
from ema_rig.ema_bvh.content import describe_content
from ema_rig.ema_bvh.orientation import sign_continuous
from ema_rig.ema_bvh.synth import synthetic_recording


def _ag50x(fields: str, frames: int = 2, channels: int = 2) -> bytes:
    """An AG50x V003 .pos with the given header lines and zero-free frames."""
    size = 512
    head = f"AG50xDATA_V003\n{size:08d}\n{fields}".encode()
    data = np.ones((frames, channels, 7), "<f4")
    return head + b"\0" * (size - len(head)) + data.tobytes()


def _peak(fn, *args) -> tuple[object, int]:
    """(result or the EmaFormatError raised, peak traced bytes) of ``fn(*args)``."""
    tracemalloc.start()
    try:
        try:
            out = fn(*args)
        except EmaFormatError as exc:
            out = exc
        return out, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


# ------------------------------------------------- 1. NumberOfChannels beyond any integer type
HUGE_CHANNELS = "NumberOfChannels=18446744073709551616\nSamplingFrequencyHz=250\n"


def test_1_huge_channel_count_is_a_format_error(tmp_path):
    path = tmp_path / "huge.pos"
    path.write_bytes(_ag50x(HUGE_CHANNELS))
    with pytest.raises(EmaFormatError, match="NumberOfChannels") as err:
        read_recording(path)
    assert err.value.line == 3 and "huge.pos" in str(err.value)


def test_1_batch_of_bad_files_gives_error_lines_and_a_summary(tmp_path, capsys):
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    write_est(synthetic_recording(duration_s=0.2), corpus / "good.ema")
    (corpus / "huge.pos").write_bytes(_ag50x(HUGE_CHANNELS))
    (corpus / "tiny_rate.pos").write_bytes(_ag50x("NumberOfChannels=2\nSamplingFrequencyHz=5e-324\n"))
    status = cli.main([str(corpus), "--out-dir", str(tmp_path / "out"), "--jobs", "2"])
    err = capsys.readouterr().err
    assert status == 1 and "Traceback" not in err
    errors = [line for line in err.splitlines() if line.startswith("ema2bvh: error:")]
    assert len(errors) == 2 and any("huge.pos" in e for e in errors) and any("tiny_rate.pos" in e for e in errors)
    assert "1 of 3 files converted" in err


def test_1_an_internal_error_in_a_worker_is_one_line_too(tmp_path, capsys, monkeypatch):
    from ema_rig.ema_bvh import readers

    real = readers.read_recording

    def buggy(path, *args, **kwargs):
        if str(path).endswith("b.ema"):
            raise TypeError("simulated bug")
        return real(path, *args, **kwargs)

    monkeypatch.setattr(readers, "read_recording", buggy)  # worker processes fork with the patch
    corpus = tmp_path / "c"
    corpus.mkdir()
    for name in ("a.ema", "b.ema"):
        write_est(synthetic_recording(duration_s=0.2), corpus / name)
    for jobs in ("1", "2"):
        assert cli.main([str(corpus), "--out-dir", str(tmp_path / f"out{jobs}"), "--jobs", jobs]) == 1
        err = capsys.readouterr().err
        assert "Traceback" not in err and "1 of 2 files converted" in err
        assert any("b.ema" in line and "internal error" in line and "TypeError" in line
                   for line in err.splitlines())


# ------------------------------------------------- 2. sample rates that make the times overflow
@pytest.mark.parametrize("rate", ["1e-308", "5e-324", "0", "-250", "inf", "nan", "1e400", "2e6"])
def test_2_absurd_sampling_frequency(tmp_path, rate):
    path = tmp_path / "rate.pos"
    path.write_bytes(_ag50x(f"NumberOfChannels=2\nSamplingFrequencyHz={rate}\n"))
    with pytest.raises(EmaFormatError, match="SamplingFrequencyHz") as err:
        read_recording(path)
    assert err.value.line == 4 and "rate.pos" in str(err.value)


def test_2_tiny_bvh_frame_time(tmp_path):
    path = tmp_path / "t.bvh"
    path.write_text("HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 3 Xposition Yposition Zposition\n}\n"
                    "MOTION\nFrames: 3\nFrame Time: 5e-324\n1 2 3\n1 2 3\n1 2 3\n")
    with pytest.raises(EmaFormatError, match=r"t\.bvh"):
        read_recording(path)


# ------------------------------------------------- 3. EST ascii memory
def _est_ascii(n_frames: int, n_channels: int, body: bytes) -> bytes:
    return (f"EST_File Track\nDataType ascii\nNumFrames {n_frames}\nNumChannels {n_channels}\n"
            f"BreaksPresent true\nEST_Header_End\n").encode() + body


def test_3_one_long_token_among_many_costs_no_memory(tmp_path):
    frames = 20000
    rows = [b"%d 1 1 2 3 4\n" % k for k in range(frames)]
    rows[frames // 2] = b"%d 1 1 2 %s 4\n" % (frames // 2, b"7" * 1_000_000)  # one 1 MB token
    path = tmp_path / "long.ema"
    path.write_bytes(_est_ascii(frames, 4, b"".join(rows)))
    track, peak = _peak(read_est_track, path)
    size = path.stat().st_size
    assert peak < 10 * size + 16 * 2**20, f"peak {peak / 2**20:.0f} MB for a {size / 2**20:.1f} MB file"
    assert isinstance(track, EmaFormatError) or track.values.shape == (frames, 4)


def test_3_long_bad_token_is_found_with_its_line(tmp_path):
    frames = 2000
    rows = [b"%d 1 1 2 3 4\n" % k for k in range(frames)]
    rows[1500] = b"1500 1 1 2 %s 4\n" % (b"x" * 1_000_000)
    path = tmp_path / "bad.ema"
    path.write_bytes(_est_ascii(frames, 4, b"".join(rows)))
    err, peak = _peak(read_est_track, path)
    assert isinstance(err, EmaFormatError) and err.line == 6 + 1500 + 1 and "expected a number" in str(err)
    assert peak < 10 * path.stat().st_size + 16 * 2**20


def test_3_many_channels_no_frames(tmp_path):
    path = tmp_path / "wide.ema"
    path.write_bytes(b"EST_File Track\nDataType ascii\nNumFrames 0\nNumChannels 1000000\nEST_Header_End\n"
                     + b" " * 1_000_000)
    err, peak = _peak(read_est_track, path)
    assert isinstance(err, EmaFormatError) and "NumChannels" in str(err)
    assert peak < 10 * path.stat().st_size
    path.write_bytes(b"EST_File Track\nDataType ascii\nNumFrames 0\nNumChannels 50000\nEST_Header_End\n")
    track, peak = _peak(read_est_track, path)
    assert track.values.shape == (0, 50000) and peak < 16 * 2**20


def test_3_ascii_breaks_are_exactly_the_token_0(tmp_path):
    path = tmp_path / "b.ema"
    path.write_bytes(_est_ascii(5, 1, b"0 0 1\n0.1 0.0 2\n0.2 yes 3\n0.3 -0 4\n0.4\t0\t5"))
    track = read_est_track(path)
    assert track.breaks.tolist() == [True, False, False, False, True]
    assert track.values[:, 0].tolist() == [1, 2, 3, 4, 5]
    path.write_bytes(_est_ascii(2, 1, b"0 1 1\n0.1 1 1_0\n"))
    with pytest.raises(EmaFormatError, match="1_0") as err:
        read_est_track(path)
    assert err.value.line == 8


# ------------------------------------------------- 4. BVH reading linear in node count
def _roots(names, frames: int = 2) -> str:
    parts = ["HIERARCHY\n"]
    for name in names:
        parts.append(f"ROOT {name}\n{{\n\tOFFSET 0 0 0\n\tCHANNELS 3 Xposition Yposition Zposition\n}}\n")
    row = " ".join(f"{v}" for v in range(3 * len(names)))
    return "".join(parts) + f"MOTION\nFrames: {frames}\nFrame Time: 0.01\n" + (row + "\n") * frames


def test_4_many_roots_with_one_name(tmp_path):
    path = tmp_path / "same.bvh"
    path.write_text(_roots(["coil"] * 3000 + ["coil.001"]))
    rec = read_bvh(path)
    assert rec.coils[:3] == ("coil", "coil.001", "coil.002") and rec.coils[-2:] == ("coil.2999", "coil.001.001")
    assert len(set(rec.coils)) == 3001
    np.testing.assert_array_equal(rec.positions[0, 2], [2 * 3 + 0, -(2 * 3 + 2), 2 * 3 + 1])


def test_4_deep_nesting(tmp_path):
    depth = 1000
    lines = ["HIERARCHY", "ROOT j0", "{", "OFFSET 0 0 0", "CHANNELS 6 Xposition Yposition Zposition "
             "Zrotation Xrotation Yrotation"]
    for k in range(1, depth):
        lines += [f"JOINT j{k}", "{", "OFFSET 0 1 0", "CHANNELS 3 Zrotation Xrotation Yrotation"]
    lines += ["End Site", "{", "OFFSET 0 1 0", "}"] + ["}"] * depth
    values = ["10 20 30 0 0 90"] + ["0 0 0"] * (depth - 1)  # root turned 90° about Y: +Y stays +Y
    lines += ["MOTION", "Frames: 1", "Frame Time: 0.01", " ".join(values)]
    path = tmp_path / "deep.bvh"
    path.write_text("\n".join(lines) + "\n")
    rec = read_bvh(path, up="z")
    assert rec.n_coils == depth and rec.meta["layout"] == "nested"
    np.testing.assert_allclose(rec.positions[0, -1], [10, 20 + depth - 1, 30], atol=1e-9)
    # an error deep in the file still names its line
    path.write_text("\n".join(lines[:-1]).replace("OFFSET 0 1 0", "OFFSET 0 1 x", 1) + "\n")
    with pytest.raises(EmaFormatError) as err:
        read_bvh(path)
    assert err.value.line == 8


# ------------------------------------------------- 5. NDI with many sensor groups
def _ndi(ids) -> str:
    header = "AudioTime[s]\tMeasId\tWavId" + "".join(
        f"\tSensor {k} Id\tSensor {k} Status\tX[mm]\tY[mm]\tZ[mm]\tQ0\tQx\tQy\tQz" for k in range(len(ids)))
    rows = ["\t".join([f"{t / 100:.6f}", "1", "1"] + [f"{i}\t0\t1\t2\t3\t1\t0\t0\t0" for i in ids])
            for t in range(3)]
    return header + "\n" + "\n".join(rows) + "\n"


def test_5_ten_thousand_sensor_groups(tmp_path):
    path = tmp_path / "wide.tsv"
    path.write_text(_ndi(range(10000)))
    rec = read_ndi_tsv(path)
    assert rec.n_coils == 10000 and rec.coils[-1] == "S9999"
    path.write_text(_ndi([*range(5000), 7, *range(5000, 9999)]))
    with pytest.raises(EmaFormatError, match=r"more than one column group: \['S7'\]"):
        read_ndi_tsv(path)


# ------------------------------------------------- 6. random AG500 .amp
def test_6_random_amp_is_refused_before_solving(tmp_path):
    path = tmp_path / "noise.amp"
    path.write_bytes(np.random.default_rng(6).integers(0, 256, 288 * 1000, dtype=np.uint8).tobytes())
    err, peak = _peak(read_recording, path)
    assert isinstance(err, EmaFormatError)
    assert "not a recognised EMA file" in str(err) and "amplitude" in str(err) and err.offset is not None
    assert peak < 4 * 288 * 1000 + 8 * 2**20


# ------------------------------------------------- 7. missing files and folders
@pytest.mark.parametrize("reader", [read_recording, read_est_track, read_bvh, read_pos, read_amplitudes,
                                    read_carstens_text, read_ndi_tsv])
def test_7_every_entry_point_reports_missing_files_and_folders(tmp_path, reader):
    with pytest.raises(EmaFormatError, match="no such file"):
        reader(tmp_path / "missing.ema")
    with pytest.raises(EmaFormatError, match="directory"):
        reader(tmp_path)
    fifo = tmp_path / "pipe.ema"
    os.mkfifo(fifo)
    with pytest.raises(EmaFormatError, match="FIFO"):  # refused, not read (which would block)
        reader(fifo)


# ------------------------------------------------- 8. binary EST says its unit
def test_8_binary_est_round_trip_of_close_coils_is_exact(tmp_path):
    rec = synthetic_recording(duration_s=0.5).select(["T1", "T2", "T3"])  # tongue coils < 20 mm apart
    path = tmp_path / "tongue.ema"
    for binary in (True, False):
        write_est(rec, path, binary=binary)
        back = read_recording(path)
        assert back.meta["units"] == "mm" and back.meta["units_from"] == "header"
        np.testing.assert_allclose(back.positions[rec.valid], rec.positions[rec.valid], rtol=1e-6, atol=1e-4)
    header = path.read_bytes().split(b"EST_Header_End")[0].decode()
    assert header.splitlines()[-1] == "units mm"


def test_8_binary_header_stays_readable_by_speech_tools(tmp_path):
    """Every header line is 'key value' as speech_tools' reader takes it; the structural lines are ST's."""
    path = tmp_path / "x.ema"
    write_est(synthetic_recording(duration_s=0.1).select(["T1"]), path)
    lines = path.read_bytes().split(b"EST_Header_End\n")[0].decode().splitlines()
    assert lines[:9] == ["EST_File Track", "DataType binary", "ByteOrder 01", "NumFrames 20", "NumChannels 6",
                         "EqualSpace 1", "BreaksPresent true", "CommentChar ;", ""]
    assert all(len(line.split(" ", 1)) == 2 for line in lines[9:])


# ------------------------------------------------- 9. outputs are regular files
def test_9_devices_fifos_and_folders_are_never_replaced(tmp_path):
    rec = synthetic_recording(duration_s=0.1)
    for device in ("/dev/full", "/dev/null"):
        if os.path.exists(device):
            with pytest.raises(EmaFormatError, match="character device"):
                check_output_path(device)
    fifo = tmp_path / "out.bvh"
    os.mkfifo(fifo)
    with pytest.raises(EmaFormatError, match="FIFO") as err:
        write_bvh(rec, fifo)
    assert str(fifo) in str(err.value)
    link = tmp_path / "link.bvh"
    link.symlink_to(fifo)
    with pytest.raises(EmaFormatError, match=r"FIFO.*symlink"):
        write_bvh(rec, link)
    assert fifo.is_fifo() and link.is_symlink()
    with pytest.raises(EmaFormatError, match="directory"):
        write_est(rec, tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.bvh", "out.bvh"]


def test_9_a_symlink_is_written_through(tmp_path):
    target = tmp_path / "real.bvh"
    target.write_text("old")
    link = tmp_path / "link.bvh"
    link.symlink_to(target)
    write_bvh(synthetic_recording(duration_s=0.1), link)
    assert link.is_symlink() and target.read_text().startswith("HIERARCHY")


def test_9_ema2bvh_names_the_output_in_output_errors(tmp_path, capsys):
    src = tmp_path / "in.ema"
    write_est(synthetic_recording(duration_s=0.1), src)
    (tmp_path / "outdir").mkdir()
    (tmp_path / "afile").write_text("x")
    for out in (tmp_path / "outdir", tmp_path / "afile" / "x.bvh"):
        assert cli.main([str(src), "-o", str(out)]) == 1
        line = capsys.readouterr().err.strip().splitlines()[-1]
        assert line.startswith(f"ema2bvh: error: {out}:") and "in.ema" not in line


_KILLED_WRITER = """
import os, signal, sys
from ema_rig.ema_bvh.atomic import atomic_write
with atomic_write(sys.argv[1]) as fh:
    fh.write(b"half")
    fh.flush()
    os.kill(os.getpid(), signal.SIGKILL)
"""


def test_9_a_killed_writer_leaves_a_part_file_the_next_write_removes(tmp_path):
    out = tmp_path / "x.bvh"
    proc = subprocess.run([sys.executable, "-c", _KILLED_WRITER, str(out)], capture_output=True)
    assert proc.returncode == -signal.SIGKILL
    parts = [p.name for p in tmp_path.iterdir()]
    assert len(parts) == 1 and parts[0].startswith(".x.bvh.") and parts[0].endswith(".part")
    mine = tmp_path / f".other.bvh.ema-{os.getpid()}-live.part"  # a writer that is alive: kept
    mine.write_bytes(b"")
    foreign = tmp_path / "download.part"  # not ours: kept
    foreign.write_bytes(b"")
    with atomic_write(out) as fh:
        fh.write(b"whole")
    assert out.read_bytes() == b"whole"
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([mine.name, foreign.name, "x.bvh"])


# ------------------------------------------------- 10. content sniffing refuses what it does not know
def _wav() -> bytes:
    buf = io.BytesIO()
    with wave.open(buf, "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(16000)
        w.writeframes(b"\0\1" * 8000)
    return buf.getvalue()


def _zip() -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("a.txt", "hello" * 100)
    return buf.getvalue()


def _padded(head: bytes, size: int = 336 * 20) -> bytes:
    """``head`` then pseudo-random filler, ``size`` bytes in all (a multiple of the AG500 record)."""
    rest = np.random.default_rng(10).integers(0, 256, size - len(head), dtype=np.uint8).tobytes()
    return head + rest


OTHER_KINDS = {
    "wav": (_wav, "a WAV audio file"),
    "png": (lambda: _padded(b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR"), "a PNG image"),
    "jpg": (lambda: _padded(b"\xff\xd8\xff\xe0\0\x10JFIF\0"), "a JPEG image"),
    "zip": (_zip, "a zip archive"),
    "pdf": (lambda: _padded(b"%PDF-1.7\n"), "a PDF document"),
    "gz": (lambda: gzip.compress(b"x" * 10000), "gzip-compressed data"),
    "mat": (lambda: _padded(b"MATLAB 5.0 MAT-file, Platform: GLNXA64, Created on: Sun Dec 20 2026".ljust(116)
                            + b"\0" * 8 + b"\x00\x01IM"), "a MATLAB MAT-file"),
}


@pytest.mark.parametrize("kind", sorted(OTHER_KINDS))
def test_10_other_kinds_of_file_are_named(tmp_path, kind):
    make, looks = OTHER_KINDS[kind]
    data = make()
    assert describe_content(data) == looks or describe_content(data).startswith(looks)
    for suffix in (f".{kind}", ".pos", ".ema"):
        path = tmp_path / f"file{suffix}"
        path.write_bytes(data)
        if kind == "mat":
            # MATLAB files have a reader of their own (MVIEW structs), whatever the name; never AG500
            with pytest.raises(EmaFormatError):
                read_pos(path, check_values=True)
            with pytest.raises(EmaFormatError, match=r"\(byte \d+\): .*MAT-file"):
                read_recording(path)
            continue
        with pytest.raises(EmaFormatError, match=f"not a recognised EMA file: the content looks like {looks}"):
            read_recording(path)


@pytest.mark.parametrize("suffix", [".bin", ".dat", ".pos"])
def test_10_random_bytes_of_a_whole_number_of_ag500_frames(tmp_path, suffix):
    path = tmp_path / f"noise{suffix}"
    path.write_bytes(np.random.default_rng(3).integers(0, 256, 336_000, dtype=np.uint8).tobytes())
    with pytest.raises(EmaFormatError, match=r"not a recognised EMA file.*random or compressed data") as err:
        read_recording(path)
    assert err.value.offset is not None
    assert cli.main([str(path), "-o", str(tmp_path / "out.bvh")]) == 1
    assert not (tmp_path / "out.bvh").exists()


def test_10_zeros_and_late_garbage_are_refused_real_ag500_is_read(tmp_path, fixtures_dir):
    path = tmp_path / "z.pos"
    path.write_bytes(b"\0" * 3360)
    with pytest.raises(EmaFormatError, match="zero or NaN"):
        read_recording(path)
    good = (fixtures_dir / "synthetic_ag500.pos").read_bytes()
    raw = np.frombuffer(good, "<f4").copy().reshape(-1, 12, 7)
    raw[-1, 4, 0] = 3e7  # far outside the articulograph, after the sniffed head
    path.write_bytes(raw.tobytes() * 5)
    with pytest.raises(EmaFormatError, match="x = 3e\\+07") as err:
        read_recording(path)
    assert err.value.offset == ((raw.shape[0] - 1) * 12 + 4) * 28
    assert read_pos(path).n_frames == 5 * raw.shape[0]  # read as AG500 on purpose: allowed
    assert read_recording(fixtures_dir / "synthetic_ag500.pos").n_frames == raw.shape[0]
    path.write_bytes(good[:-100])  # a truncated AG500 file is named as one, with the partial frame
    with pytest.raises(EmaFormatError, match="336-byte frames") as err:
        read_recording(path)
    assert err.value.offset == len(good) - 336 and "not a recognised" not in str(err.value)


def test_10_an_ag500_file_that_starts_like_gzip_is_still_ag500(tmp_path, fixtures_dir):
    raw = np.frombuffer((fixtures_dir / "synthetic_ag500.pos").read_bytes(), "<f4").copy()
    raw[0] = np.frombuffer(b"\x1f\x8b\x10\x42", "<f4")[0]  # x = 36.1 mm, whose bytes begin like gzip
    path = tmp_path / "take.pos"
    path.write_bytes(raw.tobytes())
    assert describe_content(path.read_bytes()) == "gzip-compressed data"
    assert read_recording(path).n_frames == raw.size // 84


def test_10_ag500_with_missing_samples_round_trips(tmp_path):
    rec = synthetic_recording(duration_s=0.2).select(["T1", "T2", "jaw"])
    valid = rec.valid.copy()
    valid[5:9, 1] = False
    path = tmp_path / "gaps.pos"
    write_pos(rec.replace(valid=valid), path)
    back = read_recording(path)
    assert back.valid[:, :3].tolist() == valid.tolist()


# ------------------------------------------------- 11. the BVH axis sign contract
def test_11_an_axis_that_flips_every_frame_round_trips_up_to_sign(tmp_path):
    rng = np.random.default_rng(11)
    n = 200
    axes = rng.normal(size=(n, 2, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    axes[1::2] *= -1  # and the device reports alternating signs
    rec = Recording(coils=("a", "b"), times=np.arange(n) / 100, positions=rng.uniform(-50, 50, (n, 2, 3)),
                    orientations=axes, valid=np.ones((n, 2), bool), sample_rate=100.0)
    path = tmp_path / "flip.bvh"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        report = write_bvh(rec, path)
    back = read_bvh(path)
    dots = np.sum(back.orientations * axes, axis=-1)
    np.testing.assert_allclose(np.abs(dots), 1.0, atol=1e-5)  # the same line every frame
    assert (dots < 0).any() and (dots > 0).any()  # … but not always the same sign
    for c, coil in enumerate(rec.coils):
        continuous, flips = sign_continuous(axes[:, c])
        np.testing.assert_allclose(back.orientations[:, c], continuous, atol=1e-5)  # the documented choice
        assert report.sign_flips[coil] == flips
        assert (np.sum(back.orientations[1:, c] * back.orientations[:-1, c], axis=-1) >= 0).all()
