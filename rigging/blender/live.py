"""Live mode in Blender: the coil empties of a recording, and so the rig, follow an LSL stream.

:func:`start_live` opens a :class:`~ema_rig.ema_bvh.live.LiveSource`, builds the
rig on the first second of the stream (or drives a chosen recording collection
that already has one), and registers a ``bpy.app.timers`` tick.  Each
:func:`tick` reads every sample that arrived (one block read), hands them all
to the recorder, and sets location and rotation of each coil empty to the
newest valid sample: nothing is keyed.  The coils' actions are detached while
live mode runs and given back by :func:`stop_live`, so the recording's own
animation is untouched.  The rig follows the empties through its hooks and
constraints; the tick evaluates the view layer, so the latency readout
(sample timestamp → rig evaluated, in the receiver's clock) covers the rig.
A lost stream is reported in :attr:`LiveSession.status` and looked for again
once a second; what was recorded stays.  Loading a file or an undo step stops
live mode first (the recording is written), since they replace its objects.
"""

from __future__ import annotations

import collections
import dataclasses
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import bpy
import numpy as np

from ...ema_bvh.errors import SettingsError
from ...ema_bvh.live import LiveError, StreamLost
from ...ema_bvh.live_inlet import LiveCorrector, LiveRecorder, LiveSource
from ..geometry import keys
from .coils import find_coils, recording_info, remove_recording

__all__ = ["TICK_S", "LiveSession", "active_session", "start_live", "stop_live", "tick"]

#: Interval of the timer that applies the newest sample (s).
TICK_S = 0.002
#: Latencies kept for the readout (the last few seconds at 250 Hz).
_WINDOW = 1000
#: How often a lost stream is looked for again (s).
_RETRY_S = 1.0
#: How often the sender-to-local clock offset is refreshed (s).
_CLOCK_S = 5.0

_SESSION: LiveSession | None = None


@dataclasses.dataclass(eq=False)
class LiveSession:
    """What a running live mode holds; read :attr:`status` and :meth:`latency_ms` for the panel."""

    source: LiveSource
    collection: bpy.types.Collection
    coils: list[bpy.types.Object | None]  # per stream coil, its empty (None: not in the recording)
    corrector: LiveCorrector
    recorder: LiveRecorder | None
    scale: float
    built: bool  # the recording collection (and rig) were made for this session
    detached: list[tuple[bpy.types.Object, Any, Any]]  # (empty, action, slot) given back on stop
    status: str = "running"
    lost_since: float | None = None
    drops: int = 0
    shown: int = 0
    last_time: float | None = None  # LSL timestamp of the newest sample shown (sender's clock)
    latencies: collections.deque = dataclasses.field(default_factory=lambda: collections.deque(maxlen=_WINDOW))
    _next_retry: float = 0.0
    _next_clock: float = 0.0

    def latency_ms(self) -> tuple[float, float] | None:
        """(median, 99th percentile) of the recent latencies in ms, None before the first sample."""
        if not self.latencies:
            return None
        arr = np.asarray(self.latencies) * 1000.0
        return float(np.median(arr)), float(np.percentile(arr, 99))


def active_session() -> LiveSession | None:
    return _SESSION


def _local_clock() -> float:
    import pylsl

    return pylsl.local_clock()


def _detach_actions(obs: Sequence[bpy.types.Object]) -> list[tuple[bpy.types.Object, Any, Any]]:
    out = []
    for ob in obs:
        anim = ob.animation_data
        if anim is not None and anim.action is not None:
            out.append((ob, anim.action, getattr(anim, "action_slot", None)))
            anim.action = None
    return out


def _reattach(detached: Sequence[tuple[bpy.types.Object, Any, Any]]) -> None:
    for ob, action, slot in detached:
        try:
            ob.animation_data.action = action
            if slot is not None:
                ob.animation_data.action_slot = slot
        except (ReferenceError, AttributeError):  # the object or action was deleted meanwhile
            pass


def _bind_recording(source: LiveSource, seconds: float, name: str) -> tuple[Any, Any]:
    block = source.collect(seconds)
    rec = block.as_recording(source.layout.coils, source.sample_rate or 1.0, name=name)
    return block, rec


