"""Read BVH files (multi-root EMA files, the single-root dummy layout, nested skeletons) into a Recording.

Every node becomes a "coil" except a channel-less ROOT that only groups
children (Blender's ``ROOT __0``).  World positions come from forward
kinematics, reading position channels as the node's full local position
(OFFSET included, undeclared axes 0: Blender's reading, formats.md 7.4), so the
flat EMA layouts give the channel values directly.  The coil axis is the world
rotation applied to the rest direction (End Site, else the mean child offset,
else +Y as Blender does).  Bad input raises only :class:`EmaFormatError`.
"""

from __future__ import annotations

import dataclasses
import io
import math
import os
import re
import warnings
from pathlib import Path

import numpy as np

from .errors import EmaFormatError
from .orientation import BVH_TO_CANONICAL, apply_euler, euler_matrices
from .recording import Recording

__all__ = ["read_bvh"]

_TOKEN = re.compile(rb"\S+")
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|[+-]?(?:nan|inf|infinity)", re.I | re.A)
_INTEGER = re.compile(r"[0-9]{1,18}")
_CHANNEL = re.compile(r"([xyz])(position|rotation)", re.IGNORECASE)
_DEG_PER_RAD = 180.0 / math.pi


@dataclasses.dataclass
class _Node:
    name: str
    parent: int | None
    line: int
    offset: np.ndarray | None = None
    channels: list[str] | None = None  # as written in the file
    first_col: int = 0
    end_site: np.ndarray | None = None
    children: list[int] = dataclasses.field(default_factory=list)

    def kinds(self) -> list[tuple[str, int]]:
        """('position'|'rotation', axis 0/1/2) per channel."""
        out = []
        for ch in self.channels or []:
            m = _CHANNEL.fullmatch(ch)
            out.append((m.group(2).lower(), "xyz".index(m.group(1).lower())))
        return out


class _Tokens:
    """Whitespace tokens of the header with byte offsets; line numbers on demand for errors."""

    def __init__(self, path: str | os.PathLike, data: bytes) -> None:
        self.path, self.data = path, data
        self._it = _TOKEN.finditer(data)
        self.end = 0  # byte just after the last token handed out

    def line(self, offset: int) -> int:
        return self.data.count(b"\n", 0, offset) + 1

    def error(self, offset: int, message: str) -> EmaFormatError:
        return EmaFormatError(self.path, message, line=self.line(offset), offset=offset)

    def next(self, expected: str) -> tuple[str, int]:
        m = next(self._it, None)
        if m is None:
            raise self.error(len(self.data), f"unexpected end of file, expected {expected}")
        self.end = m.end()
        raw = m.group()
        try:
            return raw.decode("utf-8"), m.start()
        except UnicodeDecodeError:
            return raw.decode("latin-1"), m.start()

    def number(self, what: str, integer: bool = False) -> float:
        tok, off = self.next(what)
        if integer:
            if not _INTEGER.fullmatch(tok):
                raise self.error(off, f"expected {what} (a non-negative integer), found {tok[:40]!r}")
            return int(tok)
        if not _NUMBER.fullmatch(tok):
            raise self.error(off, f"expected {what} (a number), found {tok[:40]!r}")
        value = float(tok)
        if not math.isfinite(value):
            raise self.error(off, f"{what} must be finite, found {tok!r}")
        return value

    def vector(self, what: str) -> np.ndarray:
        return np.array([self.number(f"{what} {ax}") for ax in "xyz"])


