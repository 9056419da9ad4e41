"""Read BVH files (multi-root EMA files, the single-root dummy layout, nested skeletons) into a Recording.

Every node becomes a "coil" except a channel-less ROOT that only groups
children (Blender's ``ROOT __0``).  World positions come from forward
kinematics, reading position channels as the node's full local position
(OFFSET included, undeclared axes 0: Blender's reading: docs/formats.md, *BVH input*), so the
flat EMA layouts give the channel values directly.  The coil axis is the world
rotation applied to the rest direction (End Site, else the mean child offset,
else +Y as Blender does).  Bad input raises only :class:`EmaFormatError`.
"""

from __future__ import annotations

import io
import math
import os
import re
import warnings

import numpy as np

from ._files import read_input
from ._fixed_rows import fixed_rows
from ._scan import line_at
from .bvh_syntax import INTEGER, NUMBER, Channels, Node, Tokens, column_index, parse_hierarchy, show_token
from .bvh_write import unique_names
from .errors import EmaFormatError, SettingsError
from .orientation import BVH_TO_CANONICAL, apply_euler, euler_matrices
from .recording import Recording

__all__ = ["read_bvh"]

_TOKEN = re.compile(rb"\S+")
_DEG_PER_RAD = 180.0 / math.pi


#: a file may expand to at most this many bytes of arrays per byte of file (plus _MEMORY_FLOOR)
_MEMORY_FACTOR, _MEMORY_FLOOR = 32, 256 << 20
_BLOCK_FRAMES = 4096  # frames of node positions and rotations worked on at a time


_NO_CHANNELS = Channels([], (), (), (), "")


def _diagnose(path, body: bytes, first_line: int, n_cols: int, frames: int, frames_line: int, why: str):
    """Find the first bad motion line (slow, only after the fast parser failed) and raise."""
    rows = 0
    first_row = last_row = None
    for k, raw in enumerate(body.split(b"\n")):
        tokens = raw.split()
        if not tokens:
            continue
        line = first_line + k
        first_row = first_row or line
        last_row = line
        rows += 1
        if rows > frames:
            raise EmaFormatError(path, f"more motion rows than 'Frames: {frames}' (line {frames_line}) declares",
                                 line=line)
        if len(tokens) != n_cols:
            raise EmaFormatError(path, f"motion row {rows} has {len(tokens)} values, the hierarchy "
                                       f"declares {n_cols} channels", line=line)
        for j, t in enumerate(tokens):
            text = t.decode("latin-1")
            if not NUMBER.fullmatch(text):
                raise EmaFormatError(path, f"motion row {rows}, value {j + 1}: not a number: {text[:40]!r}",
                                     line=line)
    if rows < frames:
        where = f"lines {first_row}–{last_row}" if rows else "none"
        raise EmaFormatError(
            path, f"truncated motion data: 'Frames: {frames}' (line {frames_line}) declares {frames} frames "
                  f"but only {rows} rows follow ({where})", line=first_line + body.count(b"\n"))
    raise EmaFormatError(path, f"could not parse the motion data: {why}", line=first_line)