def start_live(scene: bpy.types.Scene | None = None, *, name: str | None = None, stream_type: str | None = "EMA",
               recording: bpy.types.Collection | None = None, layout: str | None = None,
               bind_seconds: float = 1.0, record_path: str | Path | None = None,
               reference: Sequence[str] | str | None = None, occlusal: Sequence[str] | str | None = None,
               roles: Mapping[str, str] | None = None, timeout: float = 5.0, timer: bool = True) -> LiveSession:
    """Connect to a stream and drive a rig from it; returns the session (one at a time).

    ``recording`` None: the first ``bind_seconds`` of the stream become a recording
    collection ``EMA live <stream>`` with its rig (roles ``{role: coil}``, else
    detected), bound there.  Otherwise that collection's coil empties are driven
    (matched by coil name; it keeps its rig, or one is built).  ``reference`` /
    ``occlusal`` coils: live head correction and occlusal alignment, configured
    on the bind data.  ``record_path``: every sample (bind second included) goes
    to that EST file.  ``timer`` False: no ``bpy.app.timers`` tick (call
    :func:`tick` yourself, e.g. headless).  Raises ValueError/LiveError and then
    leaves the scene as it was.
    """
    global _SESSION
    if _SESSION is not None:
        raise LiveError(f"live mode already runs on {_SESSION.source.label}: stop it first")
    scene = scene or bpy.context.scene
    source = LiveSource(name or None, stream_type or None, layout=layout, timeout=timeout)
    source.open()
    built_name: str | None = None
    recorder: LiveRecorder | None = None
    try:
        lay = source.layout
        label = name or stream_type or "stream"
        if record_path:
            recorder = LiveRecorder(record_path, lay.coils, lay.orientation is not None, source.sample_rate,
                                    meta={"name": Path(record_path).stem, "stream": source.label})
        if recording is None:
            from ..plan.spec import RigSpec
            from .scene import build_scene

            block, bind = _bind_recording(source, bind_seconds, f"live {label}")
            if recorder is not None:
                recorder.append(block)
            corrector = LiveCorrector(bind, reference, occlusal)
            bind = corrector.bind
            spec = RigSpec.from_recording(bind, **({"roles": dict(roles)} if roles else {}))
            built_name = f"live {label}"
            collection, _ = build_scene(bind, spec, name=built_name, scene=scene, set_frame_range=False)
            built = True
        else:
            info = recording_info(recording)
            if not info:
                raise SettingsError(f"collection {recording.name!r} is not an EMA recording")
            if info.get("source") == "blender-armature":
                raise SettingsError(f"{recording.name}: coils that follow an armature cannot be driven live")
            collection, built = recording, False
            bind = _collection_bind(recording, scene) if (reference or occlusal) else None
            corrector = LiveCorrector(bind, reference, occlusal)
            from .rig import build_rig, rig_collections

            if not rig_collections(recording):
                build_rig(recording, scene=scene)
        by_name = find_coils(collection)
        coils = [by_name.get(c) for c in lay.coils]
        if not any(coils):
            raise SettingsError(f"{source.label}: none of its coils ({', '.join(lay.coils[:8])}) is in "
                             f"{collection.name}")
        scale = float(recording_info(collection).get("scale_m_per_mm", 0.001) or 0.001)
        detached = _detach_actions([ob for ob in coils if ob is not None])
    except BaseException:
        source.close()
        if recorder is not None:
            recorder.close()
            recorder.path.unlink(missing_ok=True)
        if built_name is not None:
            remove_recording(built_name)
        raise
    _SESSION = LiveSession(source=source, collection=collection, coils=coils, corrector=corrector,
                           recorder=recorder, scale=scale, built=built, detached=detached)
    if timer and not bpy.app.timers.is_registered(_timer):
        bpy.app.timers.register(_timer, first_interval=0.0)
    for handlers in (bpy.app.handlers.load_pre, bpy.app.handlers.undo_pre, bpy.app.handlers.redo_pre):
        if _stop_before_change not in handlers:
            handlers.append(_stop_before_change)
    return _SESSION


@bpy.app.handlers.persistent
def _stop_before_change(*_args: Any) -> None:
    """A file load or an undo step replaces the objects live mode holds: stop (and save) first."""
    if _SESSION is not None:
        stop_live()


