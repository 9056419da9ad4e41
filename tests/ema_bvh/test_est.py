"""EST_Track reader/writer: synthetic edge cases, robustness, and the real MOCHA/ArTK files."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ema_rig.ema_bvh.errors import EmaFormatError
from ema_rig.ema_bvh.est import EstTrack, read_est_track
from ema_rig.ema_bvh.est_write import write_est


def make_track(n_frames: int = 5, n_channels: int = 3, seed: int = 0) -> EstTrack:
    rng = np.random.default_rng(seed)
    values = rng.normal(0, 100, (n_frames, n_channels)).astype(np.float32).astype(np.float64)
    if values.size:
        values.flat[rng.integers(0, values.size)] = np.nan
    breaks = np.zeros(n_frames, dtype=bool)
    breaks[1::4] = True
    return EstTrack(times=np.arange(n_frames) * 0.004 + 0.002, values=values,
                    channels=tuple(f"c{i}_x" for i in range(n_channels)), breaks=breaks)


def binary_file(path, header_lines, payload: bytes, eol: str = "\n"):
    text = eol.join(["EST_File Track", *header_lines, "EST_Header_End"]) + eol
    path.write_bytes(text.encode() + payload)
    return path


def assert_same(a: EstTrack, b: EstTrack, rtol: float = 0.0) -> None:
    assert a.channels == b.channels
    np.testing.assert_array_equal(a.breaks, b.breaks)
    np.testing.assert_allclose(a.times, b.times, rtol=rtol, atol=0)
    np.testing.assert_allclose(a.values, b.values, rtol=rtol, atol=0)  # NaN positions must agree too


# ------------------------------------------------------------- round trips
@pytest.mark.parametrize("order,tag", [("<", "01"), (">", "10")])
def test_binary_round_trip_both_byte_orders(tmp_path, order, tag):
    track = make_track(9, 4)
    out = tmp_path / "t.ema"
    write_est(track, out, byte_order=order)
    back = read_est_track(out)
    assert back.binary and back.byte_order == order and back.header["ByteOrder"] == tag
    assert_same(track.__class__(times=track.times.astype(np.float32), values=track.values,
                                channels=track.channels, breaks=track.breaks), back)
    assert out.stat().st_size == len(out.read_bytes().split(b"EST_Header_End\n")[0]) + 15 + 9 * 6 * 4


def test_ascii_round_trip_and_features(tmp_path):
    track = make_track(7, 3)
    track.header.update({"name": "utt 1", "CommentChar": ";", "Aux_Channel_0": "junk", "DataType": "binary"})
    out = tmp_path / "t.txt"
    write_est(track, out, binary=False)
    text = out.read_text()
    assert "DataType ascii\n" in text and "name utt 1\n" in text and "Aux_Channel" not in text
    assert text.index("Channel_2 c2_x") < text.index("name utt 1")
    back = read_est_track(out)
    assert not back.binary and back.byte_order is None and back.header["name"] == "utt 1"
    assert_same(track, back, rtol=1e-7)


def test_binary_header_is_the_speech_tools_layout(tmp_path):
    out = tmp_path / "t.ema"
    write_est(make_track(3, 2), out)
    head = out.read_bytes().split(b"EST_Header_End\n")[0].decode()
    assert head.splitlines() == ["EST_File Track", "DataType binary", "ByteOrder 01", "NumFrames 3",
                                 "NumChannels 2", "EqualSpace 1", "BreaksPresent true", "CommentChar ;", "",
                                 "Channel_0 c0_x", "Channel_1 c1_x"]
    raw = np.frombuffer(out.read_bytes()[len(head) + 15:], "<f4").reshape(3, 4)
    np.testing.assert_array_equal(raw[:, 1], [1.0, 0.0, 1.0])  # frame 1 is a break


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(n_frames=st.integers(0, 12), n_channels=st.integers(0, 5), data=st.data())
def test_round_trip_property(tmp_path, n_frames, n_channels, data):
    f32 = st.floats(width=32, allow_nan=True, allow_infinity=False)
    values = np.array(data.draw(st.lists(f32, min_size=n_frames * n_channels, max_size=n_frames * n_channels)),
                      dtype=np.float64).reshape(n_frames, n_channels)
    steps = data.draw(st.lists(st.floats(0.0625, 10, width=32), min_size=n_frames, max_size=n_frames))
    times = np.cumsum(np.array(steps, dtype=np.float32)).astype(np.float32).astype(np.float64)
    breaks = np.array(data.draw(st.lists(st.booleans(), min_size=n_frames, max_size=n_frames)), dtype=bool)
    track = EstTrack(times=times, values=values, channels=tuple(f"ch {i}" for i in range(n_channels)),
                     breaks=breaks)
    for binary in (True, False):
        out = tmp_path / f"p{int(binary)}.ema"
        write_est(track, out, binary=binary, byte_order=data.draw(st.sampled_from("<>")))
        back = read_est_track(out)
        if not binary:  # %.9g text round-trips float32 exactly
            back.times, back.values = (a.astype(np.float32).astype(np.float64) for a in (back.times, back.values))
        assert_same(track, back)


# ------------------------------------------------------------- header quirks
def test_num_channels_zero_without_breaks(tmp_path):
    p = tmp_path / "pm.txt"
    p.write_text("EST_File Track\nDataType ascii\nNumFrames 3\nNumChannels 0\nEST_Header_End\n0.1\n0.25 0.5\n")
    t = read_est_track(p)
    assert t.values.shape == (3, 0) and t.frame_valid.all()
    np.testing.assert_allclose(t.times, [0.1, 0.25, 0.5])
    b = binary_file(tmp_path / "pm.bin", ["DataType binary", "NumFrames 2", "NumChannels 0"],
                    np.array([0.5, 1.5], "<f4").tobytes())
    np.testing.assert_array_equal(read_est_track(b).times, [0.5, 1.5])


def test_keys_any_order_trailing_spaces_aux_and_byte_order(tmp_path):
    payload = np.array([[0.0, 1.0, 10.0, 20.0], [0.5, 0.0, 11.0, 21.0]], ">f4").tobytes()
    p = binary_file(tmp_path / "a.ema", ["Channel_1 v_y  ", "NumChannels 2", "Aux_Channel_1 aux",
                                         "BreaksPresent false", "ByteOrder BE", "Channel_0 v_x ",
                                         "", "NumFrames 2", "DataType binary"], payload)
    t = read_est_track(p)
    assert t.channels == ("v_x", "v_y") and t.byte_order == ">"
    np.testing.assert_array_equal(t.breaks, [False, True])  # BreaksPresent 'false' still means a flag field
    np.testing.assert_array_equal(t.values, [[10, 20], [11, 21]])
    assert next(iter(t.header)) == "Channel_1"


def test_byte_order_absent_is_native_and_breaks_absent(tmp_path):
    payload = np.array([[0.0, 3.0], [0.5, 4.0]], "=f4").tobytes()
    p = binary_file(tmp_path / "n.ema", ["DataType binary", "NumFrames 2", "NumChannels 1"], payload)
    t = read_est_track(p)
    np.testing.assert_array_equal(t.values[:, 0], [3.0, 4.0])
    assert not t.breaks.any()


def test_crlf_headers(tmp_path):
    lines = ["DataType ascii", "NumFrames 2", "NumChannels 1", "BreaksPresent true", "Channel_0 a"]
    p = tmp_path / "crlf.txt"
    p.write_bytes(("\r\n".join(["EST_File Track", *lines, "EST_Header_End", "0.0 1 5", "0.1 0 6"]) + "\r\n").encode())
    t = read_est_track(p)
    assert t.channels == ("a",) and t.breaks.tolist() == [False, True]
    payload = np.array([[0.0, 1.0, 5.0], [0.1, 1.0, 6.0]], "<f4").tobytes()
    b = binary_file(tmp_path / "crlf.ema", ["DataType binary", "ByteOrder 01", "NumFrames 2", "NumChannels 1",
                                            "BreaksPresent true", "Channel_0 a"], payload, eol="\r\n")
    with pytest.warns(UserWarning, match="CRLF"):
        t = read_est_track(b)
    np.testing.assert_array_equal(t.values[:, 0], [5.0, 6.0])


def test_ascii_numbers_breaks_and_errors(tmp_path):
    head = "EST_File track\nNumFrames 3\nNumChannels 2\nBreaksPresent true\nEST_Header_End\n"
    p = tmp_path / "a.txt"
    p.write_text(head + "0.000000\t1 \t1.500000 -2e-3\n0.01 0 nan 7\n0.02 0.0\n1e2 3\n")
    t = read_est_track(p)
    assert t.breaks.tolist() == [False, True, False]  # only the exact token '0' is a break
    assert np.isnan(t.values[1, 0]) and t.values[2].tolist() == [100.0, 3.0]
    p.write_text(head + "0 1 1 2\n0.1 1 1 x2\n0.2 1 1 2\n")
    with pytest.raises(EmaFormatError, match="x2") as exc:
        read_est_track(p)
    assert exc.value.line == 7
    p.write_text(head + "0 1 1 2\n0.1 1 1 2\n")
    with pytest.raises(EmaFormatError, match="end of data"):
        read_est_track(p)
    p.write_text(head + "0 1 1 2\n0.1 1 1 2\n0.2 1 1 2\n\n9 9\n")
    with pytest.raises(EmaFormatError, match="left over") as exc:
        read_est_track(p)
    assert exc.value.line == 10


# ------------------------------------------------------------- bad input
def test_truncated_and_trailing_bytes(tmp_path):
    out = tmp_path / "t.ema"
    write_est(make_track(4, 2), out)
    data = out.read_bytes()
    start = data.index(b"EST_Header_End\n") + 15
    (tmp_path / "short.ema").write_bytes(data[:-5])
    with pytest.raises(EmaFormatError, match="truncated") as exc:
        read_est_track(tmp_path / "short.ema")
    assert exc.value.offset == start + 3 * 16
    (tmp_path / "long.ema").write_bytes(data + b"\0\0")
    with pytest.raises(EmaFormatError, match="unexpected bytes") as exc:
        read_est_track(tmp_path / "long.ema")
    assert exc.value.offset == start + 4 * 16


@pytest.mark.parametrize("content,match", [
    (b"", "magic"),
    (b"EST_File Wave\nEST_Header_End\n", "not a track"),
    (b"EST_File Track\nNumFrames 1\n", "before EST_Header_End"),
    (b"EST_File Track\nDataType binary\nNumFrames 99999999999999\nNumChannels 3\nEST_Header_End\n\0\0",
     "truncated"),
    (b"EST_File Track\nNumFrames 2\nNumChannels 99999999999\nEST_Header_End\n", "NumChannels"),
    (b"EST_File Track\nNumFrames 99999999999999\nNumChannels 3\nEST_Header_End\n1 2 3", "end of data"),
    (b"EST_File Track\nNumFrames -2\nNumChannels 1\nEST_Header_End\n", "NumFrames"),
    (b"EST_File Track\nNumChannels 1\nEST_Header_End\n", "no NumFrames"),
    (b"EST_File Track\nNumChannels 1\nNumFrames " + b"9" * 5000 + b"\nEST_Header_End\n", "18 digits"),
    (b"EST_File Track\nNumFrames 1\nNumChannels 1\nChannel_5 a\nEST_Header_End\n0 1", "Channel_5"),
    (b"EST_File Track\n" + (b"k " + b"v" * 1000 + b"\n") * 1100, "EST_Header_End"),
    (b"EST_File Track\nk " + b"v" * 1_100_000, "EST_Header_End"),
])
def test_malformed_headers(tmp_path, content, match):
    p = tmp_path / "bad.ema"
    p.write_bytes(content)
    with pytest.raises(EmaFormatError, match=match) as exc:
        read_est_track(p)
    assert str(p) in str(exc.value)


def test_random_bytes_and_bit_flips_only_raise_ema_format_error(tmp_path):
    rng = np.random.default_rng(1)
    src = tmp_path / "src.ema"
    write_est(make_track(6, 3), src)
    asc = tmp_path / "src.txt"
    write_est(make_track(6, 3), asc, binary=False)
    originals = [src.read_bytes(), asc.read_bytes()]
    p = tmp_path / "fuzz.ema"
    outcomes = set()
    for i in range(300):
        base = bytearray(originals[i % 2])
        kind = i % 3
        if kind == 0:
            for _ in range(rng.integers(1, 6)):
                base[rng.integers(0, len(base))] ^= 1 << int(rng.integers(0, 8))
        elif kind == 1:
            base = base[: rng.integers(0, len(base))]
        else:
            base = bytearray(b"EST_File Track\n" + rng.bytes(int(rng.integers(0, 400))))
        p.write_bytes(bytes(base))
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                read_est_track(p)
            outcomes.add("ok")
        except EmaFormatError:
            outcomes.add("error")
    assert outcomes == {"ok", "error"}


# ------------------------------------------------------------- real data
def test_mocha_binary_equals_ascii_twin(shared_data):
    d = shared_data / "mocha"
    ref = read_est_track(d / "fsew0_001_reconstructed_binary.ema")
    asc = read_est_track(d / "fsew0_001_reconstructed_ascii.ema")
    lay = read_est_track(d / "fsew0_001_mochalayout_LE.ema")
    assert ref.values.shape == (966, 20) and ref.byte_order == "<" and not asc.binary
    np.testing.assert_array_equal(ref.values, asc.values.astype(np.float32))  # ch_track wrote float32(ascii)
    np.testing.assert_array_equal(ref.times, asc.times.astype(np.float32))
    np.testing.assert_array_equal(lay.values, ref.values)
    assert lay.channels == ref.channels == asc.channels
    assert lay.channels[12] == "v_x" and lay.channels[17] == "v_y" and lay.channels[13] == "****"
    assert not ref.breaks.any() and abs(np.diff(ref.times).mean() - 0.002) < 1e-7


@pytest.mark.parametrize("rel", ["mocha/fsew0_001_reconstructed_binary.ema", "artk/esttrack.bin"])
def test_writer_reproduces_speech_tools_bytes(shared_data, tmp_path, rel):
    out = tmp_path / "copy.ema"
    write_est(read_est_track(shared_data / rel), out)
    assert out.read_bytes() == (shared_data / rel).read_bytes()


def test_artk_binary_equals_text(shared_data):
    b = read_est_track(shared_data / "artk" / "esttrack.bin")
    t = read_est_track(shared_data / "artk" / "esttrack.txt")
    assert b.values.shape == (10, 84) and b.channels == t.channels
    assert b.channels[:7] == ("Ch1_X", "Ch1_Y", "Ch1_Z", "Ch1_phi", "Ch1_theta", "Ch1_RMS", "Ch1_Extra")
    np.testing.assert_allclose(b.values, t.values, atol=1e-6, rtol=0)
    np.testing.assert_array_equal(b.values.ravel(), np.arange(1, 841))
    np.testing.assert_allclose(b.times, 0.005 * np.arange(1, 11), rtol=1e-6)
    assert t.header["name"] == "data.txt" and t.header["file_type"] == "1"
