"""``ema-rig stream`` and ``ema-rig record``: replay a recording as a Lab Streaming Layer outlet, record a stream.

``wave-bridge`` forwards an NDI Wave's real-time output (RTC3D over TCP) to LSL.
``stream`` sends any recording at its real rate (``--speed`` times faster,
``--loop`` for ever) in the channel layout of :mod:`ema_rig.ema_bvh.live`, so
that live mode can be tried without a device; ``record`` writes what a stream
sends to an EST file that opens as an ordinary recording.  Both stop on Ctrl+C.
"""

from __future__ import annotations

import argparse
import sys
import threading

from ...ema_bvh.errors import SettingsError

__all__ = ["add_record", "add_stream", "add_wave_bridge"]


def _until_ctrl_c(run, what: str) -> int:
    """``run(stop)`` until it returns (print ``what`` with its count) or Ctrl+C sets ``stop``; exit code 0."""
    stop = threading.Event()
    try:
        count = run(stop)
    except KeyboardInterrupt:
        stop.set()
        return 0
    print(f"{what} {count}", file=sys.stderr)
    return 0


def _stream(args: argparse.Namespace) -> int:
    from ...ema_bvh.live_outlet import stream_recording
    from ...ema_bvh.processing import process
    from ...ema_bvh.readers import read_recording

    rec = read_recording(args.input)
    if args.head_correct or args.occlusal:
        rec = process(rec, head_correct=args.head_correct, occlusal=args.occlusal)
    name = args.name or str(rec.meta.get("name", "ema-rig"))
    print(f"streaming {args.input}: {rec.n_coils} coils at {rec.sample_rate:g} Hz x {args.speed:g} as LSL stream "
          f"{name!r} (type {args.type}){', looped' if args.loop else ''}; Ctrl+C stops", file=sys.stderr)
    return _until_ctrl_c(lambda stop: stream_recording(rec, name, stream_type=args.type, speed=args.speed,
                                                       loop=args.loop, stop=stop, wait_for_consumer=args.wait),
                         "samples sent:")


def add_stream(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("stream", help="replay a recording as a Lab Streaming Layer (LSL) outlet at its "
                                             "real rate, for live mode without a device")
    p.add_argument("input", metavar="REC", help="any recording ema-rig reads (.pos, .ema, .tsv, .bvh …)")
    p.add_argument("--name", default=None, help="LSL stream name (default: the recording's name)")
    p.add_argument("--type", default="EMA", help="LSL stream type (default: EMA)")
    p.add_argument("--loop", action="store_true", help="start over after the last sample, until Ctrl+C")
    p.add_argument("--speed", type=float, default=1.0, help="replay speed factor (default 1: real time)")
    p.add_argument("--wait", type=float, default=None, metavar="S",
                   help="first wait up to S seconds for a receiver (default: start at once)")
    p.add_argument("--head-correct", default=None, metavar="COILS", help="head-correct first (reference coils)")
    p.add_argument("--occlusal", default=None, metavar="F,L,R", help="align to the occlusal plane first")
    p.set_defaults(func=_stream)


def _record(args: argparse.Namespace) -> int:
    import time

    from ...ema_bvh.live import StreamLost
    from ...ema_bvh.live_inlet import LiveRecorder, LiveSource

    source = LiveSource(args.name, args.type or None, layout=args.layout, timeout=args.timeout).open()
    layout = source.layout
    recorder = LiveRecorder(args.output, layout.coils, layout.orientation is not None, source.sample_rate,
                            meta={"name": args.name or "live"})
    print(f"recording {source.label}: {len(layout.coils)} coils at {source.sample_rate:g} Hz into {args.output}; "
          "Ctrl+C stops", file=sys.stderr)
    end = None if args.duration is None else time.monotonic() + args.duration
    try:
        while end is None or time.monotonic() < end:
            try:
                block = source.pull(timeout=0.2)
            except StreamLost as exc:
                print(f"ema-rig: {exc}; waiting for it to come back", file=sys.stderr)
                while not source.reconnect(1.0):
                    if end is not None and time.monotonic() >= end:
                        break
                continue
            if block is not None:
                recorder.append(block)
    except KeyboardInterrupt:
        pass
    finally:
        source.close()
        path = recorder.close()
    print(f"wrote {recorder.n_samples} samples to {path}" if path else "no sample arrived", file=sys.stderr)
    return 0 if path else 1


def add_record(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("record", help="record an LSL EMA stream into an EST file")
    p.add_argument("output", metavar="OUT", help="EST file to write (.est or .ema)")
    p.add_argument("--name", default=None, help="LSL stream name to look for")
    p.add_argument("--type", default="EMA", help="LSL stream type to look for (default EMA; '' for any)")
    p.add_argument("--layout", default=None, help="layout file (TOML/JSON) when the stream has no channel labels")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the stream (default 5)")
    p.set_defaults(func=_record)


def _wave_bridge(args: argparse.Namespace) -> int:
    from ...ema_bvh.ndi_rt import DEFAULT_PORT, bridge_wave

    host, _, port = args.server.partition(":")
    try:
        port_no = int(port) if port else DEFAULT_PORT
    except ValueError:
        raise SettingsError(f"{args.server}: expected HOST or HOST:PORT") from None
    coils = [c.strip() for c in args.coils.split(",")] if args.coils else None
    print(f"forwarding NDI Wave {host}:{port_no} at {args.frequency:g} Hz to LSL stream {args.name!r}; Ctrl+C stops",
          file=sys.stderr)
    return _until_ctrl_c(lambda stop: bridge_wave(host, port_no, args.name, frequency=args.frequency, coils=coils,
                                                  coil_axis=args.coil_axis, stop=stop, max_frames=args.frames),
                         "frames forwarded:")


def add_wave_bridge(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("wave-bridge", help="forward an NDI Wave's real-time output (RTC3D) to an LSL stream")
    p.add_argument("server", metavar="HOST[:PORT]", help="the Wave's real-time server (port 3030 by default)")
    p.add_argument("--name", default="NDI Wave", help="LSL stream name (default: NDI Wave)")
    p.add_argument("--coils", default=None, help="names of the tools in frame order, comma separated (default S0, S1 …)")
    p.add_argument("--frequency", type=float, default=100.0, help="frame rate asked of the server (default 100 Hz)")
    p.add_argument("--coil-axis", default="z", choices=("x", "y", "z"), help="sensor axis taken as the coil axis")
    p.add_argument("--frames", type=int, default=None, help="stop after this many frames")
    p.set_defaults(func=_wave_bridge)
