"""Label readers (xwaves, HTK, plain ``start end label``, Praat TextGrid) and companion-file search."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from ema_rig.ema_bvh.errors import EmaFormatError
from ema_rig.ema_bvh.labels import Label, candidate_stems, find_companion, read_labels, read_tiers

# (xmin, xmax, text) of the interval tier and (time, mark) of the point tier used by the TextGrid tests
INTERVALS = [(0.0, 0.31, ""), (0.31, 0.52, "ʃ"), (0.52, 0.9, 'say "hi"'), (0.9, 1.25, "")]
POINTS = [(0.4, "burst"), (1.0, "H*")]


def _q(s: str) -> str:
    return '"' + s.replace('"', '""') + '"'


def textgrid_long() -> str:
    lines = ['File type = "ooTextFile"', 'Object class = "TextGrid"', "", "xmin = 0 ", "xmax = 1.25 ",
             "tiers? <exists> ", "size = 2 ", "item []: ", "    item [1]:", '        class = "IntervalTier" ',
             '        name = "phones" ', "        xmin = 0 ", "        xmax = 1.25 ",
             f"        intervals: size = {len(INTERVALS)} "]
    for i, (a, b, t) in enumerate(INTERVALS, 1):
        lines += [f"        intervals [{i}]:", f"            xmin = {a} ", f"            xmax = {b} ",
                  f"            text = {_q(t)} "]
    lines += ["    item [2]:", '        class = "TextTier" ', '        name = "tones" ', "        xmin = 0 ",
              "        xmax = 1.25 ", f"        points: size = {len(POINTS)} "]
    for i, (t, m) in enumerate(POINTS, 1):
        lines += [f"        points [{i}]:", f"            number = {t} ", f"            mark = {_q(m)} "]
    return "\n".join(lines) + "\n"


def textgrid_short() -> str:
    lines = ['File type = "ooTextFile"', 'Object class = "TextGrid"', "", "0", "1.25", "<exists>", "2",
             '"IntervalTier"', '"phones"', "0", "1.25", str(len(INTERVALS))]
    for a, b, t in INTERVALS:
        lines += [str(a), str(b), _q(t)]
    lines += ['"TextTier"', '"tones"', "0", "1.25", str(len(POINTS))]
    for t, m in POINTS:
        lines += [str(t), _q(m)]
    return "\r\n".join(lines) + "\r\n"  # Praat on Windows: CRLF


def test_mocha_lab(shared_data):
    labels = read_labels(shared_data / "mocha" / "fsew0_001.lab")
    assert len(labels) == 18
    assert labels[0] == Label(0.0, 0.25, "sil")
    assert labels[-1].text == "sil" and labels[-1].end_s == pytest.approx(2.2)
    assert [lab.text for lab in labels[1:4]] == ["breath", "sil", "dh"]
    # contiguous segmentation
    assert all(a.end_s == pytest.approx(b.start_s) for a, b in itertools.pairwise(labels))


@pytest.mark.parametrize("encoding", ["utf-8", "utf-8-sig", "utf-16", "utf-16-be-bom", "utf-16-le-nobom"])
@pytest.mark.parametrize("form", ["long", "short"])
def test_textgrid_forms_and_encodings(tmp_path, form, encoding):
    text = textgrid_long() if form == "long" else textgrid_short()
    if encoding == "utf-16-be-bom":
        data = b"\xfe\xff" + text.encode("utf-16-be")
    elif encoding == "utf-16-le-nobom":
        data = text.encode("utf-16-le")
    else:
        data = text.encode(encoding)  # "utf-16" writes a BOM, as Praat does
    path = tmp_path / f"x_{form}.TextGrid"
    path.write_bytes(data)

    labels = read_labels(path)  # default: first interval tier, blank intervals dropped
    assert labels == [Label(a, b, t) for a, b, t in INTERVALS if t]
    assert labels[1].text == 'say "hi"'
    assert read_labels(path, keep_empty=True) == [Label(*iv) for iv in INTERVALS]
    assert read_labels(path, tier="phones") == read_labels(path, tier=0)
    points = read_labels(path, tier="tones")
    assert points == [Label(t, t, m) for t, m in POINTS]
    assert read_labels(path, tier=1) == read_labels(path, tier=-1) == points
    tiers = read_tiers(path)
    assert [(t.name, t.kind) for t in tiers] == [("phones", "interval"), ("tones", "point")]


def test_textgrid_default_tier_skips_point_tiers(tmp_path):
    text = textgrid_short().replace('"IntervalTier"\r\n"phones"', '"IntervalTier"\r\n"words"')
    # put the point tier first: swap by rebuilding with the TextTier block in front
    head, rest = text.split('"IntervalTier"', 1)
    interval_block, point_block = rest.split('"TextTier"', 1)
    swapped = head + '"TextTier"' + point_block.rstrip("\r\n") + "\r\n" + '"IntervalTier"' + interval_block
    path = tmp_path / "swapped.TextGrid"
    path.write_text(swapped, encoding="utf-8")
    assert [t.kind for t in read_tiers(path)] == ["point", "interval"]
    assert read_labels(path)[0].text == "ʃ"
    with pytest.raises(EmaFormatError, match=r"no tier named 'phones'.*'tones', 'words'"):
        read_labels(path, tier="phones")
    with pytest.raises(EmaFormatError, match="no tier 5"):
        read_labels(path, tier=5)


def test_htk_100ns(tmp_path):
    path = tmp_path / "a.lab"
    path.write_text("0 1230000 sil\n1230000 2500000 ah -123.5\n2500000 4100000 t\n///\n0 4100000 word\n")
    labels = read_labels(path)
    assert [lab.text for lab in labels] == ["sil", "ah", "t"]  # score dropped, second alternative ignored
    np.testing.assert_allclose([(lab.start_s, lab.end_s) for lab in labels],
                               [(0, 0.123), (0.123, 0.25), (0.25, 0.41)], rtol=0, atol=1e-12)


def test_small_integers_are_seconds_unless_forced(tmp_path):
    path = tmp_path / "b.lab"
    path.write_text("0 1 one two\n1 3 three\n")
    assert read_labels(path) == [Label(0.0, 1.0, "one two"), Label(1.0, 3.0, "three")]
    forced = read_labels(path, time_unit="100ns")
    assert forced[1].end_s == pytest.approx(3e-7) and forced[0].text == "one"


def test_xwaves(tmp_path):
    path = tmp_path / "c.lab"
    path.write_text("signal c\ntype 0\ncolor 121\ncomment created by hand\nfont -misc-*\nseparator ;\n"
                    "nfields 1\n#\n    0.250000  121 sil\n    0.300000  121 dh\n\n    0.420000  121 i ;x\n"
                    "    0.500000  121\n", encoding="latin-1")
    labels = read_labels(path, keep_empty=True)
    assert labels == [Label(0.0, 0.25, "sil"), Label(0.25, 0.3, "dh"), Label(0.3, 0.42, "i ;x"),
                      Label(0.42, 0.5, "")]
    assert len(read_labels(path)) == 3


def test_cp1252_fallback(tmp_path):
    path = tmp_path / "d.lab"
    path.write_bytes("0 0.5 caf\u00e9\n".encode("cp1252"))
    assert read_labels(path)[0].text == "café"


GARBAGE = {
    "empty": b"",
    "blank": b"\n \n\t\n",
    "binary": bytes(range(256)) * 4,
    "nul text": b"0 0.5 a\x00b\n",
    "end before start": b"0 0.5 a\n0.9 0.6 b\n",
    "not numbers": b"hello world\nfoo bar baz\n",
    "one column": b"0.5\n",
    "nan time": b"0 nan a\n",
    "underscore number": b"0 1_0 a\n",
    "huge digits": b"0 " + b"9" * 5000 + b" a\n",
    "mlf": b'#!MLF!#\n"*/a.lab"\n0 100 a\n.\n',
    "xwaves decreasing": b"#\n0.5 121 a\n0.4 121 b\n",
    "xwaves bad colour": b"#\n0.5 red a\n",
    "xwaves no body": b"signal x\n#\n",
    "praat binary": b"ooBinaryFile\x08TextGrid" + bytes(40),
    "wrong class": b'File type = "ooTextFile"\nObject class = "Pitch 1"\n0\n1\n',
    "unterminated string": b'File type = "ooTextFile"\nObject class = "TextGrid\n0\n1\n',
    "huge tier count": b'File type = "ooTextFile"\nObject class = "TextGrid"\n0\n1\n<exists>\n99999999\n',
    "bad tier class": b'File type = "ooTextFile"\nObject class = "TextGrid"\n0\n1\n<exists>\n1\n"Foo"\n"x"\n0\n1\n0\n',
    "chronological": b'"Praat chronological TextGrid text file"\n0 1 ! Time domain.\n',
}


@pytest.mark.parametrize("name", sorted(GARBAGE))
def test_garbage_raises_ema_format_error(tmp_path, name):
    path = tmp_path / "g.lab"
    path.write_bytes(GARBAGE[name])
    with pytest.raises(EmaFormatError) as info:
        read_labels(path)
    assert str(path) in str(info.value)


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(EmaFormatError, match="no such file"):
        read_labels(tmp_path / "nope.lab")
    with pytest.raises(EmaFormatError, match="directory"):
        read_labels(tmp_path)


def test_error_names_the_line(tmp_path):
    path = tmp_path / "e.lab"
    path.write_text("0 0.1 a\n0.1 0.2 b\n\n0.2 x c\n")
    with pytest.raises(EmaFormatError) as info:
        read_labels(path)
    assert info.value.line == 4
    tg = tmp_path / "e.TextGrid"
    tg.write_text(textgrid_long().replace("xmax = 0.52 ", "xmax = abc "))
    with pytest.raises(EmaFormatError) as info:
        read_labels(tg)
    assert info.value.line == textgrid_long().split("\n").index("            xmax = 0.52 ") + 1


@pytest.mark.parametrize("form", ["long", "short"])
def test_mutated_textgrids_raise_only_ema_format_error(tmp_path, form):
    data = (textgrid_long() if form == "long" else textgrid_short()).encode("utf-16")
    rng = np.random.default_rng(7)
    path = tmp_path / "m.TextGrid"
    blobs = [data[:cut] for cut in range(0, len(data), 7)]
    for _ in range(60):
        buf = bytearray(data)
        for pos in rng.integers(0, len(buf), size=3):
            buf[pos] = int(rng.integers(0, 256))
        blobs.append(bytes(buf))
    failures = 0
    for blob in blobs:
        path.write_bytes(blob)
        try:
            read_tiers(path)
        except EmaFormatError:
            failures += 1
    assert failures > len(blobs) // 2  # most truncations are errors, and nothing else escaped


def test_candidate_stems():
    assert candidate_stems("fsew0_001_reconstructed_binary") == [
        "fsew0_001_reconstructed_binary", "fsew0_001_reconstructed", "fsew0_001"]
    assert candidate_stems("mngu0_s1_0001") == ["mngu0_s1_0001"]
    assert candidate_stems("0023-filtered.v2") == ["0023-filtered.v2"]
    assert candidate_stems("0023-filtered.final") == ["0023-filtered.final", "0023-filtered", "0023"]


def test_find_companion(tmp_path):
    ema_dir = tmp_path / "ema"
    ema_dir.mkdir()
    ema = ema_dir / "spk_001_reconstructed_binary.ema"
    ema.write_bytes(b"x")
    assert find_companion(ema) is None
    (ema_dir / "spk_001.wav").write_bytes(b"w")
    assert find_companion(ema) == ema_dir / "spk_001.wav"
    (ema_dir / "spk_001_reconstructed.WAV").write_bytes(b"w")  # more specific stem wins, upper-case suffix
    assert find_companion(ema) == ema_dir / "spk_001_reconstructed.WAV"
    # labels in a sibling folder, TextGrid found when no .lab exists
    (tmp_path / "TextGrid").mkdir()
    (tmp_path / "TextGrid" / "spk_001.TextGrid").write_text("x")
    assert find_companion(ema, (".lab", ".TextGrid")) == tmp_path / "TextGrid" / "spk_001.TextGrid"
    (tmp_path / "lab").mkdir()
    (tmp_path / "lab" / "spk_001.lab").write_text("x")
    assert find_companion(ema, (".lab", ".TextGrid")) == tmp_path / "lab" / "spk_001.lab"
    # explicit folders, and never the file itself
    (tmp_path / "snd").mkdir()
    (tmp_path / "snd" / "spk_001_reconstructed_binary.wav").write_bytes(b"w")
    # the most specific stem wins over the folder order
    assert find_companion(ema, search_dirs=["../snd"]) == tmp_path / "snd" / "spk_001_reconstructed_binary.wav"
    assert find_companion(ema, search_dirs=[]) == ema_dir / "spk_001_reconstructed.WAV"
    assert find_companion(ema_dir / "spk_001.ema", search_dirs=["../snd"]) == ema_dir / "spk_001.wav"
    assert find_companion(ema, (".ema",)) is None
    # an utterance number is never stripped
    other = ema_dir / "spk_002.ema"
    other.write_bytes(b"x")
    (ema_dir / "spk.wav").write_bytes(b"w")
    assert find_companion(other) is None


def test_find_companion_mocha(shared_data):
    mocha = shared_data / "mocha"
    for name in ("fsew0_001_reconstructed_binary.ema", "fsew0_001_mochalayout_LE.ema"):
        assert find_companion(mocha / name) == mocha / "fsew0_001.wav"
        lab = find_companion(mocha / name, (".lab", ".TextGrid"))
        assert lab == mocha / "fsew0_001.lab"
        assert len(read_labels(lab)) == 18
