"""What the tongue's modifiers after the Armature add (e.g. the collision Shrinkwrap), as glTF morph targets.

A glTF skin only blends bone matrices, so a Shrinkwrap that pushes the tongue
out of the palate would be lost.  Per exported frame, the difference between
the live evaluated tongue and the skin alone (the baked copy) is taken back
through the skinning: Blender's Armature deform is affine per vertex,
``p' = Σ ŵ_j D_j p`` (ŵ = weights normalised per vertex), so a rest-space
offset ``d`` moves the result by ``L·d`` with ``L = Σ ŵ_j D_j[:3, :3]``, and
``d = L⁻¹·(live - skinned)`` is exact.  Each frame that needs one gets a shape
key (a morph target, applied before the skin as in Blender) with weight 1 on
its own frame and 0 on every other (the weights are keyed in the .glb itself).
"""

from __future__ import annotations

from collections.abc import Sequence

import bpy
import numpy as np

from ...ema_bvh.errors import SettingsError
from .anim import evaluated_vertices

__all__ = ["RESIDUAL_MM", "add_residual_keys", "extra_modifiers", "residual_offsets", "skin_weights"]

#: Vertices that the extra modifiers move by less than this (mm) keep the skinned position.
RESIDUAL_MM = 1e-4


def extra_modifiers(tongue: bpy.types.Object) -> list[bpy.types.Modifier]:
    """The tongue's active (viewport) modifiers other than the Armature."""
    return [m for m in tongue.modifiers if m.type != "ARMATURE" and m.show_viewport]


def skin_weights(ob: bpy.types.Object, bones: Sequence[str]) -> np.ndarray:
    """``(V, B)`` vertex-group weights of the deform bones, normalised per vertex as the Armature does.

    Vertices with (almost) no weight stay where they are in Blender; their rows are 0.
    """
    column = {g.index: bones.index(g.name) for g in ob.vertex_groups if g.name in bones}
    w = np.zeros((len(ob.data.vertices), len(bones)))
    for v in ob.data.vertices:
        for g in v.groups:
            b = column.get(g.group)
            if b is not None:
                w[v.index, b] = g.weight
    total = w.sum(axis=1, keepdims=True)
    return np.where(total > 1e-4, w / np.maximum(total, 1e-12), 0.0)



def residual_offsets(live: bpy.types.Object, skinned: bpy.types.Object, scene: bpy.types.Scene,
                     frames: np.ndarray, deform: np.ndarray, weights: np.ndarray, scale: float,
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Rest-space offsets that make the skinned copy match the live tongue, per frame that needs them.

    ``deform`` ``(F, B, 4, 4)``: each bone's deform matrix ``pose · rest⁻¹`` in the
    tongue's local space; ``scale`` Blender units per mm.  Returns ``(indices into
    frames (K,), offsets (K, V, 3) local units)``.
    """
    n = len(live.data.vertices)
    if len(skinned.data.vertices) != n:
        raise SettingsError("the tongue copy does not have the live tongue's vertices")
    buf = np.empty(3 * n, dtype=np.float32)
    to_local = np.linalg.inv(np.array(live.matrix_world)[:3, :3])
    keep_idx, keep = [], []
    moving = weights.sum(axis=1) > 0
    for k, f in enumerate(frames):
        scene.frame_set(int(f))
        depsgraph = bpy.context.evaluated_depsgraph_get()
        diff = evaluated_vertices(live, depsgraph, buf=buf) - evaluated_vertices(skinned, depsgraph, buf=buf)
        moved = np.flatnonzero(np.linalg.norm(diff, axis=1) > RESIDUAL_MM * scale)
        if not len(moved):
            continue
        local = diff[moved] @ to_local.T
        lin = np.einsum("vb,bij->vij", weights[moved], deform[k, :, :3, :3])
        lin[~moving[moved]] = np.eye(3)  # unweighted vertices are not deformed
        offsets = np.zeros((n, 3))
        offsets[moved] = np.linalg.solve(lin, local[..., None])[..., 0]
        keep_idx.append(k)
        keep.append(offsets)
    if not keep:
        return np.zeros(0, dtype=np.int64), np.zeros((0, n, 3))
    return np.array(keep_idx, dtype=np.int64), np.array(keep)


def add_residual_keys(ob: bpy.types.Object, frames: np.ndarray, which: np.ndarray, offsets: np.ndarray,
                      ) -> np.ndarray | None:
    """One static shape key per frame in ``which`` (offsets added to the rest shape); their weights.

    ``ob`` must own its mesh data (a copy).  Returns the morph weights ``(F, K)``
    (1 for a key on its own frame, else 0) for :func:`..outputs.glb.add_weights_animation`,
    or None when no frame needs a key.  The keys are not animated in Blender (see :mod:`..outputs.glb`).
    """
    if not len(which):
        return None
    me = ob.data
    rest = np.empty(3 * len(me.vertices), dtype=np.float32)
    me.vertices.foreach_get("co", rest)
    rest = rest.reshape(-1, 3).astype(np.float64)
    ob.shape_key_add(name="Basis", from_mix=False)
    for k, off in zip(which, offsets, strict=True):
        block = ob.shape_key_add(name=f"residual {int(frames[k])}", from_mix=False)
        block.data.foreach_set("co", (rest + off).astype(np.float32).ravel())
        block.value = 0.0
    weights = np.zeros((len(frames), len(which)))
    weights[which, np.arange(len(which))] = 1.0
    return weights
