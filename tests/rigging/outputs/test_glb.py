"""The minimal .glb reader/writer: spec layout (glTF 2.0 §4.4), round trips, the weights edit, refusals.

(The basic resampling of the weights edit is also covered in tests/rigging/blender/test_export.py.)
"""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest

from ema_rig.ema_bvh.errors import EmaFormatError, SettingsError
from ema_rig.rigging.outputs.glb import add_weights_animation, read_glb, write_glb

FLOAT = 5126


def _chunks(data: bytes) -> list[tuple[bytes, bytes]]:
    """(type, payload) of each chunk after the 12-byte header, read by hand."""
    out, at = [], 12
    while at < len(data):
        n, kind = struct.unpack_from("<I4s", data, at)
        out.append((kind, data[at + 8:at + 8 + n]))
        at += 8 + n
    assert at == len(data)
    return out


def _animated(times: list[float], n_targets: int = 2) -> tuple[dict, bytes]:
    """A document with mesh node "tongue" (``n_targets`` morph targets), a bone node also named "tongue",
    and one animation: a 2-key scale channel on the bone and a translation channel keyed at ``times``."""
    short = np.array([times[0], times[-1]], np.float32)
    keys = np.asarray(times, np.float32)
    blob = short.tobytes() + keys.tobytes()
    doc = {
        "asset": {"version": "2.0"},
        "buffers": [{"byteLength": len(blob)}],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": short.nbytes},
                        {"buffer": 0, "byteOffset": short.nbytes, "byteLength": keys.nbytes}],
        "accessors": [{"bufferView": 0, "componentType": FLOAT, "count": 2, "type": "SCALAR"},
                      {"bufferView": 1, "componentType": FLOAT, "count": len(keys), "type": "SCALAR"}],
        "meshes": [{"primitives": [{"attributes": {}, "targets": [{}] * n_targets}]}],
        "nodes": [{"name": "tongue"}, {"name": "tongue", "mesh": 0}],
        "animations": [{
            "samplers": [{"input": 0, "output": 0}, {"input": 1, "output": 1}],
            "channels": [{"sampler": 0, "target": {"node": 0, "path": "scale"}},
                         {"sampler": 1, "target": {"node": 0, "path": "translation"}}],
        }],
    }
    return doc, blob


def _weights(doc: dict, blob: bytes, node: int) -> tuple[np.ndarray, dict]:
    """The keyed weights (K, targets) of ``node``'s weights channel and its sampler."""
    anim = doc["animations"][0]
    (channel,) = [c for c in anim["channels"] if c["target"] == {"node": node, "path": "weights"}]
    sampler = anim["samplers"][channel["sampler"]]
    acc = doc["accessors"][sampler["output"]]
    view = doc["bufferViews"][acc["bufferView"]]
    n_keys = doc["accessors"][sampler["input"]]["count"]
    assert view["byteOffset"] % 4 == 0
    return np.frombuffer(bytes(blob), np.float32, acc["count"], view["byteOffset"]).reshape(n_keys, -1), sampler


# --- layout and round trips ------------------------------------------------------------------------


def test_write_glb_lays_out_header_and_padded_chunks(tmp_path):
    path = tmp_path / "a.glb"
    doc = {"asset": {"version": "2.0"}, "buffers": [{"byteLength": 999}]}
    write_glb(path, doc, b"\x01\x02\x03\x04\x05")
    data = path.read_bytes()
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    assert (magic, version, length) == (b"glTF", 2, len(data))
    (json_kind, text), (bin_kind, payload) = _chunks(data)
    assert (json_kind, bin_kind) == (b"JSON", b"BIN\x00")
    assert len(text) % 4 == 0 and len(payload) % 4 == 0 and len(data) % 4 == 0
    assert text.rstrip(b" ") == text.rstrip() and json.loads(text) == doc  # padded with spaces
    assert payload == b"\x01\x02\x03\x04\x05\x00\x00\x00"  # padded with zeros
    assert doc["buffers"][0]["byteLength"] == 8  # set to the BIN chunk's length, in the caller's doc too


