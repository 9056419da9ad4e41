"""End-to-end latency of live mode: sample pushed by an LSL outlet → rig evaluated in Blender.

Run: ``python benchmarks/bench_live.py [--seconds 30] [--rate 250] [--poll-ms 2] [--file ag501/0021.pos]``.

A separate process (as a device would be) replays the AG501 recording of
``../shared/data`` as an LSL outlet at 250 Hz, looped for ``--seconds``, over
loopback only.  This process builds the default rig (roles ag501-reidy, tongue–
palate collision on) on the first second of the stream and then runs what
the Blender timer runs: :func:`rigging.blender.live.tick` every ``--poll-ms``
ms.  After each tick that showed a sample, the evaluated coil empty and the
evaluated tongue mesh are read (so the pose is really there), and the latency
is ``local_clock()`` minus the sample's LSL timestamp (the time it was due to
be pushed; same clock, same machine).  Printed: median and 99th percentile
(target ≤ 10 ms and ≤ 30 ms), the tick's own cost, and the sample-loss check
of the whole run (every sample received, in order, the recorded EST file equal
to the source within float32).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
LSL_CONFIG = "[multicast]\nResolveScope = machine\n[lab]\nKnownPeers = {127.0.0.1}\n[ports]\nIPv6 = disable\n"

OUTLET = """
import sys, threading
from ema_rig.ema_bvh.live_outlet import stream_recording
from ema_rig.ema_bvh.readers import read_recording
rec = read_recording(sys.argv[1])
stop = threading.Event()
threading.Timer(float(sys.argv[3]), stop.set).start()
n = stream_recording(rec, sys.argv[2], loop=True, stop=stop, wait_for_consumer=30.0, speed=float(sys.argv[4]))
print(n)
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--file", default="ag501/0021.pos", help="recording under ../shared/data (default AG501, 250 Hz)")
    ap.add_argument("--seconds", type=float, default=30.0, help="length of the streamed run (s, after the bind)")
    ap.add_argument("--rate", type=float, default=250.0, help="stream rate (Hz): the file is replayed at rate/its rate")
    ap.add_argument("--poll-ms", type=float, default=2.0, help="tick interval, as the Blender timer (ms)")
    args = ap.parse_args()

    tmp = Path(tempfile.mkdtemp(prefix="ema-rig-bench-live-"))
    (tmp / "lsl_api.cfg").write_text(LSL_CONFIG)
    os.environ.setdefault("LSLAPICFG", str(tmp / "lsl_api.cfg"))
    import bpy

    from ema_rig.ema_bvh.readers import read_recording
    from ema_rig.rigging.blender import live as blender_live
    from ema_rig.rigging.geometry.roles import ROLE_PRESETS

    path = DATA / args.file
    rec = read_recording(path)
    speed = args.rate / rec.sample_rate
    name = f"ema-rig-bench-{uuid.uuid4().hex[:8]}"
    bpy.ops.wm.read_homefile(use_empty=True)
    outlet = subprocess.Popen([sys.executable, "-c", OUTLET, str(path), name, str(args.seconds + 1.5), str(speed)],
                              stdout=subprocess.PIPE, text=True)
    try:
        t0 = time.perf_counter()
        session = blender_live.start_live(name=name, roles=ROLE_PRESETS.get("ag501-reidy"), timer=False,
                                          record_path=tmp / "live.est", timeout=30.0)
        build_s = time.perf_counter() - t0
        tongue = next(ob for ob in bpy.data.objects if ob.get("ema_rig_part") == "tongue")
        coil = session.coils[rec.index("Ch5")] if "Ch5" in rec.coils else next(c for c in session.coils if c)
        from pylsl import local_clock

        lat, cost = [], []
        mismatch = 0
        end = time.monotonic() + args.seconds + 3.0
        while time.monotonic() < end and outlet.poll() is None:
            a = time.perf_counter()
            if blender_live.tick():
                dg = bpy.context.evaluated_depsgraph_get()
                where = np.array(coil.evaluated_get(dg).matrix_world.translation)
                tip = tongue.evaluated_get(dg).data.vertices[0].co.copy()  # the evaluated tongue, read
                lat.append(local_clock() - (session.last_time + session.source.clock_offset))
                cost.append(time.perf_counter() - a)
                mismatch += int(not np.allclose(where, np.array(coil.location), atol=1e-7) or tip is None)
            time.sleep(args.poll_ms / 1000.0)
        for _ in range(200):  # the last samples
            blender_live.tick()
        done = blender_live.stop_live()
        sent = int(outlet.communicate(timeout=30)[0].strip() or 0)
    finally:
        if outlet.poll() is None:
            outlet.kill()
            outlet.wait(10)

    ms = np.asarray(lat) * 1000.0
    print(f"live latency, {args.file} at {args.rate:g} Hz, default rig (collision on), tick every {args.poll_ms:g} ms:")
    print(f"  rig built on the first second in {build_s:.2f} s; {len(ms)} poses shown over {args.seconds:g} s")
    print(f"  sample pushed -> rig evaluated: median {np.median(ms):.1f} ms, p99 {np.percentile(ms, 99):.1f} ms, "
          f"max {ms.max():.1f} ms  (target median <= 10, p99 <= 30)")
    print(f"  tick cost (read + record + set empties + evaluate): median {np.median(cost) * 1000:.2f} ms, "
          f"p99 {np.percentile(cost, 99) * 1000:.2f} ms; evaluated empty != set location: {mismatch}")

    back = read_recording(done["path"])
    k = np.arange(back.n_frames) % rec.n_frames
    same_valid = np.array_equal(back.valid, rec.valid[k])
    err = float(np.abs(back.positions[back.valid] - rec.positions[k][rec.valid[k]]).max()) if same_valid else np.nan
    step = np.diff(back.times) * speed
    in_order = bool(np.all(step > 0))
    print(f"  samples: {sent} sent, {done['samples']} received, {back.n_frames} in {Path(done['path']).name}; "
          f"lost {sent - back.n_frames}; in order {in_order}; validity equal {same_valid}; "
          f"max |position - source| {err:.2e} mm; drops {done['drops']} (the outlet's exit at the end is one)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
