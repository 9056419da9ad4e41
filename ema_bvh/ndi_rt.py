"""NDI Wave real-time output (the RTC3D protocol over TCP) and a bridge from it into LSL.

What is used of the protocol (as the NDI Wave real-time server speaks it; the
facts come from ematoblender's client, which talked to a Wave and to its own
emulator, and from the RTC3D structures of other public clients):

* every packet: big-endian ``uint32 size`` (the whole packet, 8-byte header
  included), ``uint32 type`` (0 error, 1 command / reply text, 2 XML, 3 data
  frame, 4 no data, 5 C3D file), then the body;
* commands are ASCII (type 1): ``Version 1.0``, ``StreamFrames Frequency:<Hz>``,
  ``StreamFrames Stop``, ``Bye``; the server answers with type 1 text or type 0;
* a data frame (type 3): ``uint32`` component count, then per component a
  20-byte header ``uint32 size`` (header included), ``uint32 type`` (1 = 3D,
  4 = 6D), ``uint32 frame``, ``uint64 time`` (µs), then ``uint32`` tool count
  and per tool, for 6D, ``float32 q0 qx qy qz x y z`` and ``uint32 error``
  (3D: ``float32 x y z`` and a 4-byte reliability).

Positions are mm in the tracker frame; the coil axis is the tool's local
``coil_axis`` turned by its quaternion, converted with the same functions as
:func:`.ndi.read_ndi_tsv` uses for Wave files (so a live Wave and its TSV export
give the same numbers).  A tool whose values are not finite is invalid.  The
bridge names tools ``S0``, ``S1`` … in frame order unless told otherwise (which
tool order the Wave uses is UNVERIFIED).  No bpy, no pylsl at import.
"""

from __future__ import annotations

import dataclasses
import socket
import struct
import threading
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from .axes import normalize, quaternion_to_matrix, to_canonical
from .errors import SettingsError
from .live import LiveBlock, LiveError, StreamLayout, pylsl_module
from .live_outlet import stream_info

__all__ = ["DEFAULT_PORT", "WaveClient", "WaveFrame", "bridge_wave", "frames_to_block", "pack_frame",
           "pack_packet", "parse_frame"]

DEFAULT_PORT = 3030
HEADER = struct.Struct(">II")
COMPONENT = struct.Struct(">IIIQ")
PT_ERROR, PT_COMMAND, PT_XML, PT_DATA, PT_NODATA, PT_C3D = range(6)
C_3D, C_6D = 1, 4
_TOOL = {C_6D: np.dtype([("q", ">f4", 4), ("p", ">f4", 3), ("err", ">u4")]),
         C_3D: np.dtype([("p", ">f4", 3), ("rel", ">u4")])}
_MAX_PACKET = 1 << 24


@dataclasses.dataclass(eq=False)
class WaveFrame:
    """One frame: ``frame`` number, ``time_us`` (device clock), positions (T, 3) mm, quaternions (T, 4) or None."""

    frame: int
    time_us: int
    positions: np.ndarray
    quaternions: np.ndarray | None


def pack_packet(ptype: int, body: bytes | str) -> bytes:
    data = body.encode("ascii") if isinstance(body, str) else bytes(body)
    return HEADER.pack(HEADER.size + len(data), ptype) + data


def pack_frame(frame: int, time_us: int, positions: np.ndarray, quaternions: np.ndarray | None = None) -> bytes:
    """A type-3 packet holding one 6D (or, without quaternions, 3D) component."""
    ctype = C_3D if quaternions is None else C_6D
    tools = np.zeros(len(positions), dtype=_TOOL[ctype])
    tools["p"] = positions
    if quaternions is not None:
        tools["q"] = quaternions
    body = struct.pack(">I", len(tools)) + tools.tobytes()
    comp = COMPONENT.pack(COMPONENT.size + len(body), ctype, int(frame), int(time_us)) + body
    return pack_packet(PT_DATA, struct.pack(">I", 1) + comp)


def parse_frame(body: bytes) -> WaveFrame:
    """The first 6D (else 3D) component of a type-3 body; ValueError naming what is wrong."""
    if len(body) < 4:
        raise SettingsError(f"NDI Wave data frame of {len(body)} bytes has no component count")
    (count,) = struct.unpack_from(">I", body, 0)
    pos, found = 4, {}
    for k in range(count):
        if pos + COMPONENT.size + 4 > len(body):
            raise SettingsError(f"NDI Wave data frame ends inside component {k + 1} of {count}")
        size, ctype, frame, time_us = COMPONENT.unpack_from(body, pos)
        if size < COMPONENT.size + 4 or pos + size > len(body):
            raise SettingsError(f"NDI Wave component {k + 1} claims {size} bytes; {len(body) - pos} are left")
        if ctype in _TOOL and ctype not in found:
            (n_tools,) = struct.unpack_from(">I", body, pos + COMPONENT.size)
            start = pos + COMPONENT.size + 4
            need = n_tools * _TOOL[ctype].itemsize
            if start + need > pos + size:
                raise SettingsError(f"NDI Wave component {k + 1}: {n_tools} tools do not fit in {size} bytes")
            found[ctype] = (frame, time_us, np.frombuffer(body, dtype=_TOOL[ctype], count=n_tools, offset=start))
        pos += size
    if not found:
        raise SettingsError("NDI Wave data frame has no 3D or 6D component")
    frame, time_us, tools = found.get(C_6D) or found[C_3D]
    quats = tools["q"].astype(np.float64) if "q" in tools.dtype.names else None
    return WaveFrame(int(frame), int(time_us), tools["p"].astype(np.float64), quats)


