"""One self-contained web page that plays an exported rig with its sound (no bpy, no network at view time).

The page holds the ``.glb`` (:mod:`..blender.export`) and the sound as base64, the label
tier as JSON and the viewer: ``web/viewer.min.js``, three.js with its
GLTFLoader and ``web/player.js`` bundled by ``web/build.sh`` (esbuild, at
development time; the three.js MIT licence heads the file).  The player's
animation clock is the audio element's clock while the sound plays (the
wall clock at the chosen speed without sound), so picture and sound stay in
step at 0.25×–1×.  Controls: play/pause, a scrubber, speed, the current
label, sagittal and oblique cameras.  ``page.html#t=1.25`` opens paused at
1.25 s; ``#selftest`` makes the page measure itself for the browser test
(``<pre id="selftest">`` with JSON: pixels changed between two times, the
largest lag of the animation behind the audio clock while playing).
"""

from __future__ import annotations

import base64
import html
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .paths import check_output_path

__all__ = ["VIEWER_JS", "check_html_path", "write_page"]

VIEWER_JS = Path(__file__).with_name("web") / "viewer.min.js"

_PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{title}</title>
<style>
body {{ margin: 0; font: 14px system-ui, sans-serif; background: #f4f4f4; color: #222; }}
main {{ max-width: 960px; margin: 0 auto; padding: 12px; }}
canvas {{ width: 100%; aspect-ratio: 16 / 9; display: block; background: #d8d8d8; }}
.bar {{ display: flex; gap: 8px; align-items: center; margin: 8px 0; flex-wrap: wrap; }}
#scrub {{ flex: 1; min-width: 200px; }}
#label {{ font-size: 20px; min-height: 28px; text-align: center; }}
small {{ color: #666; }}
#tier {{ position: relative; height: 22px; background: #fff; border: 1px solid #ccc; margin: 4px 0; }}
#tier span {{ position: absolute; top: 0; bottom: 0; border-left: 1px solid #999; overflow: hidden;
  font-size: 12px; line-height: 22px; text-align: center; cursor: pointer; white-space: nowrap; }}
</style></head>
<body><main>
<h1 style="font-size:18px">{title}</h1>
<canvas id="view" width="960" height="540"></canvas>
<div id="label"></div>
<div class="bar">
<button id="play">play</button>
<input id="scrub" type="range" min="0" max="1" step="0.04" value="0">
<span id="time">0.00 s</span>
<label>speed <select id="speed"><option value="0.25">0.25×</option><option value="0.5">0.5×</option>
<option value="0.75">0.75×</option><option value="1" selected>1×</option></select></label>
<button id="sagittal">sagittal</button><button id="oblique">oblique</button>
</div>
<div id="tier" title="labels"></div>
<small>Face to the left in the sagittal view. Link to a moment: add <code>#t=1.25</code> to the address.
Made with ema-rig; viewer: three.js (MIT).</small>
<audio id="audio" preload="auto"></audio>
</main>
<script>window.emaErrors = []; addEventListener("error", (e) => emaErrors.push(String(e.message)));
addEventListener("unhandledrejection", (e) => emaErrors.push(String(e.reason)));
(function () {{ const ce = console.error; console.error = (...a) => {{ emaErrors.push(a.join(" ")); ce(...a); }}; }})();
</script>
<script>{viewer}</script>
<script>EmaPlayer.start({data});</script>
</body></html>
"""


def check_html_path(path: str | os.PathLike) -> Path:
    """The absolute output path; ValueError unless it ends in ``.html`` in an existing folder."""
    return check_output_path(path, (".html", ".htm"), "an .html file")


def write_page(glb: bytes | str | os.PathLike, out_path: str | os.PathLike, *,
               wav: str | os.PathLike | None = None, labels: Sequence[Any] = (), audio_start_s: float = 0.0,
               title: str = "EMA recording", fps: float = 25.0, duration_s: float | None = None) -> Path:
    """Write the page for ``glb`` (bytes or a .glb file) with the sound ``wav`` and ``labels``.

    Labels are on the audio clock; audio sample 0 is animation time ``audio_start_s`` (s after the
    first frame); the player reads the animation time as audio time + that offset.
    Written atomically (a temporary name, renamed when complete).
    """
    out = check_html_path(out_path)
    data_glb = glb if isinstance(glb, bytes) else Path(glb).read_bytes()
    payload: dict[str, Any] = {
        "glb": base64.b64encode(data_glb).decode("ascii"),
        "audio": base64.b64encode(Path(wav).read_bytes()).decode("ascii") if wav is not None else None,
        "labels": [[lab.start_s + audio_start_s, lab.end_s + audio_start_s, lab.text] for lab in labels],
        "audioStart": float(audio_start_s),
        "fps": float(fps),
        "duration": duration_s,
    }
    viewer = VIEWER_JS.read_text(encoding="utf-8").replace("</script", "<\\/script")
    text = _PAGE.format(title=html.escape(title), viewer=viewer,
                        data=json.dumps(payload).replace("</", "<\\/"))
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return out
