"""``ema-rig export REC -o page.html``: the rig's .glb and its sound in one self-contained web page (bpy).

The .glb comes from :func:`.export.export_gltf` (written to a temporary file
and removed); the page from :func:`..outputs.web_page.write_page`.  The sound and labels
are found next to the recording's source file unless given.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import bpy

from ...ema_bvh.labels import LABEL_SUFFIXES, find_companion, read_labels
from ..outputs.web_page import check_html_path, write_page
from .coils import recording_info
from .export import export_gltf, resolve_rig

__all__ = ["export_page"]



def export_page(rig: Any, out_path: str | os.PathLike, *, wav: str | os.PathLike | bool | None = None,
                labels: str | os.PathLike | Sequence[Any] | bool | None = None, audio_start_s: float = 0.0,
                frame_step: int | None = None, markers: bool = True, title: str | None = None) -> Path:
    """Write ``rig`` as a web page with its sound; ``wav``/``labels``: a file, False for none, None to look
    next to the recording's source file.  Audio sample 0 plays at EMA time ``audio_start_s`` after the
    first sample."""
    out = check_html_path(out_path)
    rig = resolve_rig(rig)
    coll = rig.recording_collection
    info = recording_info(coll)
    src = str(info.get("file", ""))
    if wav is None:
        wav = find_companion(src, (".wav",)) if src else None
    if labels is None:
        labels = find_companion(src, LABEL_SUFFIXES) if src else None
    wav_path = Path(wav) if wav not in (None, False, True) else None
    labs = list(read_labels(labels) if isinstance(labels, str | os.PathLike) else (labels or []))
    scene = bpy.context.scene
    fps = scene.render.fps / scene.render.fps_base
    with tempfile.TemporaryDirectory(prefix="ema-page-") as tmp:
        glb = export_gltf(rig, Path(tmp) / "rig.glb", frame_step=frame_step, markers=markers)
        return write_page(glb, out, wav=wav_path, labels=labs, audio_start_s=audio_start_s, fps=fps,
                          title=title or str(info.get("name") or rig.collection.name),
                          duration_s=float(info["duration_s"]) if "duration_s" in info else None)
