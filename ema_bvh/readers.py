"""One entry point for every EMA format: ``read_recording`` sniffs the content.

The extension is only a tie-breaker: a file is recognised by its first bytes
(EST_Track magic, Carstens ``AG50xDATA_V`` header, BVH ``HIERARCHY``, NDI
Wave ``AudioTime`` header) and, for the headerless Carstens AG500 files, by a
size that is a whole number of records.
"""

from __future__ import annotations

import os
from pathlib import Path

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


def sniff_format(path: str | os.PathLike) -> str:
    """Name of the format of ``path`` (a key of :data:`FORMATS`), from its content."""
    p = Path(path)
    try:
        size = p.stat().st_size
        with open(p, "rb") as fh:
            head = fh.read(65536)
    except FileNotFoundError:
        raise EmaFormatError(p, "no such file") from None
    except IsADirectoryError:
        raise EmaFormatError(p, "is a directory, expected an EMA file") from None
    except OSError as exc:
        raise EmaFormatError(p, f"cannot be read: {exc.strerror or exc}") from None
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

    suffix = p.suffix.lower()
    if _looks_like_text(head):
        first = text_head.split(b"\n", 1)[0]
        n_numeric = _numeric_columns(first)
        if first.startswith(b"Ch1_") or (n_numeric > 0 and n_numeric % 7 == 0):
            return "carstens-text"
        raise EmaFormatError(
            p,
            "text file in no known EMA layout: expected an EST_Track header ('EST_File Track'), "
            "a BVH 'HIERARCHY', an NDI Wave 'AudioTime' header or a Carstens text table "
            "with 7 columns per channel",
            line=1,
        )
    if suffix == ".amp" and size % _AG500_AMP_RECORD == 0:
        return "ag500-amp"
    if size % _AG500_POS_RECORD == 0 and suffix != ".amp":
        return "ag500-pos"
    if suffix == ".pos":
        raise EmaFormatError(
            p,
            f"headerless AG500 .pos must be a whole number of {_AG500_POS_RECORD}-byte frames "
            f"(12 channels x 7 float32); size {size} leaves {size % _AG500_POS_RECORD} bytes over",
            offset=size - size % _AG500_POS_RECORD,
        )
    raise EmaFormatError(
        p,
        "unrecognised format: expected EST_Track (.ema), Carstens .pos/.amp, NDI Wave .tsv or BVH",
        offset=0,
    )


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

        track = read_est_track(p)
        rec = est_to_recording(track, layout=layout, units=units, path=p, **options)
        rec.meta.setdefault("name", p.stem)
        return rec

    if layout is not None:
        raise EmaFormatError(p, f"layout= applies to EST_Track files only; this file is {FORMATS[fmt]}")

    if fmt in ("ag50x-pos", "ag500-pos"):
        from .carstens import read_pos

        rec = read_pos(p, **options)
    elif fmt == "carstens-text":
        from .carstens import read_carstens_text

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
    return solve_amplitude_file(p, **options)
