"""Minimal glTF 2.0 binary (.glb) reading and writing, and one edit: a morph-weights animation (no bpy).

Used by :mod:`..blender.export` to key the residual morph targets itself: animated
shape keys make Blender copy the whole shape-key block on every frame the
exporter samples (18 ms per frame for 480 keys on a 4,000-vertex tongue), so
the exporter gets static keys and the ``weights`` channel is written here.
Layout per the glTF 2.0 spec §4.4: 12-byte header, a JSON chunk padded with
spaces, a BIN chunk padded with zeros, all 4-byte aligned.
"""

from __future__ import annotations

import json
import os
import struct
from pathlib import Path
from typing import Any

import numpy as np

from ...ema_bvh.atomic import atomic_write
from ...ema_bvh.errors import EmaFormatError, SettingsError

__all__ = ["add_weights_animation", "read_glb", "write_glb"]

_MAGIC, _JSON, _BIN = b"glTF", b"JSON", b"BIN\x00"
_FLOAT = 5126


def read_glb(path: str | os.PathLike) -> tuple[dict[str, Any], bytearray]:
    """The JSON document and the BIN chunk of a .glb (EmaFormatError naming the file if it is not one)."""
    data = Path(path).read_bytes()
    if len(data) < 20 or data[:4] != _MAGIC:
        raise EmaFormatError(path, "not a glTF binary (no 'glTF' magic)", offset=0)
    version, length = struct.unpack_from("<II", data, 4)
    if version != 2 or length != len(data):
        raise EmaFormatError(path, f"glTF binary version {version}, length {length} for {len(data)} bytes",
                             offset=4)
    json_len, kind = struct.unpack_from("<I4s", data, 12)
    if kind != _JSON or 20 + json_len > len(data):
        raise EmaFormatError(path, "the first chunk is not a JSON chunk", offset=12)
    try:
        doc = json.loads(data[20:20 + json_len].decode("utf-8"))
    except ValueError as exc:  # also UnicodeDecodeError
        raise EmaFormatError(path, f"the JSON chunk is not JSON text ({exc})", offset=20) from None
    if not isinstance(doc, dict):
        raise EmaFormatError(path, f"the JSON chunk holds a {type(doc).__name__}, not a glTF object", offset=20)
    blob = bytearray()
    at = 20 + json_len
    if at + 8 <= len(data):
        bin_len, kind = struct.unpack_from("<I4s", data, at)
        if kind != _BIN or at + 8 + bin_len > len(data):
            raise EmaFormatError(path, "the second chunk is not a BIN chunk", offset=at)
        blob = bytearray(data[at + 8:at + 8 + bin_len])
    return doc, blob


def write_glb(path: str | os.PathLike, doc: dict[str, Any], blob: bytes) -> None:
    """Write a .glb atomically; ``buffers[0].byteLength`` is set to the BIN chunk's length."""
    blob = bytes(blob) + b"\x00" * (-len(blob) % 4)
    if doc.get("buffers"):
        doc["buffers"][0]["byteLength"] = len(blob)
    text = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    text += b" " * (-len(text) % 4)
    total = 12 + 8 + len(text) + (8 + len(blob) if blob else 0)
    with atomic_write(path, "wb") as fh:
        fh.write(_MAGIC + struct.pack("<II", 2, total))
        fh.write(struct.pack("<I4s", len(text), _JSON) + text)
        if blob:
            fh.write(struct.pack("<I4s", len(blob), _BIN) + blob)


def _float_accessor(path: str | os.PathLike, doc: dict[str, Any], blob: bytes, index: int) -> np.ndarray:
    acc = doc["accessors"][index]
    if acc.get("componentType") != _FLOAT or acc.get("type") != "SCALAR" or "sparse" in acc:
        raise EmaFormatError(path, f"key times (accessor {index}) must be a plain float SCALAR accessor")
    view = doc["bufferViews"][acc["bufferView"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    return np.frombuffer(bytes(blob), np.float32, acc["count"], start).astype(np.float64)


def add_weights_animation(path: str | os.PathLike, node_name: str, times_s: np.ndarray, weights: np.ndarray) -> None:
    """Key the morph weights of mesh node ``node_name`` in the file's single animation, in place.

    ``weights`` ``(K, targets)`` at ``times_s`` ``(K,)`` (animation time, s) are
    linearly resampled onto the key times of the animation's longest sampler,
    so the new channel shares its input; an existing ``weights`` channel of the
    node is replaced.  LINEAR interpolation.
    """
    doc, blob = read_glb(path)
    nodes = doc.get("nodes", [])
    node = next((i for i, n in enumerate(nodes) if n.get("name") == node_name and "mesh" in n), None)
    if node is None:
        raise SettingsError(f"{path}: no mesh node named {node_name!r}")
    w = np.asarray(weights, dtype=np.float64)
    t = np.asarray(times_s, dtype=np.float64).reshape(-1)
    prim = doc["meshes"][nodes[node]["mesh"]]["primitives"][0]
    if w.ndim != 2 or w.shape != (len(t), len(prim.get("targets", []))):
        raise SettingsError(f"{path}: weights {w.shape} do not match {len(t)} times and "
                         f"{len(prim.get('targets', []))} morph targets")
    anims = doc.get("animations", [])
    if len(anims) != 1:
        raise SettingsError(f"{path}: expected exactly one animation, found {len(anims)}")
    anim = anims[0]
    times = max((s["input"] for s in anim["samplers"]), key=lambda i: doc["accessors"][i]["count"])
    key_t = _float_accessor(path, doc, blob, times)
    resampled = np.column_stack([np.interp(key_t, t, w[:, k]) for k in range(w.shape[1])]).astype(np.float32)
    blob += b"\x00" * (-len(blob) % 4)
    doc["bufferViews"].append({"buffer": 0, "byteOffset": len(blob), "byteLength": resampled.nbytes})
    blob += resampled.tobytes()
    doc["accessors"].append({"bufferView": len(doc["bufferViews"]) - 1, "componentType": _FLOAT,
                             "count": int(resampled.size), "type": "SCALAR"})
    sampler = {"input": times, "output": len(doc["accessors"]) - 1, "interpolation": "LINEAR"}
    old = next((c for c in anim["channels"] if c["target"] == {"node": node, "path": "weights"}), None)
    if old is not None:
        anim["samplers"][old["sampler"]] = sampler  # its old output accessor stays, unused
    else:
        anim["samplers"].append(sampler)
        anim["channels"].append({"sampler": len(anim["samplers"]) - 1, "target": {"node": node, "path": "weights"}})
    write_glb(path, doc, blob)
