"""How well a built rig follows its coils, measured in Blender (the source paper's section 3.4, Figure 4).

For each tongue coil, the tongue vertex nearest to it at the bind frame (the
evaluated mesh at the rig's bind scene frame) is followed while the scene steps
through the recording's samples; the jaw coil is compared with the nearest
mandible vertex the same way.  Coil positions are the coil objects'
``matrix_world`` translations, vertices the evaluated mesh
(``evaluated.data.vertices[i].co``) times the object's ``matrix_world``; both
are divided by the recording's ``scale_m_per_mm`` to give mm in the head axes.
Validity per sample comes from the coils' ``ema_valid`` keys
(:func:`.rig_read.recording_from_collection`).

Samples: every sample up to :data:`MAX_SAMPLES` (4,000, about 4–15 s of
stepping), above that :data:`MAX_SAMPLES` evenly spread ones (always including
the first and last); the JSON says how many were used.  The scene frame is
restored afterwards; nothing in the file is changed.

In the same pass, every evaluated tongue vertex is checked against the maxilla
(:class:`.collision.MaxillaDepth`): the JSON's ``palate_penetration``
gives the share of used samples with any vertex deeper than
:data:`PENETRATION_TOLERANCE_MM` inside it and the deepest vertex (mm), and
whether the rig's collision Shrinkwraps were on.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import bpy
import numpy as np

from ...ema_bvh.errors import SettingsError
from ..geometry.roles import tongue_roles
from ..outputs.evaluate import (
    evaluate_leave_out,
    evaluate_tracking,
    leave_out_neighbours,
    leave_out_predictions,
    nearest_vertices,
    plot_tracking,
    write_json,
)
from .anim import evaluated_vertices, goto_frame
from .coils import find_coils, recording_info
from .export import resolve_rig
from .rig_read import recording_collection_of, rig_recording

__all__ = ["MAX_SAMPLES", "OFFSET_PROP", "RESULT_PROP", "Tracking", "evaluate_rig", "sample_rig", "save_evaluation",
           "store_result"]

#: Default ceiling on the number of samples stepped through.
MAX_SAMPLES = 4000
#: A tongue vertex this deep inside the maxilla (mm) counts as penetrating (below: contact, rounding).
PENETRATION_TOLERANCE_MM = 1e-3
#: Custom property of the rig collection holding the last evaluation's mean r.
RESULT_PROP = "ema_eval_mean_r"
#: Custom property of the rig collection holding the last evaluation's mean offset (mm).
OFFSET_PROP = "ema_eval_mean_offset_mm"


@dataclasses.dataclass
class Tracking:
    """Sampled trajectories of a rig: per role, coil and followed vertex in mm (head axes)."""

    times_s: np.ndarray  # (F,) EMA time of each used sample
    scene_frames: np.ndarray  # (F,) scene frame (with subframe) of each used sample
    samples: np.ndarray  # (F,) index of each used sample in the recording
    coil_mm: dict[str, np.ndarray]  # role -> (F, 3)
    vertex_mm: dict[str, np.ndarray]  # role -> (F, 3)
    vertex_index: dict[str, int]  # role -> vertex of the tongue (mandible for "jaw")
    valid: dict[str, np.ndarray]  # role -> (F,) bool
    n_samples: int  # samples in the recording
    name: str = ""
    penetration_mm: np.ndarray | None = None  # (F,) deepest tongue vertex inside the maxilla, mm (None: not measured)
    collision: bool = False  # the rig's collision Shrinkwraps were on
    leave_out: str | None = None  # the tongue role the rig was built without (still sampled)
    bind_coil_mm: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)  # role -> (3,) at the bind sample
    bind_vertex_mm: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)  # role -> (3,) followed vertex

    def _leave_out(self) -> dict[str, Any] | None:
        role = self.leave_out
        if role is None or role not in self.coil_mm:
            return None
        a, b = leave_out_neighbours(tongue_roles(self.coil_mm), role)
        mask = self.valid[role] & self.valid[a] & self.valid[b]
        return evaluate_leave_out(role, self.coil_mm[role], self.vertex_mm[role], mask, self.bind_coil_mm[role],
                                  self.bind_vertex_mm[role], (a, b), self.coil_mm[a], self.coil_mm[b],
                                  self.bind_coil_mm[a], self.bind_coil_mm[b])

    def baselines(self) -> dict[str, np.ndarray]:
        """The left-out coil's baseline predictions ``{name: (F, 3)}`` (empty without a left-out coil)."""
        role = self.leave_out
        if role is None or role not in self.coil_mm:
            return {}
        a, b = leave_out_neighbours(tongue_roles(self.coil_mm), role)
        mask = self.valid[role] & self.valid[a] & self.valid[b]
        preds = leave_out_predictions(self.coil_mm[role], self.coil_mm[a], self.coil_mm[b], mask,
                                      self.bind_coil_mm[role], self.bind_coil_mm[a], self.bind_coil_mm[b])
        preds["rig"] = self.vertex_mm[role] + self.bind_coil_mm[role] - self.bind_vertex_mm[role]
        return preds

    def evaluate(self) -> dict[str, Any]:
        """The :func:`..outputs.evaluate.evaluate_tracking` result plus what was sampled (and the ``leave_out`` entry)."""
        tongue = [r for r in self.coil_mm if r not in ("jaw", self.leave_out)]
        jaw = None
        if "jaw" in self.coil_mm:
            jaw = (self.coil_mm["jaw"], self.vertex_mm["jaw"], self.vertex_index["jaw"], self.valid["jaw"])
        result = evaluate_tracking({r: self.coil_mm[r] for r in tongue}, {r: self.vertex_mm[r] for r in tongue},
                                   {r: self.vertex_index[r] for r in tongue}, {r: self.valid[r] for r in tongue},
                                   jaw=jaw)
        left = self._leave_out()
        if left is not None:
            result["leave_out"] = left
        result["recording"] = self.name
        result["samples_used"] = len(self.samples)
        result["samples_total"] = int(self.n_samples)
        if self.penetration_mm is not None:
            d = self.penetration_mm
            result["palate_penetration"] = {
                "samples_share": float(np.mean(d > PENETRATION_TOLERANCE_MM)) if len(d) else 0.0,
                "max_depth_mm": float(d.max(initial=0.0)),
                "tolerance_mm": PENETRATION_TOLERANCE_MM,
                "collision": bool(self.collision),
            }
        return result

    def plot(self, path: str | os.PathLike, title: str | None = None) -> None:
        """Figure 4 (coil vs vertex per axis) as a PNG."""
        plot_tracking(self.times_s, self.coil_mm, self.vertex_mm, path,
                      title if title is not None else f"{self.name}: coil vs rig vertex", valid=self.valid,
                      predictions={self.leave_out: self.baselines()} if self.leave_out else None)