def _collection_bind(coll: bpy.types.Collection, scene: bpy.types.Scene):
    from .rig_read import recording_from_collection

    rec, _ = recording_from_collection(coll, scene)
    return rec


def _apply(session: LiveSession, block) -> None:
    """Newest valid sample of each coil onto its empty (mm → scene units, axis → swing quaternion)."""
    valid = block.valid
    last = np.where(valid.any(axis=0), valid.shape[0] - 1 - np.argmax(valid[::-1], axis=0), -1)
    cols = np.arange(valid.shape[1])
    pos = block.positions[np.maximum(last, 0), cols] * session.scale
    quat = None
    if block.orientations is not None:
        quat = keys.swing_quaternions(block.orientations[np.maximum(last, 0), cols][None])[0]
    for c, ob in enumerate(session.coils):
        if ob is None or last[c] < 0:
            continue
        ob.location = pos[c]
        if quat is not None:
            ob.rotation_quaternion = quat[c]


def tick(view_layer: bpy.types.ViewLayer | None = None) -> int:
    """Read what arrived, record it, show the newest sample, evaluate; return the samples read."""
    session = _SESSION
    if session is None:
        return 0
    source = session.source
    if session.lost_since is not None:
        now = time.monotonic()
        if now < session._next_retry:
            return 0
        session._next_retry = now + _RETRY_S
        if not source.reconnect(0.05):
            return 0
        session.lost_since = None
        session.status = f"running (reconnected after {session.drops} drop{'s' * (session.drops > 1)})"
    blocks = []
    try:
        while True:
            block = source.pull(0.0)
            if block is None:
                break
            blocks.append(block)
    except StreamLost as exc:
        session.drops += 1
        session.lost_since = time.monotonic()
        session._next_retry = session.lost_since + _RETRY_S
        recorded = session.recorder.n_samples if session.recorder is not None else 0
        session.status = f"{exc}; looking for it again (recorded so far: {recorded} samples)"
    if not blocks:
        return 0
    from ...ema_bvh.live import LiveBlock

    block = blocks[0] if len(blocks) == 1 else LiveBlock.concat(blocks)
    block = session.corrector.apply(block, source.layout.coils, source.sample_rate or 1.0)
    if session.recorder is not None:
        session.recorder.append(block)
    _apply(session, block)
    (view_layer or bpy.context.view_layer).update()
    session.shown += 1
    now = time.monotonic()
    if now >= session._next_clock:  # LSL keeps estimating in the background: this only reads it
        session._next_clock = now + _CLOCK_S
        source.clock_offset_now(timeout=0.0)
    session.last_time = float(block.times[-1])
    session.latencies.append(_local_clock() - (session.last_time + source.clock_offset))
    return len(block)


def _timer() -> float | None:
    if _SESSION is None:
        return None
    try:
        tick()
    except Exception as exc:  # never leave a failing timer behind: stop and say why
        print(f"ema-rig live: {' | '.join(str(exc).splitlines())}; live mode stopped")
        stop_live()
        return None
    for window in getattr(bpy.context.window_manager, "windows", []):
        for area in window.screen.areas:
            if area.type == "VIEW_3D":
                area.tag_redraw()
    return TICK_S


def stop_live() -> dict[str, Any]:
    """Stop live mode: timer off, stream closed, recording written, the coils' actions given back."""
    global _SESSION
    session = _SESSION
    if session is None:
        raise LiveError("live mode is not running")
    _SESSION = None
    if bpy.app.timers.is_registered(_timer):
        bpy.app.timers.unregister(_timer)
    for handlers in (bpy.app.handlers.load_pre, bpy.app.handlers.undo_pre, bpy.app.handlers.redo_pre):
        if _stop_before_change in handlers:
            handlers.remove(_stop_before_change)
    session.source.close()
    _reattach(session.detached)
    path = session.recorder.close() if session.recorder is not None else None
    return {"samples": session.source.samples, "shown": session.shown, "drops": session.drops,
            "recorded": session.recorder.n_samples if session.recorder is not None else 0,
            "path": path, "latency_ms": session.latency_ms()}