def _parse_hierarchy(tok: _Tokens) -> tuple[list[_Node], int]:
    """Nodes in declaration order and the total number of motion columns."""
    word, off = tok.next("HIERARCHY")
    if word.upper() != "HIERARCHY":
        raise tok.error(off, f"expected HIERARCHY at the start of a BVH file, found {word[:40]!r}")
    nodes: list[_Node] = []
    stack: list[int] = []
    n_cols = 0

    def open_node(parent: int | None, keyword_off: int) -> None:
        parts = []
        while True:
            word, off = tok.next("a node name and '{'")
            if word == "{":
                break
            if word == "}" or len(parts) > 64:
                raise tok.error(off, "expected '{' after the node name")
            parts.append(word)
        if not parts:
            raise tok.error(keyword_off, "node without a name")
        nodes.append(_Node("_".join(parts), parent, tok.line(keyword_off)))
        if parent is not None:
            nodes[parent].children.append(len(nodes) - 1)
        stack.append(len(nodes) - 1)

    while True:
        word, off = tok.next("ROOT, JOINT, OFFSET, CHANNELS, End Site, '}' or MOTION")
        key = word.upper()
        if not stack:
            if key == "MOTION":
                if not nodes:
                    raise tok.error(off, "MOTION before any ROOT")
                return nodes, n_cols
            if key != "ROOT":
                raise tok.error(off, f"expected ROOT or MOTION, found {word[:40]!r}")
            open_node(None, off)
            continue
        node = nodes[stack[-1]]
        if key == "OFFSET":
            if node.offset is not None:
                raise tok.error(off, f"second OFFSET in node {node.name!r}")
            node.offset = tok.vector("OFFSET")
        elif key == "CHANNELS":
            if node.channels is not None:
                raise tok.error(off, f"second CHANNELS in node {node.name!r}")
            count = tok.number("the channel count", integer=True)
            if count > 6:
                raise tok.error(off, f"CHANNELS {count}: at most 6 channels are allowed")
            names = [tok.next("a channel name") for _ in range(count)]
            for name, noff in names:
                if not _CHANNEL.fullmatch(name):
                    raise tok.error(noff, f"unknown channel {name[:40]!r} (expected X/Y/Z position/rotation)")
            node.channels = [n for n, _ in names]
            kinds = node.kinds()
            if len(set(kinds)) != len(kinds):
                raise tok.error(off, f"repeated channel in node {node.name!r}")
            n_rot = sum(k == "rotation" for k, _ in kinds)
            if n_rot not in (0, 3):
                raise tok.error(off, f"node {node.name!r} has {n_rot} rotation channels; BVH needs 0 or 3")
            node.first_col = n_cols
            n_cols += count
        elif key == "JOINT":
            open_node(stack[-1], off)
        elif key == "END":
            word, woff = tok.next("Site")
            if word.upper() != "SITE":
                raise tok.error(woff, f"expected 'End Site', found 'End {word[:40]}'")
            if node.end_site is not None:
                raise tok.error(off, f"second End Site in node {node.name!r}")
            for expected in ("{", "OFFSET"):
                word, woff = tok.next(f"{expected!r} in End Site")
                if word.upper() != expected:
                    raise tok.error(woff, f"expected {expected!r} in End Site, found {word[:40]!r}")
            node.end_site = tok.vector("End Site OFFSET")
            word, woff = tok.next("'}' closing End Site")
            if word != "}":
                raise tok.error(woff, f"expected '}}' closing End Site, found {word[:40]!r}")
        elif word == "}":
            if node.offset is None:
                raise tok.error(off, f"node {node.name!r} has no OFFSET")
            stack.pop()
        else:
            raise tok.error(off, f"unexpected {word[:40]!r} in node {node.name!r}")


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
            if not _NUMBER.fullmatch(text):
                raise EmaFormatError(path, f"motion row {rows}, value {j + 1}: not a number: {text[:40]!r}",
                                     line=line)
    if rows < frames:
        where = f"lines {first_row}–{last_row}" if rows else "none"
        raise EmaFormatError(
            path, f"truncated motion data: 'Frames: {frames}' (line {frames_line}) declares {frames} frames "
                  f"but only {rows} rows follow ({where})", line=first_line + body.count(b"\n"))
    raise EmaFormatError(path, f"could not parse the motion data: {why}", line=first_line)


def _rest_direction(nodes: list[_Node], i: int) -> np.ndarray:
    node = nodes[i]
    if node.end_site is not None:
        d = node.end_site
    elif node.children:
        d = np.mean([nodes[c].offset for c in node.children], axis=0)
    else:
        d = np.zeros(3)
    length = np.linalg.norm(d)
    return d / length if length > 0 else np.array([0.0, 1.0, 0.0])


def _motion(path, tok: _Tokens, n_cols: int) -> tuple[np.ndarray, float]:
    word, off = tok.next("Frames:")
    if word.lower() != "frames:":
        raise tok.error(off, f"expected 'Frames:' after MOTION, found {word[:40]!r}")
    frames_line = tok.line(off)
    frames = tok.number("the frame count", integer=True)
    for expected in ("frame", "time:"):
        word, off = tok.next("'Frame Time:'")
        if word.lower() != expected:
            raise tok.error(off, f"expected 'Frame Time:', found {word[:40]!r}")
    frame_time = tok.number("the frame time in seconds")
    if frame_time <= 0:
        raise tok.error(off, f"Frame Time must be positive, found {frame_time!r}")
    if n_cols == 0:
        raise tok.error(off, "the hierarchy declares no motion channels")
    body = tok.data[tok.end:]
    first_line = tok.line(tok.end)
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


def _unique(names: list[str]) -> list[str]:
    out: list[str] = []
    for name in names:
        new, k = name, 0
        while new in out:
            k += 1
            new = f"{name}.{k:03d}"
        out.append(new)
    return out