def _pick_samples(n: int, frames: int | Sequence[int] | None) -> np.ndarray:
    """Sample indices to use: all (≤ MAX_SAMPLES), ``frames`` evenly spread ones (an int) or the given ones."""
    if frames is None or isinstance(frames, (int, np.integer)):
        limit = MAX_SAMPLES if frames is None else int(frames)
        if limit < 2:
            raise SettingsError(f"need at least 2 samples to evaluate, got {limit}")
        if n <= limit:
            return np.arange(n)
        return np.unique(np.round(np.linspace(0, n - 1, limit)).astype(np.int64))
    idx = np.unique(np.asarray(list(frames), dtype=np.int64))
    if idx.size < 2 or idx[0] < 0 or idx[-1] >= n:
        raise SettingsError(f"samples to evaluate must be at least 2 indices in 0…{n - 1}")
    return idx


def _world(ob: bpy.types.Object) -> np.ndarray:
    return np.array(ob.matrix_world, dtype=np.float64)



def sample_rig(rig_or_collection: Any, *, frames: int | Sequence[int] | None = None, jaw: bool = True,
               scene: bpy.types.Scene | None = None, penetration: bool = True) -> Tracking:
    """Step the scene through the recording and collect coil and followed-vertex trajectories (mm).

    ``frames``: None = every sample up to :data:`MAX_SAMPLES`, else that many
    evenly spread; an int N = at most N evenly spread samples; a sequence =
    those sample indices (0-based).  ``jaw`` adds the jaw coil vs its nearest
    mandible vertex when the rig has a jaw.  ``penetration`` also measures the
    tongue's depth inside the maxilla at each used sample.
    """
    rig = resolve_rig(rig_or_collection)
    scene = scene or bpy.context.scene
    if scene != bpy.context.scene:
        raise SettingsError("sample_rig works on the active scene")
    coll = recording_collection_of(rig)
    info = recording_info(coll)
    s = float(info.get("scale_m_per_mm", rig.scale))
    rec, all_frames = rig_recording(rig, scene)
    idx = _pick_samples(len(all_frames), frames)
    roles = {r: rig.spec.roles[r] for r in tongue_roles(rig.spec.roles)}  # a left-out coil too: it is measured
    with_jaw = jaw and rig.jaw_pivot is not None and rig.mandible is not None and "jaw" in rig.spec.roles
    if with_jaw:
        roles["jaw"] = rig.spec.roles["jaw"]
    coils = find_coils(coll)
    missing = sorted(c for c in roles.values() if c not in coils)
    if missing:
        raise SettingsError(f"the rig's coils {missing} are not in recording {coll.name!r}")
    order = list(roles)
    coil_obs = [coils[roles[r]] for r in order]
    tongue, mandible = rig.tongue, rig.mandible
    old = scene.frame_current + scene.frame_subframe
    depsgraph = bpy.context.evaluated_depsgraph_get()
    try:
        goto_frame(scene, rig.bind_scene_frame)
        bind = {r: _world(ob)[:3, 3] for r, ob in zip(order, coil_obs, strict=True)}
        verts_bind = evaluated_vertices(tongue, depsgraph)
        near = nearest_vertices(verts_bind, {r: bind[r] for r in order if r != "jaw"})
        bind_vertex = {r: verts_bind[near[r]] / s for r in order if r != "jaw"}
        if with_jaw:
            near.update(nearest_vertices(evaluated_vertices(mandible, depsgraph), {"jaw": bind["jaw"]}))
        jaw_local = np.array(mandible.data.vertices[near["jaw"]].co[:], dtype=np.float64) if with_jaw else None
        on_tongue = [r for r in order if r != "jaw"]
        tongue_idx = [near[r] for r in on_tongue]
        coil_pos = np.empty((len(idx), len(order), 3))
        vert_pos = np.empty((len(idx), len(order), 3))
        buf = np.empty(3 * len(tongue.data.vertices), dtype=np.float32)  # the tongue's read, every sample
        depth = None
        if penetration and rig.maxilla is not None:
            from .collision import find_collision
            from .penetration import MaxillaDepth

            measure, depth = MaxillaDepth(rig), np.zeros(len(idx))
        for k, i in enumerate(idx):
            goto_frame(scene, float(all_frames[i]))
            coil_pos[k] = [ob.matrix_world.translation[:] for ob in coil_obs]
            vert_pos[k, :len(tongue_idx)] = evaluated_vertices(tongue, depsgraph, index=tongue_idx, buf=buf)
            if with_jaw:
                mj = np.array(mandible.matrix_world)
                vert_pos[k, -1] = mj[:3, :3] @ jaw_local + mj[:3, 3]
            if depth is not None:
                depth[k] = measure(depsgraph).max(initial=0.0)
    finally:
        goto_frame(scene, old)
    coil_pos /= s
    vert_pos /= s
    col = {c: j for j, c in enumerate(rec.coils)}
    return Tracking(
        times_s=np.asarray(rec.times[idx], dtype=np.float64), scene_frames=np.asarray(all_frames[idx]),
        samples=idx, coil_mm={r: coil_pos[:, j] for j, r in enumerate(order)},
        vertex_mm={r: vert_pos[:, j] for j, r in enumerate(order)}, vertex_index={r: int(near[r]) for r in order},
        valid={r: np.asarray(rec.valid[idx, col[roles[r]]], dtype=bool) for r in order},
        n_samples=len(all_frames), name=str(info.get("name", coll.name)), penetration_mm=depth,
        collision=depth is not None and bool(find_collision(rig)), leave_out=rig.spec.leave_out,
        bind_coil_mm={r: np.asarray(v, dtype=np.float64) / s for r, v in bind.items()}, bind_vertex_mm=bind_vertex)