def test_round_trip_returns_the_document_and_the_padded_blob(tmp_path):
    path = tmp_path / "b.glb"
    doc = {"asset": {"version": "2.0"}, "buffers": [{"byteLength": 0}], "nodes": [{"name": "ü"}]}
    blob = np.arange(6, dtype=np.float32).tobytes()
    write_glb(path, doc, blob)
    back, got = read_glb(path)
    assert back == doc and back["nodes"][0]["name"] == "ü"
    assert isinstance(got, bytearray) and bytes(got) == blob


def test_a_glb_without_binary_data_has_no_bin_chunk(tmp_path):
    path = tmp_path / "c.glb"
    write_glb(path, {"asset": {"version": "2.0"}}, b"")
    data = path.read_bytes()
    assert [kind for kind, _ in _chunks(data)] == [b"JSON"]
    doc, blob = read_glb(path)
    assert doc == {"asset": {"version": "2.0"}} and blob == bytearray()


def test_write_glb_replaces_a_file_whole(tmp_path):
    path = tmp_path / "d.glb"
    write_glb(path, {"asset": {"version": "2.0"}, "buffers": [{}]}, b"\x00" * 400)
    write_glb(path, {"asset": {"version": "2.0"}}, b"")
    assert read_glb(path) == ({"asset": {"version": "2.0"}}, bytearray())
    assert [p.name for p in tmp_path.iterdir()] == ["d.glb"]  # no temporary file left beside it


# --- the weights animation -------------------------------------------------------------------------


def test_weights_are_resampled_onto_the_longest_samplers_keys(tmp_path):
    path = tmp_path / "w.glb"
    write_glb(path, *_animated([0.0, 0.25, 0.5, 1.0]))
    # weights given at 0, 0.5, 1 s; held outside the given times (np.interp)
    add_weights_animation(path, "tongue", [0.0, 0.5, 1.0], [[0.0, 1.0], [1.0, 0.0], [0.5, 0.5]])
    doc, blob = read_glb(path)
    values, sampler = _weights(doc, blob, node=1)  # the mesh node, not the bone of the same name
    assert sampler == {"input": 1, "output": len(doc["accessors"]) - 1, "interpolation": "LINEAR"}
    np.testing.assert_allclose(values, [[0.0, 1.0], [0.5, 0.5], [1.0, 0.0], [0.5, 0.5]])
    assert doc["buffers"][0]["byteLength"] == len(blob)
    acc = doc["accessors"][sampler["output"]]
    assert (acc["componentType"], acc["type"], acc["count"]) == (FLOAT, "SCALAR", 8)
    # what was there stays: the other channels and their key data
    assert [c["target"]["path"] for c in doc["animations"][0]["channels"]] == ["scale", "translation", "weights"]
    np.testing.assert_array_equal(np.frombuffer(bytes(blob[:24]), np.float32), [0, 1, 0, 0.25, 0.5, 1])


def test_weights_outside_the_given_times_are_held(tmp_path):
    path = tmp_path / "h.glb"
    write_glb(path, *_animated([0.0, 1.0, 2.0, 3.0], n_targets=1))
    add_weights_animation(path, "tongue", [1.0, 2.0], [[0.2], [0.8]])
    values, _ = _weights(*read_glb(path), node=1)
    np.testing.assert_allclose(values[:, 0], [0.2, 0.2, 0.8, 0.8])


def test_a_second_weights_edit_replaces_the_first_channel(tmp_path):
    path = tmp_path / "r.glb"
    write_glb(path, *_animated([0.0, 1.0]))
    add_weights_animation(path, "tongue", [0.0, 1.0], [[1.0, 1.0], [1.0, 1.0]])
    n_samplers = len(read_glb(path)[0]["animations"][0]["samplers"])
    add_weights_animation(path, "tongue", [0.0, 1.0], [[0.0, 0.25], [0.5, 0.75]])
    doc, blob = read_glb(path)
    anim = doc["animations"][0]
    assert len(anim["samplers"]) == n_samplers and len(anim["channels"]) == 3  # one weights channel
    values, _ = _weights(doc, blob, node=1)
    np.testing.assert_allclose(values, [[0.0, 0.25], [0.5, 0.75]])