def _forward_kinematics(nodes: list[_Node], values: np.ndarray, rotation: str):
    """World positions (F, 3) and axes (F, 3) per node (BVH axes), whether any rotation channel exists,
    and the norms of the raw rotation channels (``rotation="normal"``)."""
    n_frames = values.shape[0]
    world_pos: list[np.ndarray] = []
    world_rot: list[np.ndarray | None] = []
    axes: list[np.ndarray] = []
    has_rot = False
    normal_norms: list[np.ndarray] = []
    for i, node in enumerate(nodes):
        kinds = node.kinds()
        cols = [node.first_col + k for k in range(len(kinds))]
        local = np.broadcast_to(node.offset, (n_frames, 3))
        pos_cols = [(ax, c) for (kind, ax), c in zip(kinds, cols, strict=True) if kind == "position"]
        if pos_cols:
            local = np.zeros((n_frames, 3))
            for ax, c in pos_cols:
                local[:, ax] = values[:, c]
        rot_cols = [(ax, c) for (kind, ax), c in zip(kinds, cols, strict=True) if kind == "rotation"]
        order = "".join("XYZ"[ax] for ax, _ in rot_cols)
        angles = values[:, [c for _, c in rot_cols]] if rot_cols else None
        has_rot |= bool(rot_cols)
        parent_rot = world_rot[node.parent] if node.parent is not None else None
        base = world_pos[node.parent] if node.parent is not None else 0.0
        world_pos.append(base + (local if parent_rot is None else np.einsum("fij,fj->fi", parent_rot, local)))
        # In "normal" mode the rotation channels hold axis components, not rotations.
        rotates = angles is not None and rotation != "normal" and bool(node.children)
        rot = euler_matrices(order, angles) if rotates else None
        if parent_rot is not None:
            rot = parent_rot if rot is None else parent_rot @ rot
        world_rot.append(rot)
        rest = _rest_direction(nodes, i)
        if rotation == "normal" and angles is not None:
            comp = np.zeros((n_frames, 3))
            comp[:, [ax for ax, _ in rot_cols]] = angles
            with np.errstate(invalid="ignore", divide="ignore"):
                axes.append(comp / np.linalg.norm(comp, axis=-1, keepdims=True))
            normal_norms.append(np.linalg.norm(comp, axis=-1))
        elif node.children and rot is not None:
            axes.append(rot @ rest)
        elif angles is not None:
            v = apply_euler(order, angles, rest)
            axes.append(v if parent_rot is None else np.einsum("fij,fj->fi", parent_rot, v))
        elif parent_rot is not None:
            axes.append(parent_rot @ rest)
        else:
            axes.append(np.broadcast_to(rest, (n_frames, 3)))
    return world_pos, axes, has_rot, normal_norms


def read_bvh(
    path: str | os.PathLike, *, up: str = "y", scale: float = 1.0, rotation: str = "euler"
) -> Recording:
    """Read a BVH file into a Recording (positions × ``scale`` in mm, canonical axes).

    ``up="y"``: the file is Y-up as :func:`write_bvh` writes it (BVH (x, y, z) →
    canonical (x, −z, y)); ``up="z"``: file axes already are canonical (e.g.
    mngu0-derived files).  ``rotation``: ``"euler"`` (rotation channels are Euler
    degrees; axis = R · rest direction), ``"normal"`` (rotation channels hold the
    axis components, optionally × 180/π, detected by their norm) or ``"none"``.
    """
    if up not in ("y", "z"):
        raise ValueError(f"up must be 'y' or 'z', got {up!r}")
    if rotation not in ("euler", "normal", "none"):
        raise ValueError(f"rotation must be 'euler', 'normal' or 'none', got {rotation!r}")
    data = Path(path).read_bytes()
    tok = _Tokens(path, data)
    nodes, n_cols = _parse_hierarchy(tok)
    values, frame_time = _motion(path, tok, n_cols)
    n_frames = values.shape[0]
    world_pos, axes, has_rot, normal_norms = _forward_kinematics(nodes, values, rotation)

    coils = [i for i, n in enumerate(nodes) if not (n.parent is None and not n.channels and n.children)]
    if not coils:
        raise EmaFormatError(path, "the hierarchy holds no node that could be a coil", line=1)
    axis_map = BVH_TO_CANONICAL if up == "y" else np.eye(3)
    positions = np.stack([world_pos[i] for i in coils], axis=1) @ axis_map.T * float(scale)
    orientations = None
    if has_rot and rotation != "none":
        orientations = np.stack([axes[i] for i in coils], axis=1) @ axis_map.T
    names = _unique([nodes[i].name for i in coils])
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
        "channels": {name: list(nodes[i].channels or []) for name, i in zip(names, coils, strict=True)},
        "layout": layout,
        "up": up,
        "scale": float(scale),
        "rotation": rotation,
    }
    if normal_norms:
        # Components × 180/π (unitless values written "as degrees", Example2.bvh) or plain unit vectors.
        median = float(np.median(np.concatenate(normal_norms))) if n_frames else 1.0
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
    except ValueError as exc:
        raise EmaFormatError(path, f"the file does not describe a valid recording: {exc}") from None