def evaluate_rig(rig_or_collection: Any, *, frames: int | Sequence[int] | None = None, jaw: bool = True,
                 scene: bpy.types.Scene | None = None, penetration: bool = True) -> dict[str, Any]:
    """The tracking evaluation of a rig as the JSON-ready dict of :func:`..outputs.evaluate.evaluate_tracking`.

    Schema: ``{"mean_r", "mean_offset_mm", "coils": {role: {"vertex", "r",
    "offset_mm", "rmse_mm"}}, …}`` plus ``recording``, ``samples_used`` and
    ``samples_total`` and ``palate_penetration`` (``samples_share``, ``max_depth_mm``, ``tolerance_mm``,
    ``collision``).  See :func:`sample_rig` for ``frames``, ``jaw`` and ``penetration``.
    """
    return sample_rig(rig_or_collection, frames=frames, jaw=jaw, scene=scene, penetration=penetration).evaluate()


def store_result(rig_or_collection: Any, result: dict[str, Any]) -> None:
    """Keep the mean r and mean offset (mm) on the rig collection for the panel (NaN when undefined)."""
    rig = resolve_rig(rig_or_collection)
    mean_r, offset = result.get("mean_r"), result.get("mean_offset_mm")
    rig.collection[RESULT_PROP] = float("nan") if mean_r is None else float(mean_r)
    rig.collection[OFFSET_PROP] = float("nan") if offset is None else float(offset)


