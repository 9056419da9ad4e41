"""What a file that is not an EMA recording looks like, for "not a recognised EMA file" messages.

:func:`known_kind` names files of other kinds by their signature (audio,
images, archives, compressed data, MATLAB, HDF5, NumPy, documents,
executables); :func:`describe_content` falls back to a guess from the bytes
(text, zeros, random or compressed data, other binary data).  Neither opens a
file: both look at its first bytes only.
"""

from __future__ import annotations

import math
from collections import Counter

__all__ = ["describe_content", "known_kind"]

#: (offset, signature, description), checked in order.
_SIGNATURES: tuple[tuple[int, bytes, str], ...] = (
    (0, b"MATLAB ", "a MATLAB MAT-file"),  # v5 and v7.3 (HDF5 with a MATLAB text block) alike
    (0, b"\x89HDF\r\n\x1a\n", "an HDF5 file"),
    (512, b"\x89HDF\r\n\x1a\n", "an HDF5 file"),
    (0, b"\x93NUMPY", "a NumPy .npy array"),
    (0, b"\x89PNG\r\n\x1a\n", "a PNG image"),
    (0, b"\xff\xd8\xff", "a JPEG image"),
    (0, b"GIF87a", "a GIF image"),
    (0, b"GIF89a", "a GIF image"),
    (0, b"II*\x00", "a TIFF image"),
    (0, b"MM\x00*", "a TIFF image"),
    (0, b"fLaC", "a FLAC audio file"),
    (0, b"OggS", "an Ogg audio or video file"),
    (0, b"ID3", "an MP3 audio file"),
    (4, b"ftyp", "an MP4/QuickTime audio or video file"),
    (0, b"PK\x03\x04", "a zip archive (or a file built on zip: .docx, .xlsx, .npz, .whl …)"),
    (0, b"PK\x05\x06", "an empty zip archive"),
    (0, b"\x1f\x8b", "gzip-compressed data"),
    (0, b"BZh", "bzip2-compressed data"),
    (0, b"\xfd7zXZ\x00", "xz-compressed data"),
    (0, b"\x28\xb5\x2f\xfd", "zstd-compressed data"),
    (0, b"7z\xbc\xaf\x27\x1c", "a 7-Zip archive"),
    (0, b"Rar!\x1a\x07", "a RAR archive"),
    (257, b"ustar", "a tar archive"),
    (0, b"%PDF", "a PDF document"),
    (0, b"\xd0\xcf\x11\xe0\xa1\xb1\x1a\xe1", "a Microsoft Office (OLE) document"),
    (0, b"SQLite format 3\x00", "an SQLite database"),
    (0, b"BLENDER", "a Blender .blend file"),
    (0, b"glTF", "a binary glTF (.glb) model"),
    (0, b"\x7fELF", "an ELF executable or library"),
)
_RIFF = {b"WAVE": "a WAV audio file", b"AVI ": "an AVI video", b"WEBP": "a WebP image"}
_FORM = {b"AIFF": "an AIFF audio file", b"AIFC": "an AIFF-C audio file"}
_TEXT_KINDS = ((b"ply", "a PLY mesh (text)"), (b"solid ", "an STL mesh (text)"), (b"<?xml", "XML text"),
               (b"<!doctype html", "an HTML page"), (b"<html", "an HTML page"), (b"{", "JSON text"),
               (b"#!", "a script"))


def known_kind(head: bytes) -> str | None:
    """Description of a file of a known non-EMA kind from its first bytes, else None."""
    if head[:4] in (b"RIFF", b"RIFX") and head[8:12] in _RIFF:
        return _RIFF[head[8:12]]
    if head[:4] == b"FORM" and head[8:12] in _FORM:
        return _FORM[head[8:12]]
    if head[:2] == b"MZ" and b"PE\x00\x00" in head[:1024]:
        return "a Windows executable"
    for offset, signature, description in _SIGNATURES:
        if head[offset:offset + len(signature)] == signature:
            return description
    return None


def _entropy(sample: bytes) -> float:
    """Shannon entropy of the byte values of ``sample``, in bits per byte (0 … 8)."""
    n = len(sample)
    return -sum(k / n * math.log2(k / n) for k in Counter(sample).values()) if n else 0.0


def describe_content(head: bytes, *, is_text: bool | None = None) -> str:
    """A short phrase for what ``head`` (a file's first bytes) looks like, e.g. "a WAV audio file".

    ``is_text`` is the caller's verdict on whether the bytes are text, when it
    has one; otherwise printable ASCII/UTF-8 without NUL bytes counts as text.
    """
    kind = known_kind(head)
    if kind is not None:
        return kind
    if not head:
        return "an empty file"
    if is_text is None:
        is_text = b"\0" not in head and sum(32 <= b < 127 or b in (9, 10, 13) for b in head[:4096]) \
            >= 0.98 * min(len(head), 4096)
    if is_text:
        lowered = head.lstrip(b"\xef\xbb\xbf \t\r\n").lower()
        for start, description in _TEXT_KINDS:
            if lowered.startswith(start):
                return description
        return "text in no known EMA layout"
    sample = head[:65536]
    if not sample.strip(b"\0"):
        return "zero bytes only"
    if len(sample) >= 1024 and _entropy(sample) > 7.5:
        return "random or compressed data"
    return "binary data of no known kind"
