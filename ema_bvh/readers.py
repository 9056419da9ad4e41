"""One entry point for every EMA format: ``read_recording`` sniffs the content.

The extension is only a tie-breaker: a file is recognised by its first bytes
(EST_Track magic, Carstens ``AG50xDATA_V`` header, BVH ``HIERARCHY``, NDI
Wave ``AudioTime`` header, a Carstens text table) and, for the headerless
Carstens AG500 files, by a size that is a whole number of records *and*
values an articulograph can write.  Anything else (random bytes, WAV audio,
images, archives, MATLAB files …) is refused as "not a recognised EMA file",
saying what the content looks like.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ._files import read_head
from .content import describe_content
from .errors import EmaFormatError
from .recording import Recording

__all__ = ["read_recording", "sniff_format", "UNIT_MM", "FORMATS"]

#: Millimetres per unit for the unit names accepted by ``units=``.
UNIT_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "0.01mm": 0.01, "10um": 0.01, "um": 0.001}

#: Format names returned by :func:`sniff_format`, with a one-line description.
FORMATS = {
    "est": "Edinburgh Speech Tools EST_Track (.ema), ascii or binary",
    "ag50x-pos": "Carstens AG501/AG50x positions (.pos, AG50xDATA_V00n header)",
    "ag50x-amp": "Carstens AG501/AG50x raw amplitudes (.amp, AG50xDATA_V00n header)",
    "ag500-pos": "Carstens AG500 positions (.pos, headerless, 12 x 7 float32)",
    "ag500-amp": "Carstens AG500 raw amplitudes (.amp, headerless, 12 x 6 float32)",
    "carstens-text": "Carstens text export (.txt/.tsv, 7 columns per channel)",
    "ndi-tsv": "NDI Wave export (.tsv)",
    "bvh": "Biovision hierarchy (.bvh), multi-root or dummy-root",
    "mview-mat": "MVIEW/MAVIS MATLAB struct array NAME/SRATE/SIGNAL (.mat, v5/v7; v7.3 with h5py)",
}

_AG500_POS_RECORD = 12 * 7 * 4
_AG500_AMP_RECORD = 12 * 6 * 4
_SNIFF_BYTES = 65536
_EXPECTED = "expected EST_Track (.ema), Carstens .pos/.amp/.txt, NDI Wave .tsv or BVH"


def _not_recognised(path: Path, head: bytes, why: str = "", is_text: bool | None = None) -> EmaFormatError:
    looks = describe_content(head, is_text=is_text)
    return EmaFormatError(path, f"not a recognised EMA file: the content looks like {looks}"
                          f"{'; ' + why if why else ''} ({_EXPECTED})", offset=0)


def sniff_format(path: str | os.PathLike) -> str:
    """Name of the format of ``path`` (a key of :data:`FORMATS`), from its content.

    Raises :class:`EmaFormatError` for a missing, empty or non-regular file and
    for content in no supported format; the message then says what the
    content looks like (e.g. "a WAV audio file", "random or compressed data").
    """
    p = Path(path)
    head, size = read_head(p, _SNIFF_BYTES)
    if size == 0:
        raise EmaFormatError(p, "file is empty", offset=0)

    if head.startswith(b"EST_File"):
        return "est"
    if head.startswith(b"AG50xDATA_V"):
        return "ag50x-amp" if b"Calf_Channel_0" in head else "ag50x-pos"
    if head.startswith(b"MATLAB 5.0 MAT-file") or head[512:520] == b"\x89HDF\r\n\x1a\n":
        return "mview-mat"  # v5/v7 header text; v7.3 is HDF5 behind a 512-byte user block
    text_head = head.lstrip(b"\xef\xbb\xbf").lstrip()
    if text_head[:9].upper() == b"HIERARCHY":
        return "bvh"
    if text_head.startswith(b"AudioTime"):
        return "ndi-tsv"
    if _looks_like_text(head):
        first = text_head.split(b"\n", 1)[0]
        n_numeric = _numeric_columns(first)
        if first.startswith(b"Ch1_") or (n_numeric > 0 and n_numeric % 7 == 0):
            return "carstens-text"
        raise _not_recognised(p, head, "a text file must hold an EST_Track header ('EST_File Track'), a BVH "
                              "'HIERARCHY', an NDI Wave 'AudioTime' header or a Carstens table with 7 "
                              "columns per channel", is_text=True)
    return _sniff_headerless(p, head, size)


def _sniff_headerless(p: Path, head: bytes, size: int) -> str:
    """'ag500-amp' or 'ag500-pos' for a binary file without header whose first frames are plausible.

    The values decide, not a signature: the first bytes of an AG500 file are a float and may look
    like a 2- or 3-byte signature (gzip, JPEG) by chance.  Other files are refused, named by
    :func:`.content.describe_content`.
    """
    from .carstens import ag500_implausible, amplitudes_implausible

    if p.suffix.lower() == ".amp":
        record, shape, check, what, kind = _AG500_AMP_RECORD, (12, 6), amplitudes_implausible, "ag500-amp", ".amp"
    else:
        record, shape, check, what, kind = _AG500_POS_RECORD, (12, 7), ag500_implausible, "ag500-pos", ".pos"
    frames = np.frombuffer(head, dtype="<f4", count=len(head) // record * record // 4).reshape(-1, *shape)
    with np.errstate(invalid="ignore"):  # signalling NaNs
        found = check(frames.astype(np.float64)) if len(frames) else ("shorter than one frame", 0)
    if size % record:
        whole = (f"a headerless AG500 {kind} is a whole number of {record}-byte frames (12 channels x "
                 f"{shape[1]} float32), but {size} bytes leave {size % record} over")
        if found is None:  # plausible frames: a truncated AG500 file
            raise EmaFormatError(p, whole, offset=size - size % record)
        raise _not_recognised(p, head, whole)
    if found is not None:
        why, offset = found
        raise EmaFormatError(p, f"not a recognised EMA file: the content looks like "
                             f"{describe_content(head, is_text=False)}; read as a headerless AG500 file "
                             f"(the only format without a header), {why}", offset=offset)
    return what


def _looks_like_text(head: bytes) -> bool:
    if not head or b"\0" in head:
        return False
    try:
        head.decode("utf-8")
    except UnicodeDecodeError as exc:
        # a multi-byte character cut at the end of the sniffed block is still text
        if exc.start < len(head) - 4:
            return False
    printable = sum(32 <= b < 127 or b in (9, 10, 13) for b in head[:4096])
    return printable >= 0.98 * min(len(head), 4096)


def _numeric_columns(line: bytes) -> int:
    fields = line.split()
    try:
        [float(f) for f in fields]
    except ValueError:
        return 0
    return len(fields)


def read_recording(
    path: str | os.PathLike,
    layout: str | None = None,
    units: str | None = None,
    **options,
) -> Recording:
    """Read any supported EMA file into a :class:`Recording` (mm, canonical axes).

    ``layout`` names a channel layout for EST files ("mngu0", "mocha", "artk",
    "generic" or a TOML mapping file); ``units`` overrides the unit the file or
    layout implies ("mm", "cm", "m", "0.01mm").  Further keyword options go to
    the format's reader (e.g. ``rms_max=`` for Carstens files, ``up=`` for BVH).
    Every failure raises :class:`EmaFormatError` naming the file and the place.
    """
    p = Path(path)
    fmt = sniff_format(p)
    if units is not None and units not in UNIT_MM:
        raise EmaFormatError(p, f"unknown unit {units!r}; expected one of {sorted(UNIT_MM)}")

    if fmt == "est":
        from .est import read_est_track
        from .layouts import est_to_recording

        track = read_est_track(p, records=True)  # float32 records, converted once by the layout mapping
        rec = est_to_recording(track, layout=layout, units=units, path=p, **options)
        rec.meta.setdefault("name", p.stem)
        return rec

    if layout is not None:
        raise EmaFormatError(p, f"layout= applies to EST_Track files only; this file is {FORMATS[fmt]}")

    if fmt in ("ag50x-pos", "ag500-pos"):
        from .carstens import read_pos

        options.setdefault("check_values", True)
        rec = read_pos(p, **options)
    elif fmt == "carstens-text":
        from .carstens_text import read_carstens_text

        rec = read_carstens_text(p, **options)
    elif fmt == "ndi-tsv":
        from .ndi import read_ndi_tsv

        rec = read_ndi_tsv(p, **options)
    elif fmt == "bvh":
        from .bvh import read_bvh

        rec = read_bvh(p, **options)
    elif fmt == "mview-mat":
        from .mview import read_mview

        rec = read_mview(p, **options)
    elif fmt in ("ag500-amp", "ag50x-amp"):
        rec = _solve_amplitude_file(p, fmt, **options)
    else:  # pragma: no cover - sniff_format only returns known names
        raise EmaFormatError(p, f"no reader for format {fmt}")

    rec.meta.setdefault("path", str(p))
    rec.meta.setdefault("name", p.stem)
    if units is not None:
        native = rec.meta.get("units", "mm")
        factor = UNIT_MM[units] / UNIT_MM.get(native, 1.0)
        if factor != 1.0:
            rec = rec.replace(positions=rec.positions * factor)
            rec.meta["units"] = units
    return rec


def _solve_amplitude_file(p: Path, fmt: str, **options) -> Recording:
    try:
        from .solver import solve_amplitude_file
    except ImportError:
        raise EmaFormatError(
            p,
            f"{FORMATS[fmt]}: this file holds raw transmitter amplitudes, not positions; "
            "convert it to .pos with the Carstens software (calcpos) first",
        ) from None
    options.setdefault("check_values", True)
    return solve_amplitude_file(p, **options)