def save_evaluation(rig_or_collection: Any, json_path: str | os.PathLike | None = None,
                    plot_path: str | os.PathLike | None = None, *, frames: int | Sequence[int] | None = None,
                    jaw: bool = True, store: bool = True, leave_out: str | None = None,
                    meshes: Any = None) -> tuple[dict[str, Any], Tracking]:
    """Evaluate, write the JSON and/or the Figure 4 PNG, keep the mean r on the rig; returns both.

    Both paths are checked before the (slow) stepping, and written atomically.
    ``leave_out`` (a tongue role): the rig is rebuilt without that coil hooked
    (``meshes`` as for :func:`.rig.build_rig`, for parts not stored in the
    spec), evaluated with the ``leave_out`` entry, and then rebuilt as it was.
    """
    for path, suffix in ((json_path, ".json"), (plot_path, ".png")):
        if path is not None:
            p = Path(path)
            if p.suffix.lower() != suffix:
                raise SettingsError(f"{path}: expected a {suffix} file")
            if not p.expanduser().resolve().parent.is_dir():
                raise SettingsError(f"{path}: folder {p.expanduser().resolve().parent} does not exist")
    if leave_out is not None:
        return _save_left_out(rig_or_collection, json_path, plot_path, frames=frames, jaw=jaw, leave_out=leave_out,
                              meshes=meshes)
    result, tracking = _sample_and_write(rig_or_collection, json_path, plot_path, frames, jaw)
    if store:
        store_result(rig_or_collection, result)
    return result, tracking


def _sample_and_write(rig: Any, json_path: Any, plot_path: Any, frames: Any, jaw: bool,
                      ) -> tuple[dict[str, Any], Tracking]:
    tracking = sample_rig(rig, frames=frames, jaw=jaw)
    result = tracking.evaluate()
    if plot_path is not None:
        tracking.plot(plot_path)
    if json_path is not None:
        write_json(result, json_path)
    return result, tracking


def _save_left_out(rig_or_collection: Any, json_path: Any, plot_path: Any, *, frames: Any, jaw: bool,
                   leave_out: str, meshes: Any) -> tuple[dict[str, Any], Tracking]:
    from ..geometry.roles import role_key
    from .rig import build_rig

    rig = resolve_rig(rig_or_collection)
    coll = recording_collection_of(rig)
    spec = rig.spec
    role = role_key(leave_out, "leave_out")
    if spec.leave_out == role:
        return save_evaluation(rig, json_path, plot_path, frames=frames, jaw=jaw, store=False)
    left = dataclasses.replace(spec, leave_out=role)  # validated: a tongue role with a coil
    rec, _ = rig_recording(rig)
    try:
        result, tracking = _sample_and_write(build_rig(coll, left, meshes=meshes, recording=rec), json_path, plot_path, frames, jaw)
    finally:
        build_rig(coll, spec, meshes=meshes, recording=rec)  # the rig as it was
    return result, tracking
