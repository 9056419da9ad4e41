"""WAV reading (PCM 8/16/24/32, float, EXTENSIBLE) and the audio/EMA/scene-frame time convention."""

from __future__ import annotations

import math
import struct
import warnings
import wave

import numpy as np
import pytest

from ema_rig.ema_bvh.audio import (
    audio_offset_frames,
    audio_start_frame,
    ema_time_to_frame,
    read_wav,
    sound_strip_placement,
    wav_duration_s,
    wav_info,
)
from ema_rig.ema_bvh.errors import EmaFormatError
from ema_rig.rigging.geometry.keys import scene_frames

PCM_GUID_TAIL = b"\x00\x00\x00\x00\x10\x00\x80\x00\x00\xaa\x00\x38\x9b\x71"


def make_wav(samples: np.ndarray, rate: int, bits: int, *, tag: int = 1, extensible: bool = False,
             extra_chunk: bool = False) -> bytes:
    """A WAV file built by hand from float samples in [-1, 1), shape (N, ch)."""
    x = np.atleast_2d(np.asarray(samples, dtype=np.float64).T).T
    ch = x.shape[1]
    if tag == 3:
        payload = x.astype("<f4" if bits == 32 else "<f8").tobytes()
    elif bits == 8:
        payload = np.round(x * 128 + 128).astype(np.uint8).tobytes()
    else:
        ints = np.round(x * 2 ** (bits - 1)).astype(np.int64)
        payload = b"".join(int(v).to_bytes(bits // 8, "little", signed=True) for v in ints.reshape(-1))
    block = ch * bits // 8
    if extensible:
        fmt = struct.pack("<HHIIHHHHI", 0xFFFE, ch, rate, rate * block, block, bits, 22, bits, 0)
        fmt += struct.pack("<H", tag) + PCM_GUID_TAIL
    else:
        fmt = struct.pack("<HHIIHH", tag, ch, rate, rate * block, block, bits)
    chunks = b"fmt " + struct.pack("<I", len(fmt)) + fmt
    if extra_chunk:  # an odd-sized chunk before the data exercises the pad byte
        chunks += b"LIST" + struct.pack("<I", 5) + b"INFOx" + b"\x00"
    chunks += b"data" + struct.pack("<I", len(payload)) + payload + (b"\x00" if len(payload) & 1 else b"")
    return b"RIFF" + struct.pack("<I", 4 + len(chunks)) + b"WAVE" + chunks


def test_mocha_wav(shared_data):
    path = shared_data / "mocha" / "fsew0_001.wav"
    x, rate = read_wav(path)
    assert rate == 16000 and x.shape == (35495,) and x.dtype == np.float32
    assert round(float(np.abs(x).max()) * 32768) == 13453  # peak |sample| per SOURCES.md
    assert wav_duration_s(path) == pytest.approx(35495 / 16000)
    assert round(wav_duration_s(path), 3) == 2.218
    with wave.open(str(path)) as w:  # the stdlib agrees sample for sample
        ref = np.frombuffer(w.readframes(w.getnframes()), "<i2")
    np.testing.assert_array_equal(x, ref.astype(np.float32) / 32768)


@pytest.mark.parametrize("bits", [8, 16, 24, 32])
@pytest.mark.parametrize("channels", [1, 2])
def test_pcm_depths(tmp_path, bits, channels):
    rng = np.random.default_rng(bits + channels)
    q = 2.0 ** (bits - 1)
    x = np.round(rng.uniform(-0.99, 0.99, size=(301, channels)) * q) / q  # exactly representable
    x[0] = -1.0  # most negative code
    path = tmp_path / f"p{bits}.wav"
    path.write_bytes(make_wav(x, 22050, bits, extra_chunk=True))
    y, rate = read_wav(path)
    assert rate == 22050
    assert y.shape == ((301,) if channels == 1 else (301, channels))
    np.testing.assert_allclose(y.reshape(301, channels), x, rtol=0, atol=2e-7 if bits == 32 else 0)


def test_stdlib_written_wav(tmp_path):
    path = tmp_path / "s.wav"
    ints = (np.arange(-500, 500) * 31).astype("<i2")
    with wave.open(str(path), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(44100)
        w.writeframes(ints.tobytes())
    y, rate = read_wav(path)
    assert rate == 44100
    np.testing.assert_array_equal(y, ints / np.float32(32768))
    assert wav_duration_s(path) == pytest.approx(1000 / 44100)


def test_extensible_and_float(tmp_path):
    x = np.linspace(-0.5, 0.5, 64)[:, None] * [1, -1, 0.5]
    ext = tmp_path / "ext24.wav"
    ext.write_bytes(make_wav(x, 48000, 24, extensible=True))
    y, _ = read_wav(ext)
    np.testing.assert_allclose(y, x, atol=1 / 2**23)
    for bits in (32, 64):
        f = tmp_path / f"f{bits}.wav"
        f.write_bytes(make_wav(x, 48000, bits, tag=3, extensible=bits == 64))
        y, _ = read_wav(f)
        assert y.dtype == np.float32
        np.testing.assert_allclose(y, x, atol=1e-7)
        assert wav_info(f).sample_format == "float"


def test_compressed_and_other_formats_are_clear_errors(tmp_path):
    mp3 = bytearray(make_wav(np.zeros(10), 8000, 16))
    mp3[20:22] = struct.pack("<H", 0x55)
    cases = {
        "mp3.wav": (bytes(mp3), "compressed.*0x0055.*MPEG layer 3"),
        "rifx.wav": (b"RIFX" + bytes(40), "RIFX"),
        "text.wav": (b"hello, this is not a wav file", "not a WAV"),
        "short.wav": (b"RIFF", "too short"),
        "nofmt.wav": (b"RIFF\x10\x00\x00\x00WAVEdata\x04\x00\x00\x00\x00\x00\x00\x00", "no 'fmt ' chunk"),
        "nodata.wav": (make_wav(np.zeros(4), 8000, 16)[:36], "no 'data' chunk"),
        "12bit.wav": (make_wav(np.zeros(4), 8000, 16).replace(b"\x10\x00data", b"\x0c\x00data"), "12-bit PCM"),
    }
    for name, (blob, pattern) in cases.items():
        path = tmp_path / name
        path.write_bytes(blob)
        with pytest.raises(EmaFormatError, match=pattern) as info:
            read_wav(path)
        assert str(path) in str(info.value)
    with pytest.raises(EmaFormatError, match="no such file"):
        read_wav(tmp_path / "missing.wav")


def test_truncated_data_warns_and_keeps_whole_frames(tmp_path):
    blob = make_wav(np.linspace(-0.5, 0.5, 100)[:, None] * [1, 1], 8000, 16)
    path = tmp_path / "t.wav"
    path.write_bytes(blob[:-41])  # 41 bytes short: 10 whole stereo frames and a part are lost
    with pytest.warns(UserWarning, match="data chunk declares 400 bytes"):
        y, _ = read_wav(path)
    assert y.shape == (89, 2)


def test_mutated_wavs_raise_only_ema_format_error(tmp_path):
    data = make_wav(np.sin(np.arange(200) / 5)[:, None] * [0.5, 0.25], 16000, 24, extensible=True)
    rng = np.random.default_rng(3)
    blobs = [data[:cut] for cut in range(0, 120, 3)]
    for _ in range(80):
        buf = bytearray(data)
        for pos in rng.integers(0, 80, size=2):  # header region
            buf[pos] = int(rng.integers(0, 256))
        blobs.append(bytes(buf))
    path = tmp_path / "m.wav"
    for blob in blobs:
        path.write_bytes(blob)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                y, rate = read_wav(path)
                bits = wav_info(path).bits
            except EmaFormatError:
                continue
        assert rate > 0 and y.size * bits // 8 <= len(blob)  # never more samples than the bytes hold


# -- time convention ------------------------------------------------------------------------------

def test_ema_time_to_frame_matches_key_placement():
    times = 0.002 + np.arange(966) / 500.0
    for fps, base, start in ((24, 1.0, 1), (30000, 1001.0, 10), (100, 1.0, 0)):
        np.testing.assert_allclose(ema_time_to_frame(times, times[0], fps, base, start),
                                   scene_frames(times, fps, base, start), rtol=0, atol=1e-9)
        assert ema_time_to_frame(times[5], times[0], fps, base, start) == pytest.approx(
            scene_frames(times, fps, base, start)[5])
    with pytest.raises(ValueError):
        ema_time_to_frame(0.0, 0.0, 0)


def test_audio_offsets():
    # audio and EMA started together, first EMA sample at 2 ms: audio time 0 is 0.048 frames before frame 1
    assert audio_start_frame(0.002, 24) == pytest.approx(1 - 0.002 * 24)
    # audio started 0.5 s before EMA time 0 (offset_s = +0.5)
    assert audio_start_frame(0.0, 24, offset_s=0.5) == pytest.approx(1 - 12)
    assert audio_offset_frames(-0.5, 0.0, 24) == pytest.approx(-12)
    assert audio_offset_frames(0.25, 0.05, 30000, 1001) == pytest.approx(0.2 * 30000 / 1001)


@pytest.mark.parametrize("fps, base", [(24, 1.0), (25, 1.0), (30000, 1001.0), (60, 1.0)])
@pytest.mark.parametrize("t0, offset", [(0.0, 0.0), (0.002, 0.0), (0.0, -0.137), (0.3, 0.25), (0.01, 1.9)])
def test_sound_strip_placement_is_sample_exact(fps, base, t0, offset):
    strip, skip = sound_strip_placement(t0, fps, base, frame_start=1, offset_s=offset)
    assert isinstance(strip, int) and strip >= 1 and skip >= 0
    rate = fps / base
    # at scene frame f the strip plays audio time skip + (f - strip) / rate; a label at audio time a
    # is keyed at the scene frame of EMA time a - offset: both must name the same instant (no drift)
    for a in (0.0, 0.5, 2.2, 60.0):
        f_label = ema_time_to_frame(a - offset, t0, fps, base, 1)
        audio_at_f = skip + (f_label - strip) / rate
        if audio_at_f >= skip - 1e-12:
            assert audio_at_f == pytest.approx(a, abs=1e-9)
    # the strip starts as early as possible: never a whole frame later than needed
    assert strip - audio_start_frame(t0, fps, base, 1, offset) < 1 + 1e-9 or strip == 1
    assert skip < 1 / rate + 1e-12 or strip == 1
    assert math.isfinite(skip)
