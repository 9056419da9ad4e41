"""NDI Wave real-time bridge: an RTC3D server emulated on loopback from a Wave TSV export → LSL → LiveSource.

The emulator answers the commands the bridge sends and streams the file's
frames; what arrives over LSL must equal what ``read_ndi_tsv`` makes of the
same file (the same conversion code).  Everything stops by itself (a frame
count, a closed socket), joins bounded.
"""

from __future__ import annotations

import socket
import struct
import threading
import time
import uuid

import numpy as np
import pytest

from ema_rig.ema_bvh.live import LiveBlock, LiveError
from ema_rig.ema_bvh.live_inlet import LiveSource
from ema_rig.ema_bvh.ndi import read_ndi_tsv
from ema_rig.ema_bvh.ndi_rt import (
    HEADER,
    PT_COMMAND,
    PT_DATA,
    WaveClient,
    bridge_wave,
    pack_frame,
    pack_packet,
    parse_frame,
)


@pytest.fixture(autouse=True)
def _loopback(lsl_loopback):
    """LSL over loopback only (conftest.lsl_loopback)."""


def _raw(rec):
    quats = np.stack([rec.extra[k] for k in ("q0", "qx", "qy", "qz")], axis=-1)
    pos = np.where(rec.valid[..., None], rec.positions, np.nan)
    return pos, quats


class FakeWave:
    """An RTC3D server for one client: replies to Version, streams the frames on StreamFrames, then closes."""

    def __init__(self, positions, quats, period_us=10000):
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        self.commands: list[str] = []
        self.go = threading.Event()  # frames after the first wait for it (the receiver connects meanwhile)
        self.positions, self.quats, self.period_us = positions, quats, period_us
        self.thread = threading.Thread(target=self._serve, daemon=True)

    def _serve(self):
        self.server.settimeout(10.0)
        conn, _ = self.server.accept()
        conn.settimeout(10.0)
        with conn:
            while True:
                head = conn.recv(HEADER.size, socket.MSG_WAITALL)
                if len(head) < HEADER.size:
                    return
                size, _ = HEADER.unpack(head)
                cmd = conn.recv(size - HEADER.size, socket.MSG_WAITALL).decode("ascii")
                self.commands.append(cmd)
                if cmd.startswith("Version"):
                    conn.sendall(pack_packet(PT_COMMAND, "Version 1.0"))
                elif cmd.startswith("StreamFrames Frequency"):
                    for k in range(len(self.positions)):
                        if k == 1:
                            self.go.wait(10.0)
                        if k:
                            time.sleep(0.002)
                        conn.sendall(pack_frame(1000 + k, 5_000_000 + k * self.period_us, self.positions[k],
                                                self.quats[k]))
                elif cmd.startswith("Bye"):
                    return

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.thread.join(15.0)
        self.server.close()
        assert not self.thread.is_alive()


def test_frame_packing_round_trip():
    pos = np.array([[1.0, 2.0, 3.0], [np.nan, np.nan, np.nan]])
    quats = np.array([[1.0, 0.0, 0.0, 0.0], [np.nan] * 4])
    packet = pack_frame(7, 123456789, pos, quats)
    size, ptype = HEADER.unpack_from(packet)
    assert size == len(packet) and ptype == PT_DATA
    frame = parse_frame(packet[HEADER.size:])
    assert (frame.frame, frame.time_us) == (7, 123456789)
    np.testing.assert_array_equal(frame.positions, pos)
    np.testing.assert_array_equal(frame.quaternions, quats)


@pytest.mark.parametrize(("body", "problem"), [
    (b"\x00", "no component count"),
    (struct.pack(">I", 1), "ends inside component 1"),
    (struct.pack(">I", 0), "no 3D or 6D component"),
])
def test_bad_frames_say_what_is_wrong(body, problem):
    with pytest.raises(ValueError, match=problem):
        parse_frame(body)


def test_unreachable_server_is_one_clear_error():
    with socket.create_server(("127.0.0.1", 0)) as s:
        port = s.getsockname()[1]
    with pytest.raises(LiveError, match=f"NDI Wave server 127.0.0.1:{port}: cannot connect"):
        WaveClient("127.0.0.1", port, timeout=1.0)


def test_wave_bridge_gives_what_the_tsv_reader_gives(shared_data):
    rec = read_ndi_tsv(shared_data / "ematoblender/Example3.tsv")
    pos, quats = _raw(rec)
    name = f"ema-rig-wave-{uuid.uuid4().hex[:8]}"
    ready = threading.Event()
    result: dict = {}
    with FakeWave(pos, quats) as wave:
        def run():
            try:
                result["sent"] = bridge_wave("127.0.0.1", wave.port, name, coils=rec.coils, max_frames=rec.n_frames,
                                             on_ready=lambda outlet: ready.set())
            except BaseException as exc:
                result["error"] = exc

        bridge = threading.Thread(target=run, daemon=True)
        bridge.start()
        assert ready.wait(10.0)  # the outlet exists once the first frame came
        source = LiveSource(name, timeout=10.0).open()
        wave.go.set()
        blocks = []
        for _ in range(100):
            b = source.pull(timeout=0.1)
            if b is not None:
                blocks.append(b)
            if not bridge.is_alive() and b is None:
                break
        source.close()
        bridge.join(15.0)
    assert "error" not in result, result
    assert result["sent"] == rec.n_frames
    assert wave.commands[0] == "Version 1.0" and wave.commands[1].startswith("StreamFrames Frequency:100")
    got = LiveBlock.concat(blocks)
    n = len(got)
    assert 0 < n <= rec.n_frames
    tail = slice(rec.n_frames - n, rec.n_frames)  # the last n frames of the file
    np.testing.assert_array_equal(got.valid, rec.valid[tail])
    np.testing.assert_allclose(got.positions[got.valid], rec.positions[tail][rec.valid[tail]], rtol=2e-7, atol=1e-4)
    np.testing.assert_allclose(got.orientations[got.valid], rec.orientations[tail][rec.valid[tail]], atol=1e-6)
    assert n >= rec.n_frames - 1  # all but (at most) the first frame, sent before the receiver connected
    np.testing.assert_allclose(np.diff(got.times), 0.01, atol=1e-6)  # the device's own frame spacing


def test_wave_bridge_command_reports_one_line(capsys):
    from ema_rig.rigging.cli import main

    with socket.create_server(("127.0.0.1", 0)) as s:
        port = s.getsockname()[1]
    assert main(["wave-bridge", f"127.0.0.1:{port}"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("ema-rig: error: NDI Wave server 127.0.0.1") and "cannot connect" in err[-1]
    assert main(["wave-bridge", "host:port"]) == 1
