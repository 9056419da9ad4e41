"""Segment labels (xwaves/ESPS ``.lab``, HTK ``.lab``, ``start end label`` text, Praat TextGrid).

:func:`read_labels` sniffs the format from the content and returns
:class:`Label` records in seconds; :func:`find_companion` finds the audio or
label file that belongs to an EMA file by its name.  Every failure on bad input
is an :class:`~.errors.EmaFormatError` naming the file and the line.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
from collections.abc import Iterable, Sequence
from pathlib import Path

from ._files import input_error
from .errors import EmaFormatError, SettingsError

__all__ = ["HTK_MIN_UNITS", "LABEL_SUFFIXES", "Label", "Tier", "candidate_stems", "find_companion",
           "read_labels", "read_tiers"]

#: Suffixes tried, in this order, when looking for the label file of a recording.
LABEL_SUFFIXES = (".lab", ".TextGrid")
#: An HTK time of this many units or more is read as 100 ns (1 ms); in seconds it would be 2.8 h.
HTK_MIN_UNITS = 10_000
MAX_LABEL_FILE = 256 << 20  # bytes; a label file this large is not a label file

_NUM = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")
_INT = re.compile(r"[-+]?\d{1,18}")
_CONTROL = re.compile(r"[\x00-\x08\x0b-\x0c\x0e-\x1f\x7f]")
_TG_TOKEN = re.compile(
    r"""(?P<ws>\s+)
      | (?P<str>"(?:[^"]|"")*")
      | (?P<flag><[A-Za-z]+>)
      | (?P<num>[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)(?![\w.])
      | (?P<bracket>\[[^\]\n]*\])
      | (?P<comment>![^\n]*)
      | (?P<word>[A-Za-z_][\w?]*)
      | (?P<punct>[=:])""",
    re.X,
)


@dataclasses.dataclass(frozen=True)
class Label:
    """One labelled segment: start and end in seconds (equal for a point label) and its text."""

    start_s: float
    end_s: float
    text: str


@dataclasses.dataclass(frozen=True)
class Tier:
    """One tier of a label file: ``kind`` is ``"interval"`` or ``"point"``."""

    name: str
    kind: str
    labels: tuple[Label, ...]


def read_labels(
    path: str | os.PathLike,
    tier: str | int | None = None,
    *,
    keep_empty: bool = False,
    time_unit: str | None = None,
) -> list[Label]:
    """Labels of ``path`` in file order, times in seconds.

    ``tier`` selects a TextGrid tier by name or 0-based index (default: the
    first interval tier, else the first tier).  Labels whose text is blank
    (Praat's unlabelled gaps) are dropped unless ``keep_empty``.  ``time_unit``
    (``"s"`` or ``"100ns"``) overrides the unit detection of HTK-style files.
    """
    tiers = read_tiers(path, time_unit=time_unit)
    chosen = _select_tier(Path(path), tiers, tier)
    return [lab for lab in chosen.labels if keep_empty or lab.text.strip()]


def read_tiers(path: str | os.PathLike, *, time_unit: str | None = None) -> list[Tier]:
    """All tiers of a label file (a ``.lab`` file has one, named after its format)."""
    p = Path(path)
    text = _read_text(p)
    head = text.lstrip()[:400]
    if head.startswith('"Praat chronological TextGrid') or "chronological" in head.split("\n", 1)[0]:
        raise EmaFormatError(p, "Praat chronological TextGrids are not supported; save as a text TextGrid",
                             line=1)
    if head.startswith("File type") or head.startswith('"ooTextFile'):
        return _parse_textgrid(p, text)
    lines = text.split("\n")
    first = next((i for i, ln in enumerate(lines) if ln.strip()), None)
    if first is None:
        raise EmaFormatError(p, "no labels: the file holds only blank lines", line=1)
    if lines[first].strip() == "#!MLF!#":
        raise EmaFormatError(p, "HTK master label files (#!MLF!#) are not supported; split them per utterance",
                             line=first + 1)
    hash_line = next((i for i, ln in enumerate(lines) if ln.strip() == "#"), None)
    if hash_line is not None:
        return [Tier("xwaves", "interval", tuple(_parse_xwaves(p, lines, hash_line)))]
    return [Tier("lab", "interval", tuple(_parse_columns(p, lines, time_unit)))]


def _select_tier(p: Path, tiers: Sequence[Tier], tier: str | int | None) -> Tier:
    if not tiers:
        raise EmaFormatError(p, "the file holds no tiers")
    if tier is None:
        return next((t for t in tiers if t.kind == "interval"), tiers[0])
    if isinstance(tier, int) and not isinstance(tier, bool):
        if not -len(tiers) <= tier < len(tiers):
            raise EmaFormatError(p, f"no tier {tier}: the file has {len(tiers)} tier(s)")
        return tiers[tier]
    for t in tiers:
        if t.name == tier:
            return t
    names = ", ".join(repr(t.name) for t in tiers)
    raise EmaFormatError(p, f"no tier named {tier!r}; tiers: {names}")


def _read_text(p: Path) -> str:
    """Decode a label file: UTF-8 / UTF-16 (BOM or NUL pattern), else cp1252; refuse binary data."""
    try:
        size = p.stat().st_size
        if size > MAX_LABEL_FILE:
            raise EmaFormatError(p, f"{size} bytes is too large for a label file")
        data = p.read_bytes()
    except OSError as exc:
        raise input_error(p, exc, "a label file") from None
    if not data.strip():
        raise EmaFormatError(p, "file is empty, expected labels", offset=0)
    if data.startswith(b"ooBinaryFile"):
        raise EmaFormatError(p, "binary Praat files are not supported; save the TextGrid as text", offset=0)
    bom = 0
    if data[:2] in (b"\xff\xfe", b"\xfe\xff"):
        encoding, bom = ("utf-16-le" if data[:2] == b"\xff\xfe" else "utf-16-be"), 2
    elif data[:3] == b"\xef\xbb\xbf":
        encoding, bom = "utf-8", 3
    elif b"\x00" in data[:4096] and len(data) % 2 == 0 and data[1:4096:2].count(0) > 0.9 * len(data[1:4096:2]):
        encoding = "utf-16-le"
    elif b"\x00" in data[:4096] and len(data) % 2 == 0 and data[0:4096:2].count(0) > 0.9 * len(data[0:4096:2]):
        encoding = "utf-16-be"
    else:
        encoding = "utf-8"
    body = data[bom:]
    try:
        text = body.decode(encoding)
    except UnicodeDecodeError as exc:
        if encoding != "utf-8":
            raise EmaFormatError(p, f"invalid {encoding.upper()} text", offset=bom + exc.start) from None
        try:
            text = body.decode("cp1252")
        except UnicodeDecodeError as exc2:
            raise EmaFormatError(p, "binary data, expected UTF-8, UTF-16 or cp1252 text",
                                 offset=bom + exc2.start, line=body.count(b"\n", 0, exc2.start) + 1) from None
    bad = _CONTROL.search(text)
    if bad:
        raise EmaFormatError(p, f"control character {bad.group()!r} in text: binary data, not a label file",
                             line=text.count("\n", 0, bad.start()) + 1)
    return text


def _number(p: Path, token: str, line: int, what: str) -> float:
    if not _NUM.fullmatch(token):
        raise EmaFormatError(p, f"expected {what} (a number), found {token[:40]!r}", line=line)
    value = float(token)
    if not math.isfinite(value):
        raise EmaFormatError(p, f"{what} {token[:40]!r} is out of range", line=line)
    return value


def _parse_xwaves(p: Path, lines: list[str], hash_line: int) -> list[Label]:
    """xwaves/ESPS body after the ``#`` line: ``end_time colour label``; a label starts where the previous ends."""
    labels: list[Label] = []
    prev_end: float | None = None
    for i in range(hash_line + 1, len(lines)):
        parts = lines[i].split(None, 2)
        if not parts:
            continue
        end = _number(p, parts[0], i + 1, "an end time in seconds")
        if len(parts) > 1 and not _INT.fullmatch(parts[1]):
            raise EmaFormatError(p, f"expected 'end_time colour label' with an integer colour, "
                                    f"found {parts[1][:40]!r}", line=i + 1)
        start = (0.0 if end >= 0 else end) if prev_end is None else prev_end
        if end < start:
            raise EmaFormatError(p, f"end time {end} s is before the previous label's end {start} s", line=i + 1)
        labels.append(Label(start, end, parts[2].strip() if len(parts) > 2 else ""))
        prev_end = end
    if not labels:
        raise EmaFormatError(p, "no label lines after the '#' header end", line=hash_line + 1)
    return labels


def _parse_columns(p: Path, lines: list[str], time_unit: str | None) -> list[Label]:
    """``start end label`` lines, seconds or HTK 100 ns integers (see :data:`HTK_MIN_UNITS`)."""
    if time_unit not in (None, "s", "100ns"):
        raise SettingsError(f"time_unit must be 's', '100ns' or None, got {time_unit!r}")
    rows: list[tuple[int, str, str, str]] = []
    for i, ln in enumerate(lines):
        stripped = ln.strip()
        if not stripped:
            continue
        if stripped == "///":  # HTK alternative transcriptions: keep the first
            break
        parts = stripped.split(None, 2)
        if len(parts) < 2 or not (_NUM.fullmatch(parts[0]) and _NUM.fullmatch(parts[1])):
            raise EmaFormatError(p, f"expected 'start end label' (TextGrid, xwaves or HTK labels), "
                                    f"found {stripped[:60]!r}", line=i + 1)
        rows.append((i + 1, parts[0], parts[1], parts[2] if len(parts) > 2 else ""))
    integers = all(_INT.fullmatch(a) and _INT.fullmatch(b) for _, a, b, _t in rows)
    if time_unit is None:
        big = integers and max(max(abs(int(a)), abs(int(b))) for _, a, b, _t in rows) >= HTK_MIN_UNITS
        time_unit = "100ns" if big else "s"
    scale = 1e-7 if time_unit == "100ns" else 1.0
    labels = []
    for line, a, b, rest in rows:
        start = _number(p, a, line, "a start time") * scale
        end = _number(p, b, line, "an end time") * scale
        if end < start:
            raise EmaFormatError(p, f"end time {end} s is before start time {start} s", line=line)
        # HTK: the name is one word, followed by optional scores; plain files: the rest of the line
        text = (rest.split() or [""])[0] if time_unit == "100ns" else rest.strip()
        labels.append(Label(start, end, text))
    return labels


class _Tokens:
    """The value tokens (strings, numbers, ``<flags>``) of a Praat text file, long or short format."""

    def __init__(self, p: Path, text: str) -> None:
        self.p, self.text, self.items, self.k = p, text, [], 0
        pos, n, after_equals = 0, len(text), False
        while pos < n:
            m = _TG_TOKEN.match(text, pos)
            if m is None:
                what = "unterminated string" if text[pos] == '"' else f"unexpected character {text[pos]!r}"
                raise EmaFormatError(p, f"{what} in TextGrid", line=text.count("\n", 0, pos) + 1)
            kind = m.lastgroup
            # a word right after "=" stands where a value belongs (``xmax = abc``): keep it to report it
            if kind in ("str", "num", "flag") or (kind == "word" and after_equals):
                self.items.append((kind, m.group(), pos))
            if kind != "ws":
                after_equals = kind == "punct" and m.group() == "="
            pos = m.end()

    def line(self) -> int:
        pos = self.items[self.k][2] if self.k < len(self.items) else len(self.text)
        return self.text.count("\n", 0, pos) + 1

    def remaining(self) -> int:
        return len(self.items) - self.k

    def take(self, kind: str, what: str) -> str:
        if self.k >= len(self.items):
            raise EmaFormatError(self.p, f"TextGrid ends early: expected {what}", line=self.line())
        got_kind, value, _ = self.items[self.k]
        if got_kind != kind:
            raise EmaFormatError(self.p, f"expected {what}, found {value[:40]!r}", line=self.line())
        self.k += 1
        return value[1:-1].replace('""', '"') if kind == "str" else value

    def number(self, what: str) -> float:
        line = self.line()
        return _number(self.p, self.take("num", what), line, what)

    def count(self, what: str, per_item: int) -> int:
        line, token = self.line(), self.take("num", what)
        if not _INT.fullmatch(token) or int(token) < 0:
            raise EmaFormatError(self.p, f"expected {what} (a whole number >= 0), found {token[:40]!r}", line=line)
        n = int(token)
        if n * per_item > self.remaining():
            raise EmaFormatError(self.p, f"{what} is {n} but the file holds at most "
                                         f"{self.remaining() // per_item}", line=line)
        return n


def _parse_textgrid(p: Path, text: str) -> list[Tier]:
    """Praat TextGrid, long ("ooTextFile") or short format: both are the same value sequence."""
    tok = _Tokens(p, text)
    file_type = tok.take("str", 'File type "ooTextFile"')
    if file_type not in ("ooTextFile", "ooTextFile short"):
        raise EmaFormatError(p, f'File type {file_type!r} is not "ooTextFile"', line=1)
    line = tok.line()
    if (cls := tok.take("str", 'Object class "TextGrid"')) != "TextGrid":
        raise EmaFormatError(p, f"Object class {cls!r}, expected 'TextGrid'", line=line)
    tok.number("xmin")
    tok.number("xmax")
    if tok.take("flag", "tiers? <exists> or <absent>") != "<exists>":
        return []
    tiers = []
    for _ in range(tok.count("number of tiers", 5)):
        line = tok.line()
        tier_class = tok.take("str", 'tier class "IntervalTier" or "TextTier"')
        if tier_class not in ("IntervalTier", "TextTier"):
            raise EmaFormatError(p, f"tier class {tier_class!r}, expected IntervalTier or TextTier", line=line)
        name = tok.take("str", "tier name")
        tok.number("tier xmin")
        tok.number("tier xmax")
        labels = []
        if tier_class == "IntervalTier":
            for _ in range(tok.count(f"interval count of tier {name!r}", 3)):
                line = tok.line()
                start, end = tok.number("interval xmin"), tok.number("interval xmax")
                if end < start:
                    raise EmaFormatError(p, f"interval xmax {end} is before xmin {start}", line=line)
                labels.append(Label(start, end, tok.take("str", "interval text")))
        else:
            for _ in range(tok.count(f"point count of tier {name!r}", 2)):
                t = tok.number("point time")
                labels.append(Label(t, t, tok.take("str", "point mark")))
        tiers.append(Tier(name, "interval" if tier_class == "IntervalTier" else "point", tuple(labels)))
    return tiers


# -- companion files --------------------------------------------------------------------------

#: folders beside the EMA file's folder that corpora use for each kind of companion file
_SIBLING_DIRS = {".wav": ("wav", "WAV", "audio"), ".lab": ("lab", "labels"),
                 ".textgrid": ("TextGrid", "textgrid", "TextGrids", "textgrids", "labels")}
_SPLIT = re.compile(r"[_.\-]")


def candidate_stems(stem: str) -> list[str]:
    """``stem`` and the stems left after dropping trailing all-letter parts (``_x``, ``-x``, ``.x``).

    ``fsew0_001_reconstructed_binary`` → itself, ``fsew0_001_reconstructed``, ``fsew0_001``; a part
    holding a digit (an utterance id such as ``001``) is never dropped.
    """
    stems = [stem]
    while True:
        seps = list(_SPLIT.finditer(stem))
        if not seps:
            break
        cut = seps[-1].start()
        tail = stem[cut + 1 :]
        if not tail.isalpha() or cut == 0:
            break
        stem = stem[:cut]
        stems.append(stem)
    return stems


def find_companion(
    ema_path: str | os.PathLike,
    suffixes: Sequence[str] = (".wav",),
    *,
    search_dirs: Iterable[str | os.PathLike] | None = None,
) -> Path | None:
    """The file that belongs to ``ema_path`` with one of ``suffixes`` (as given, lower or upper case), or None.

    Tried most specific first: each stem of :func:`candidate_stems`, in the EMA
    file's folder, then ``search_dirs`` (relative ones are taken from the EMA
    file's folder; default: sibling folders such as ``../wav``, ``../lab``),
    each suffix in the order given.  The EMA file itself is never returned.
    """
    ema = Path(ema_path)
    here = ema.parent
    if search_dirs is None:
        names = [n for s in suffixes for n in _SIBLING_DIRS.get(s.casefold(), (s.lstrip("."),))]
        dirs = [here, *(here.parent / n for n in dict.fromkeys(names) if (here.parent / n).is_dir())]
    else:
        dirs = [here, *(Path(os.path.normpath(here / Path(d))) for d in search_dirs)]
    own = ema.resolve()
    for stem in candidate_stems(ema.stem):
        for d in dirs:
            for s in suffixes:
                for ext in dict.fromkeys((s, s.lower(), s.upper())):
                    cand = d / (stem + ext)
                    if cand.is_file() and cand.resolve() != own:
                        return cand
    return None