@pytest.mark.parametrize(("edit", "message"), [
    (lambda doc: doc["nodes"][1].pop("mesh"), r"w\.glb: no mesh node named 'tongue'$"),
    (lambda doc: doc["animations"].clear(), r"w\.glb: expected exactly one animation, found 0$"),
    (lambda doc: doc["animations"].append(dict(doc["animations"][0])),
     r"w\.glb: expected exactly one animation, found 2$"),
])
def test_a_file_without_the_mesh_or_one_animation_is_refused(tmp_path, edit, message):
    doc, blob = _animated([0.0, 1.0])
    edit(doc)
    write_glb(tmp_path / "w.glb", doc, blob)
    with pytest.raises(SettingsError, match=message):
        add_weights_animation(tmp_path / "w.glb", "tongue", [0.0, 1.0], [[0.0, 0.0], [1.0, 1.0]])


def test_weights_of_the_wrong_shape_are_refused_and_the_file_kept(tmp_path):
    path = tmp_path / "s.glb"
    write_glb(path, *_animated([0.0, 1.0]))
    before = path.read_bytes()
    with pytest.raises(SettingsError, match=r"weights \(2, 3\) do not match 2 times and 2 morph targets"):
        add_weights_animation(path, "tongue", [0.0, 1.0], np.zeros((2, 3)))
    with pytest.raises(SettingsError, match=r"weights \(2,\) do not match 2 times"):
        add_weights_animation(path, "tongue", [0.0, 1.0], np.zeros(2))
    assert path.read_bytes() == before


def test_key_times_that_are_not_plain_floats_are_refused_naming_the_file(tmp_path):
    doc, blob = _animated([0.0, 0.5, 1.0])
    doc["accessors"][1]["componentType"] = 5123  # the longest sampler's input as unsigned short
    write_glb(tmp_path / "k.glb", doc, blob)
    with pytest.raises(EmaFormatError, match=r"k\.glb: key times \(accessor 1\) must be a plain float SCALAR"):
        add_weights_animation(tmp_path / "k.glb", "tongue", [0.0, 1.0], [[0.0, 0.0], [1.0, 1.0]])


# --- malformed files -------------------------------------------------------------------------------


def _glb(text: bytes, chunk_kind: bytes = b"JSON", version: int = 2, extra: bytes = b"") -> bytes:
    body = struct.pack("<I4s", len(text), chunk_kind) + text + extra
    return b"glTF" + struct.pack("<II", version, 12 + len(body)) + body


@pytest.mark.parametrize(("data", "message"), [
    (b"", r"\(byte 0\): not a glTF binary \(no 'glTF' magic\)"),
    (b"PK\x03\x04" + b"\x00" * 40, r"\(byte 0\): not a glTF binary"),
    (_glb(b"{}  ", version=1), r"\(byte 4\): glTF binary version 1, length 24 for 24 bytes"),
    (_glb(b"{}  ")[:-1] + b"", r"\(byte 4\): glTF binary version 2, length 24 for 23 bytes"),
    (_glb(b"{}  ", chunk_kind=b"BIN\x00"), r"\(byte 12\): the first chunk is not a JSON chunk"),
    (b"glTF" + struct.pack("<III4s", 2, 24, 99, b"JSON") + b"{}  ", r"\(byte 12\): the first chunk is not"),
    (_glb(b"{no: json}  "), r"\(byte 20\): the JSON chunk is not JSON text"),
    (_glb(b"\xff\xfe{}"), r"\(byte 20\): the JSON chunk is not JSON text"),
    (_glb(b"[1] "), r"\(byte 20\): the JSON chunk holds a list, not a glTF object"),
    (_glb(b"{}  ", extra=struct.pack("<I4s", 4, b"XTRA") + b"\x00" * 4), r"\(byte 24\): the second chunk is not a BIN"),
    (_glb(b"{}  ", extra=struct.pack("<I4s", 16, b"BIN\x00") + b"\x00" * 4), r"\(byte 24\): the second chunk"),
])
def test_a_malformed_file_is_refused_naming_the_file_and_the_byte(tmp_path, data, message):
    path = tmp_path / "broken.glb"
    path.write_bytes(data)
    with pytest.raises(EmaFormatError, match=message) as info:
        read_glb(path)
    assert info.value.path == str(path)
    assert str(info.value).startswith(f"{path} (byte ")


def test_a_missing_file_is_an_os_error(tmp_path):
    with pytest.raises(FileNotFoundError):
        read_glb(tmp_path / "nothing.glb")