def frames_to_block(frames: Sequence[WaveFrame], times: np.ndarray, *, coil_axis: str = "z",
                    axes: np.ndarray | None = None) -> LiveBlock:
    """Frames as a block in mm and unit coil axes, converted as :func:`.ndi.read_ndi_tsv` converts files."""
    matrix = np.eye(3) if axes is None else np.asarray(axes, dtype=np.float64)
    pos = np.stack([f.positions for f in frames])
    with np.errstate(all="ignore"):
        positions = to_canonical(pos, matrix)
        ori = None
        if frames[0].quaternions is not None:
            quats = np.stack([f.quaternions for f in frames])
            local = quaternion_to_matrix(quats)[..., :, "xyz".index(coil_axis)]
            ori = normalize(to_canonical(local, matrix))
    valid = np.isfinite(positions).all(axis=-1)
    if ori is not None:
        valid &= np.isfinite(ori).all(axis=-1)
    return LiveBlock(times=np.asarray(times, dtype=np.float64), positions=positions, orientations=ori, valid=valid)


class WaveClient:
    """A TCP client of the NDI Wave real-time server: ``start(frequency)``, then :meth:`read` frames."""

    def __init__(self, host: str, port: int = DEFAULT_PORT, timeout: float = 5.0) -> None:
        self.where = f"NDI Wave server {host}:{port}"
        try:
            self.sock = socket.create_connection((host, port), timeout=timeout)
        except OSError as exc:
            raise LiveError(f"{self.where}: cannot connect ({exc.strerror or exc})") from None
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._buf = bytearray()

    def send(self, command: str) -> None:
        self.sock.sendall(pack_packet(PT_COMMAND, command))

    def _recv_exact(self, n: int) -> bytes:
        while len(self._buf) < n:
            chunk = self.sock.recv(max(65536, n - len(self._buf)))
            if not chunk:
                raise LiveError(f"{self.where}: connection closed")
            self._buf += chunk
        out = bytes(self._buf[:n])
        del self._buf[:n]
        return out

    def packet(self) -> tuple[int, bytes]:
        size, ptype = HEADER.unpack(self._recv_exact(HEADER.size))
        if not HEADER.size <= size <= _MAX_PACKET:
            raise LiveError(f"{self.where}: packet of {size} bytes is not RTC3D")
        return ptype, self._recv_exact(size - HEADER.size)

    def reply(self) -> str:
        """The next text reply (type 1); LiveError for an error packet (type 0)."""
        while True:
            ptype, body = self.packet()
            if ptype == PT_ERROR:
                raise LiveError(f"{self.where}: {body.decode('ascii', 'replace').strip(chr(0))}")
            if ptype == PT_COMMAND:
                return body.decode("ascii", "replace").strip("\x00")

    def start(self, frequency: float = 100.0) -> str:
        self.send("Version 1.0")
        answer = self.reply()
        self.send(f"StreamFrames Frequency:{frequency:g}")
        return answer

    def read(self) -> WaveFrame | None:
        """The next data frame (None for a 'no data' packet); text replies in between are skipped."""
        while True:
            try:
                ptype, body = self.packet()
            except TimeoutError:
                return None
            if ptype == PT_DATA:
                try:
                    return parse_frame(body)
                except ValueError as exc:
                    raise LiveError(f"{self.where}: {exc}") from None
            if ptype == PT_NODATA:
                return None
            if ptype == PT_ERROR:
                raise LiveError(f"{self.where}: {body.decode('ascii', 'replace').strip(chr(0))}")

    def close(self) -> None:
        try:
            self.send("StreamFrames Stop")
            self.send("Bye")
        except OSError:
            pass
        self.sock.close()


def bridge_wave(host: str, port: int = DEFAULT_PORT, name: str = "NDI Wave", *, frequency: float = 100.0,
                coils: Sequence[str] | None = None, coil_axis: str = "z", stop: threading.Event | None = None,
                max_frames: int | None = None, on_ready: Any = None) -> int:
    """Forward an NDI Wave real-time stream to an LSL outlet in ema-rig's layout; return the frames sent.

    The outlet is made on the first frame (its tool count fixes the layout;
    ``coils`` names the tools).  Timestamps: ``local_clock`` at the first frame
    plus the device's own time since then, so the Wave's sample spacing is kept.
    Stops at ``stop``, after ``max_frames``, or when the server closes (LiveError).
    """
    pylsl = pylsl_module()
    stop = stop or threading.Event()
    client = WaveClient(host, port)
    outlet, layout, sent = None, None, 0
    t0_local = t0_dev = 0.0
    try:
        client.sock.settimeout(0.5)
        client.start(frequency)
        while not stop.is_set() and (max_frames is None or sent < max_frames):
            frame = client.read()
            if frame is None:
                continue
            if outlet is None:
                n = len(frame.positions)
                names = list(coils) if coils else [f"S{i}" for i in range(n)]
                if len(names) != n:
                    raise LiveError(f"{client.where}: {n} tools but {len(names)} coil names given")
                layout = StreamLayout.for_coils(names, frame.quaternions is not None)
                outlet = pylsl.StreamOutlet(stream_info(layout, name, frequency, source_id=f"ndi-wave:{host}:{port}",
                                                        recording="NDI Wave real time"))
                t0_local, t0_dev = pylsl.local_clock(), frame.time_us * 1e-6
                if on_ready is not None:
                    on_ready(outlet)
            stamp = t0_local + frame.time_us * 1e-6 - t0_dev
            block = frames_to_block([frame], [stamp], coil_axis=coil_axis)
            outlet.push_chunk(layout.encode(block.positions, block.orientations, block.valid), [stamp])
            sent += 1
        return sent
    finally:
        client.close()
        if outlet is not None:
            time.sleep(0.5)  # let the last frames reach the receivers
            del outlet