def _rest_directions(nodes: list[Node]) -> np.ndarray:
    """``(N, 3)`` unit rest direction per node: End Site, else the mean child offset, else +Y."""
    rest = np.zeros((len(nodes), 3))
    for i, node in enumerate(nodes):
        if node.end_site is not None:
            rest[i] = node.end_site
        elif node.children:
            rest[i] = np.mean([nodes[c].offset for c in node.children], axis=0)
    length = np.linalg.norm(rest, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(length > 0, rest / length, np.array([0.0, 1.0, 0.0]))


def _motion(path, tok: Tokens, n_cols: int) -> tuple[np.ndarray, float]:
    """``Frames: n`` and ``Frame Time: t`` after MOTION, then the motion rows as ``(n, n_cols)``."""
    data = tok.data
    words = _TOKEN.finditer(data, tok.motion)
    next(words)  # MOTION itself

    def take(expected: str) -> tuple[bytes, int]:
        m = next(words, None)
        if m is None:
            raise tok.error_at(len(data), f"unexpected end of file, expected {expected}")
        return m.group(), m.start()

    def number(what: str, integer: bool) -> tuple[float, int]:
        word, off = take(what)
        text = word.decode("latin-1")
        if integer and INTEGER.fullmatch(text):
            return int(text), off
        if not integer and NUMBER.fullmatch(text) and math.isfinite(float(text)):
            return float(text), off
        kind = "a non-negative integer" if integer else "a finite number"
        raise tok.error_at(off, f"expected {what} ({kind}), found {show_token(word)}")

    word, off = take("Frames:")
    if word.lower() != b"frames:":
        raise tok.error_at(off, f"expected 'Frames:' after MOTION, found {show_token(word)}")
    frames_line = line_at(data, off)
    frames, _ = number("the frame count", integer=True)
    for expected in (b"frame", b"time:"):
        word, off = take("'Frame Time:'")
        if word.lower() != expected:
            raise tok.error_at(off, f"expected 'Frame Time:', found {show_token(word)}")
    frame_time, off = number("the frame time in seconds", integer=False)
    if frame_time <= 0:
        raise tok.error_at(off, f"Frame Time must be positive, found {frame_time!r}")
    if n_cols == 0:
        raise tok.error_at(off, "the hierarchy declares no motion channels")
    end = _TOKEN.match(data, off).end()
    body = data[end:]
    first_line = line_at(data, end)
    values = fixed_rows(body, frames, n_cols)  # write_bvh's layout, about twice as fast; else None
    if values is not None:
        return values, frame_time
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            values = np.loadtxt(io.BytesIO(body), dtype=np.float64, comments=None, ndmin=2)
        why = f"found {values.shape[0]} rows of {values.shape[1]} values"
        ok = values.shape == (frames, n_cols) or (frames == 0 and values.size == 0)
    except (ValueError, UnicodeError, OverflowError) as exc:
        ok, why = False, str(exc)
    if not ok:
        _diagnose(path, body, first_line, n_cols, frames, frames_line, why)
    return values.reshape(frames, n_cols), frame_time


def _check_expansion(path, n_frames: int, n_nodes: int, file_size: int) -> None:
    """Refuse hierarchies whose arrays would be out of all proportion to the file (e.g. 10^5 bare nodes)."""
    # coil positions and axes (at most one coil per node) as float64, with room to spare: the world
    # positions of every node are only held for one block of frames (_coil_motion)
    need = n_frames * n_nodes * 3 * 8 * 3
    if need > _MEMORY_FACTOR * file_size + _MEMORY_FLOOR:
        raise EmaFormatError(path, f"{n_nodes} nodes over {n_frames} frames would need {need / 2**20:.0f} MB of "
                             f"arrays for a {file_size}-byte file: the hierarchy declares far more nodes than "
                             "its motion data moves")


def _local_positions(nodes: list[Node], values: np.ndarray) -> np.ndarray:
    """``(F, N, 3)`` local position per node: the OFFSET, or the position channels (undeclared axes 0)."""
    local = np.empty((values.shape[0], len(nodes), 3))
    local[:] = np.array([n.offset for n in nodes], dtype=np.float64).reshape(len(nodes), 3)
    groups: dict[int, tuple[Channels, list[int], list[int]]] = {}  # per CHANNELS line: nodes, first columns
    for i, node in enumerate(nodes):
        if node.spec is not None and node.spec.positions:
            group = groups.setdefault(id(node.spec), (node.spec, [], []))
            group[1].append(i)
            group[2].append(node.first_col)
    for spec, idx, first in groups.values():
        where = column_index(idx)
        local[:, where] = 0.0
        first_col = np.array(first)
        for ax, k in spec.positions:
            local[:, where, ax] = values[:, first_col + k]
    return local


def _world_rotations(nodes: list[Node], values: np.ndarray, rotation: str) -> dict[int, np.ndarray]:
    """``{node: (F, 3, 3)}`` world rotation of every node that some ancestor (or itself) rotates.

    Only nodes with children rotate (a leaf's rotation only turns its own axis);
    in ``"normal"`` mode rotation channels hold axis components and rotate nothing.
    """
    rots: dict[int, np.ndarray] = {}
    for i, node in enumerate(nodes):
        parent_rot = rots.get(node.parent) if node.parent is not None else None
        own = None
        if node.children and rotation != "normal" and node.rotates:
            own = euler_matrices(node.rotation_order, values[:, node.rotation_columns])
        rot = own if parent_rot is None else parent_rot if own is None else parent_rot @ own
        if rot is not None:
            rots[i] = rot
    return rots


def _world_positions(nodes: list[Node], local: np.ndarray, rots: dict[int, np.ndarray]) -> np.ndarray:
    """World positions ``(F, N, 3)``, computed in place of ``local`` level by level from the roots."""
    levels: dict[int, list[int]] = {}
    for i, node in enumerate(nodes):
        if node.parent is not None:
            levels.setdefault(node.depth, []).append(i)
    for depth in sorted(levels):
        plain = [i for i in levels[depth] if nodes[i].parent not in rots and not _at_origin(nodes, nodes[i].parent)]
        parents = [nodes[i].parent for i in plain]
        if plain and parents.count(parents[0]) == len(parents):  # siblings: one parent
            local[:, column_index(plain)] += local[:, parents[0], None]
        elif plain:
            local[:, column_index(plain)] += local[:, parents]
        for i in levels[depth]:
            p = nodes[i].parent
            if p in rots:
                local[:, i] = local[:, p] + np.einsum("fij,fj->fi", rots[p], local[:, i])
    return local


def _to_file_axes(v: np.ndarray, axis_map: np.ndarray, scale: float, out: np.ndarray) -> np.ndarray:
    """``out`` = ``v @ axis_map.T * scale`` for vectors ``v`` (..., 3) and a signed permutation ``axis_map``."""
    for i in range(3):
        j = int(np.flatnonzero(axis_map[i])[0])
        np.multiply(v[..., j], axis_map[i, j] * scale, out=out[..., i])
    return out


def _at_origin(nodes: list[Node], i: int) -> bool:
    """Whether node ``i`` is a channel-less ROOT at the origin (its children need no offsetting)."""
    node = nodes[i]
    return node.parent is None and node.spec is None and node.offset == (0.0, 0.0, 0.0)


def _coil_axes(nodes: list[Node], coils: list[int], values: np.ndarray, rots: dict[int, np.ndarray],
               rotation: str) -> tuple[np.ndarray, np.ndarray | None]:
    """``(F, C, 3)`` coil axis per coil (BVH axes) and, in ``"normal"`` mode, the norms of the raw channels.

    The axis is the node's world rotation applied to its rest direction; in
    ``"normal"`` mode the normalised rotation channels themselves.
    """
    rest = _rest_directions(nodes)
    out = np.empty((values.shape[0], len(coils), 3))
    normal, plain = [], []
    by_spec: dict[int, tuple[Channels, list[tuple[int, int]]]] = {}  # leaves turned by their own channels
    for j, i in enumerate(coils):
        node = nodes[i]
        parent_rot = rots.get(node.parent) if node.parent is not None else None
        rotates = node.rotates
        if rotation == "normal" and rotates:
            normal.append((j, i))
        elif node.children and i in rots:
            out[:, j] = rots[i] @ rest[i]
        elif rotates and parent_rot is None:
            by_spec.setdefault(id(node.spec), (node.spec, []))[1].append((j, i))
        elif rotates:
            v = apply_euler(node.rotation_order, values[:, node.rotation_columns], rest[i])
            out[:, j] = np.einsum("fij,fj->fi", parent_rot, v)
        elif parent_rot is not None:
            out[:, j] = parent_rot @ rest[i]
        else:
            plain.append((j, i))
    for spec, group in by_spec.values():
        js, idx = [j for j, _ in group], [i for _, i in group]
        columns = np.array([nodes[i].first_col for i in idx])[:, None] + np.array(spec.rotations)
        out[:, column_index(js)] = apply_euler(spec.order, values[:, columns], rest[idx])  # angles (F, k, 3)
    if plain:
        out[:, [j for j, _ in plain]] = rest[[i for _, i in plain]]
    norms = None
    if normal:
        comp = np.zeros((values.shape[0], len(normal), 3))
        for g, (_, i) in enumerate(normal):
            node = nodes[i]
            for k, (kind, ax) in enumerate(node.kinds):
                if kind == "rotation":
                    comp[:, g, ax] = values[:, node.first_col + k]
        norms = np.linalg.norm(comp, axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            out[:, [j for j, _ in normal]] = comp / norms[..., None]
    return out, norms


def _coil_motion(nodes: list[Node], coils: list[int], values: np.ndarray, rotation: str, axis_map: np.ndarray,
                 scale: float) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Coil positions and axes ``(F, C, 3)`` in the file's canonical axes, and the raw norms in ``"normal"`` mode.

    Computed block by block of :data:`_BLOCK_FRAMES` frames (every step is frame by frame), so the world
    positions and rotations of all nodes are never held for the whole file and stay in the CPU cache.
    """
    n_frames = values.shape[0]
    positions = np.empty((n_frames, len(coils), 3))
    turned = any(n.rotates for n in nodes) and rotation != "none"
    orientations = np.empty((n_frames, len(coils), 3)) if turned else None
    normal_norms = None
    where = column_index(coils)
    for a in range(0, max(n_frames, 1), _BLOCK_FRAMES):  # once for no frames, for the shapes
        block = values[a:a + _BLOCK_FRAMES]
        rots = _world_rotations(nodes, block, rotation)
        world = _world_positions(nodes, _local_positions(nodes, block), rots)
        _to_file_axes(world[:, where], axis_map, scale, positions[a:a + _BLOCK_FRAMES])
        if orientations is not None:
            axes, norms = _coil_axes(nodes, coils, block, rots, rotation)
            _to_file_axes(axes, axis_map, 1.0, orientations[a:a + _BLOCK_FRAMES])
            if norms is not None:
                if normal_norms is None:
                    normal_norms = np.empty((n_frames, norms.shape[1]))
                normal_norms[a:a + _BLOCK_FRAMES] = norms
    return positions, orientations, normal_norms


def read_bvh(
    path: str | os.PathLike, *, up: str = "y", scale: float = 1.0, rotation: str = "euler"
) -> Recording:
    """Read a BVH file into a Recording (positions × ``scale`` in mm, canonical axes).

    ``up="y"``: the file is Y-up as :func:`write_bvh` writes it (BVH (x, y, z) →
    canonical (x, −z, y)); ``up="z"``: file axes already are canonical (e.g.
    mngu0-derived files).  ``rotation``: ``"euler"`` (rotation channels are Euler
    degrees; axis = R · rest direction), ``"normal"`` (rotation channels hold the
    axis components, optionally × 180/π, detected by their norm) or ``"none"``.
    Any malformed file (and a missing one) raises :class:`EmaFormatError`; time
    and memory are linear in the file size.
    """
    if up not in ("y", "z"):
        raise SettingsError(f"up must be 'y' or 'z', got {up!r}")
    if rotation not in ("euler", "normal", "none"):
        raise SettingsError(f"rotation must be 'euler', 'normal' or 'none', got {rotation!r}")
    data = read_input(path)
    tok = Tokens(path, data)
    nodes, n_cols = parse_hierarchy(tok)
    values, frame_time = _motion(path, tok, n_cols)
    n_frames = values.shape[0]
    _check_expansion(path, n_frames, len(nodes), len(data))
    coils = [i for i, n in enumerate(nodes) if not (n.parent is None and not n.channels and n.children)]
    if not coils:
        raise EmaFormatError(path, "the hierarchy holds no node that could be a coil", line=1)
    axis_map = BVH_TO_CANONICAL if up == "y" else np.eye(3)
    positions, orientations, normal_norms = _coil_motion(nodes, coils, values, rotation, axis_map, float(scale))
    names = unique_names([nodes[i].name for i in coils])
    roots = [n for n in nodes if n.parent is None]
    if all(not n.children for n in roots):
        layout = "multi_root"
    elif len(coils) == len(nodes) - 1 and all(nodes[i].parent is not None and not nodes[i].children
                                               for i in coils):
        layout = "single_root"
    else:
        layout = "nested"
    meta = {
        "frame_time": frame_time,
        "channels": {name: list(nodes[i].spec.names if nodes[i].spec else ()) for name, i in zip(names, coils,
                                                                                           strict=True)},
        "layout": layout,
        "up": up,
        "scale": float(scale),
        "rotation": rotation,
    }
    if normal_norms is not None:
        # Components × 180/π (unitless values written "as degrees", Example2.bvh) or plain unit vectors.
        median = float(np.median(normal_norms)) if n_frames else 1.0
        meta["normal_scale"] = _DEG_PER_RAD if abs(median / _DEG_PER_RAD - 1.0) < 0.2 else 1.0
    try:
        return Recording(
            coils=tuple(names),
            times=np.arange(n_frames) * frame_time,
            positions=positions,
            orientations=orientations,
            valid=np.ones((n_frames, len(coils)), dtype=bool),
            sample_rate=1.0 / frame_time,
            source="bvh",
            meta=meta,
        )
    except (ValueError, OverflowError, ZeroDivisionError) as exc:
        raise EmaFormatError(path, f"the file does not describe a valid recording: {exc}") from None
