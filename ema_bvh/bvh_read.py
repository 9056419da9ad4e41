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

import dataclasses
import io
import math
import os
import re
import warnings

import numpy as np

from ._files import read_input
from ._fixed_rows import fixed_rows
from ._scan import line_at, token_offset
from .bvh_write import unique_names
from .errors import EmaFormatError, SettingsError
from .orientation import BVH_TO_CANONICAL, apply_euler, euler_matrices
from .recording import Recording

__all__ = ["read_bvh"]

_TOKEN = re.compile(rb"\S+")
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|[+-]?(?:nan|inf|infinity)", re.I | re.A)
_INTEGER = re.compile(r"[0-9]{1,18}")
_DEG_PER_RAD = 180.0 / math.pi


_CHANNEL_KINDS = {f"{ax}{kind}".encode(): (kind, "xyz".index(ax)) for ax in "xyz"
                  for kind in ("position", "rotation")}
_SPACE = frozenset(b" \t\r\n\f\v")
_SMALL_COUNTS = {str(n).encode(): n for n in range(7)}
_NUMBER_B = re.compile(_NUMBER.pattern.encode(), re.I | re.A)
_MAX_NAME_PARTS = 64
#: a file may expand to at most this many bytes of arrays per byte of file (plus _MEMORY_FLOOR)
_MEMORY_FACTOR, _MEMORY_FLOOR = 32, 256 << 20


@dataclasses.dataclass(frozen=True)
class _Channels:
    """One distinct CHANNELS declaration, shared by every node that declares the same names."""

    names: list[str]  # as written in the file
    kinds: tuple[tuple[str, int], ...]  # ('position'|'rotation', axis 0/1/2) per channel
    positions: tuple[tuple[int, int], ...]  # (axis, channel index) of the position channels
    rotations: tuple[int, ...]  # channel indices of the rotation channels, in file order
    order: str  # rotation channel letters, e.g. "ZYX"


_NO_CHANNELS = _Channels([], (), (), (), "")


@dataclasses.dataclass(slots=True)
class _Node:
    name: str
    parent: int | None
    depth: int
    token: int  # index of the ROOT/JOINT keyword among the header tokens
    offset: tuple[float, float, float] | None = None
    spec: _Channels | None = None  # None: no CHANNELS line
    first_col: int = 0
    end_site: tuple[float, float, float] | None = None
    children: list[int] = dataclasses.field(default_factory=list)

    @property
    def channels(self) -> list[str] | None:
        return None if self.spec is None else self.spec.names

    @property
    def kinds(self) -> tuple[tuple[str, int], ...]:
        return () if self.spec is None else self.spec.kinds

    @property
    def rotates(self) -> bool:
        """Whether the node has rotation channels."""
        return self.spec is not None and bool(self.spec.rotations)

    @property
    def rotation_columns(self) -> list[int]:
        return [] if self.spec is None else [self.first_col + k for k in self.spec.rotations]

    @property
    def rotation_order(self) -> str:
        return "" if self.spec is None else self.spec.order


class _Tokens:
    """The hierarchy's whitespace tokens (one ``bytes.split``); offsets and lines only for errors."""

    def __init__(self, path: str | os.PathLike, data: bytes) -> None:
        self.path, self.data = path, data
        self.motion = _find_motion(data)
        self.tokens = data[:self.motion].split()
        self.k = 0  # index of the next token
        self.channel_specs: dict[tuple[bytes, ...], _Channels] = {}

    def error_at(self, offset: int, message: str) -> EmaFormatError:
        return EmaFormatError(self.path, message, line=line_at(self.data, offset), offset=offset)

    def error(self, k: int, message: str) -> EmaFormatError:
        """An error at header token ``k``."""
        return self.error_at(token_offset(self.data, k), message)

    def next(self, expected: str) -> bytes:
        try:
            word = self.tokens[self.k]
        except IndexError:
            if self.motion is not None:
                raise self.error_at(self.motion, f"expected {expected}, found 'MOTION'") from None
            raise self.error_at(len(self.data), f"unexpected end of file, expected {expected}") from None
        self.k += 1
        return word

    def number(self, what: str, integer: bool = False) -> float:
        tok = self.next(what)
        if integer:
            if not _INTEGER.fullmatch(tok.decode("latin-1")):
                raise self.error(self.k - 1, f"expected {what} (a non-negative integer), found {_show(tok)}")
            return int(tok)
        if not _NUMBER_B.fullmatch(tok):
            raise self.error(self.k - 1, f"expected {what} (a number), found {_show(tok)}")
        value = float(tok)
        if not math.isfinite(value):
            raise self.error(self.k - 1, f"{what} must be finite, found {_show(tok)}")
        return value

    def vector(self, what: str) -> tuple[float, float, float]:
        k = self.k
        x, y, z = self.tokens[k:k + 3] if k + 3 <= len(self.tokens) else (b"", b"", b"")
        if _NUMBER_B.fullmatch(x) and _NUMBER_B.fullmatch(y) and _NUMBER_B.fullmatch(z):
            v = (float(x), float(y), float(z))
            if math.isfinite(v[0] + v[1] + v[2]):
                self.k = k + 3
                return v
        # the slow way, for the error message
        return (self.number(f"{what} x"), self.number(f"{what} y"), self.number(f"{what} z"))


def _find_motion(data: bytes, chunk: int = 1 << 20) -> int | None:
    """Offset of the first token MOTION (any case), or None; looks at 1 MB at a time (it is near the start)."""
    for lo in range(0, len(data), chunk):
        upper = data[lo:lo + chunk + 5].upper()  # 5 bytes of overlap: a word cut at the chunk's end
        at = upper.find(b"MOTION")
        while at >= 0:
            start, end = lo + at, lo + at + 6
            if (start == 0 or data[start - 1] in _SPACE) and (end == len(data) or data[end] in _SPACE):
                return start
            at = upper.find(b"MOTION", at + 1)
    return None


def _index(idx: list[int]) -> slice | list[int]:
    """``idx`` (increasing) as a slice when it is a run of consecutive integers (cheaper than fancy indexing)."""
    if idx and idx[-1] - idx[0] == len(idx) - 1:
        return slice(idx[0], idx[-1] + 1)
    return idx


def _show(tok: bytes) -> str:
    """A token for an error message (at most 40 characters)."""
    return repr(_text(tok[:40]))


def _text(tok: bytes) -> str:
    try:
        return tok.decode("utf-8")
    except UnicodeDecodeError:
        return tok.decode("latin-1")


def _parse_hierarchy(tok: _Tokens) -> tuple[list[_Node], int]:
    """Nodes in declaration order (parents before children) and the total number of motion columns."""
    word = tok.next("HIERARCHY")
    if word.upper() != b"HIERARCHY":
        raise tok.error(0, f"expected HIERARCHY at the start of a BVH file, found {_show(word)}")
    nodes: list[_Node] = []
    stack: list[int] = []
    n_cols = 0

    tokens = tok.tokens

    def open_node(parent: int | None, keyword: int) -> None:
        k = tok.k
        if k + 1 < len(tokens) and tokens[k + 1] == b"{" and tokens[k] not in (b"{", b"}"):  # one-word name
            tok.k = k + 2
            nodes.append(_Node(_text(tokens[k]), parent, len(stack), keyword))
            if parent is not None:
                nodes[parent].children.append(len(nodes) - 1)
            stack.append(len(nodes) - 1)
            return
        parts = []
        while True:
            word = tok.next("a node name and '{'")
            if word == b"{":
                break
            if word == b"}" or len(parts) >= _MAX_NAME_PARTS:
                raise tok.error(tok.k - 1, "expected '{' after the node name")
            parts.append(_text(word))
        if not parts:
            raise tok.error(keyword, "node without a name")
        nodes.append(_Node("_".join(parts), parent, len(stack), keyword))
        if parent is not None:
            nodes[parent].children.append(len(nodes) - 1)
        stack.append(len(nodes) - 1)

    while True:
        at = tok.k
        if at < len(tokens):
            word = tokens[at]
            tok.k = at + 1
        elif not stack and tok.motion is not None:
            if not nodes:
                raise tok.error_at(tok.motion, "MOTION before any ROOT")
            return nodes, n_cols
        else:
            word = tok.next("ROOT, JOINT, OFFSET, CHANNELS, End Site, '}' or MOTION")
        key = word.upper()
        if not stack:
            if key != b"ROOT":
                raise tok.error(at, f"expected ROOT or MOTION, found {_show(word)}")
            open_node(None, at)
            continue
        node = nodes[stack[-1]]
        if key == b"OFFSET":
            if node.offset is not None:
                raise tok.error(at, f"second OFFSET in node {node.name!r}")
            node.offset = tok.vector("OFFSET")
        elif key == b"CHANNELS":
            if node.spec is not None:
                raise tok.error(at, f"second CHANNELS in node {node.name!r}")
            n_cols += _parse_channels(tok, node, at, n_cols)
        elif key == b"JOINT":
            open_node(stack[-1], at)
        elif key == b"END":
            _parse_end_site(tok, node, at)
        elif word == b"}":
            if node.offset is None:
                raise tok.error(at, f"node {node.name!r} has no OFFSET")
            stack.pop()
        else:
            raise tok.error(at, f"unexpected {_show(word)} in node {node.name!r}")


def _parse_channels(tok: _Tokens, node: _Node, at: int, first_col: int) -> int:
    """``CHANNELS n name…`` of ``node`` (the keyword is token ``at``); returns n."""
    k = tok.k
    count = _SMALL_COUNTS.get(tok.tokens[k]) if k < len(tok.tokens) else None
    if count is not None and k + 1 + count <= len(tok.tokens):
        names = tuple(tok.tokens[k + 1:k + 1 + count])
        tok.k = k + 1 + count
    else:
        count = tok.number("the channel count", integer=True)
        if count > 6:
            raise tok.error(at, f"CHANNELS {count}: at most 6 channels are allowed")
        names = tuple(tok.next("a channel name") for _ in range(count))
    spec = tok.channel_specs.get(names)
    if spec is None:
        spec = tok.channel_specs[names] = _channel_spec(tok, names, at, node.name)
    node.spec, node.first_col = spec, first_col
    return count


def _channel_spec(tok: _Tokens, names: tuple[bytes, ...], at: int, node: str) -> _Channels:
    """Check a CHANNELS declaration (the keyword is token ``at``; the names end at the current token)."""
    kinds = []
    for j, name in enumerate(names):
        kind = _CHANNEL_KINDS.get(name.lower())
        if kind is None:
            raise tok.error(tok.k - len(names) + j,
                            f"unknown channel {_show(name)} (expected X/Y/Z position/rotation)")
        kinds.append(kind)
    if len(set(kinds)) != len(kinds):
        raise tok.error(at, f"repeated channel in node {node!r}")
    rotations = tuple(k for k, (kind, _) in enumerate(kinds) if kind == "rotation")
    if len(rotations) not in (0, 3):
        raise tok.error(at, f"node {node!r} has {len(rotations)} rotation channels; BVH needs 0 or 3")
    return _Channels(names=[n.decode("ascii") for n in names], kinds=tuple(kinds),
                     positions=tuple((ax, k) for k, (kind, ax) in enumerate(kinds) if kind == "position"),
                     rotations=rotations, order="".join("XYZ"[kinds[k][1]] for k in rotations))


def _parse_end_site(tok: _Tokens, node: _Node, at: int) -> None:
    """``End Site { OFFSET x y z }`` of ``node`` (``End`` is token ``at``)."""
    k = tok.k
    site, brace, offset, x, y, z, close = tok.tokens[k:k + 7] if k + 7 <= len(tok.tokens) else (b"",) * 7
    if (site.upper() == b"SITE" and brace == b"{" and offset.upper() == b"OFFSET" and close == b"}"
            and node.end_site is None and _NUMBER_B.fullmatch(x) and _NUMBER_B.fullmatch(y)
            and _NUMBER_B.fullmatch(z)):
        v = (float(x), float(y), float(z))
        if math.isfinite(v[0] + v[1] + v[2]):
            node.end_site, tok.k = v, k + 7
            return
    word = tok.next("Site")
    if word.upper() != b"SITE":
        raise tok.error(tok.k - 1, f"expected 'End Site', found 'End {_text(word[:40])}'")
    if node.end_site is not None:
        raise tok.error(at, f"second End Site in node {node.name!r}")
    for expected in (b"{", b"OFFSET"):
        word = tok.next(f"{expected.decode()!r} in End Site")
        if word.upper() != expected:
            raise tok.error(tok.k - 1, f"expected {expected.decode()!r} in End Site, found {_show(word)}")
    node.end_site = tok.vector("End Site OFFSET")
    word = tok.next("'}' closing End Site")
    if word != b"}":
        raise tok.error(tok.k - 1, f"expected '}}' closing End Site, found {_show(word)}")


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


def _rest_directions(nodes: list[_Node]) -> np.ndarray:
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


def _motion(path, tok: _Tokens, n_cols: int) -> tuple[np.ndarray, float]:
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
        if integer and _INTEGER.fullmatch(text):
            return int(text), off
        if not integer and _NUMBER.fullmatch(text) and math.isfinite(float(text)):
            return float(text), off
        kind = "a non-negative integer" if integer else "a finite number"
        raise tok.error_at(off, f"expected {what} ({kind}), found {_show(word)}")

    word, off = take("Frames:")
    if word.lower() != b"frames:":
        raise tok.error_at(off, f"expected 'Frames:' after MOTION, found {_show(word)}")
    frames_line = line_at(data, off)
    frames, _ = number("the frame count", integer=True)
    for expected in (b"frame", b"time:"):
        word, off = take("'Frame Time:'")
        if word.lower() != expected:
            raise tok.error_at(off, f"expected 'Frame Time:', found {_show(word)}")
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
    need = n_frames * n_nodes * 3 * 8 * 3  # world positions, coil positions and axes, float64
    if need > _MEMORY_FACTOR * file_size + _MEMORY_FLOOR:
        raise EmaFormatError(path, f"{n_nodes} nodes over {n_frames} frames would need {need / 2**20:.0f} MB of "
                             f"arrays for a {file_size}-byte file: the hierarchy declares far more nodes than "
                             "its motion data moves")


def _local_positions(nodes: list[_Node], values: np.ndarray) -> np.ndarray:
    """``(F, N, 3)`` local position per node: the OFFSET, or the position channels (undeclared axes 0)."""
    local = np.empty((values.shape[0], len(nodes), 3))
    local[:] = np.array([n.offset for n in nodes], dtype=np.float64).reshape(len(nodes), 3)
    groups: dict[int, tuple[_Channels, list[int], list[int]]] = {}  # per CHANNELS line: nodes, first columns
    for i, node in enumerate(nodes):
        if node.spec is not None and node.spec.positions:
            group = groups.setdefault(id(node.spec), (node.spec, [], []))
            group[1].append(i)
            group[2].append(node.first_col)
    for spec, idx, first in groups.values():
        where = _index(idx)
        local[:, where] = 0.0
        first_col = np.array(first)
        for ax, k in spec.positions:
            local[:, where, ax] = values[:, first_col + k]
    return local


def _world_rotations(nodes: list[_Node], values: np.ndarray, rotation: str) -> dict[int, np.ndarray]:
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


def _world_positions(nodes: list[_Node], local: np.ndarray, rots: dict[int, np.ndarray]) -> np.ndarray:
    """World positions ``(F, N, 3)``, computed in place of ``local`` level by level from the roots."""
    levels: dict[int, list[int]] = {}
    for i, node in enumerate(nodes):
        if node.parent is not None:
            levels.setdefault(node.depth, []).append(i)
    for depth in sorted(levels):
        plain = [i for i in levels[depth] if nodes[i].parent not in rots and not _at_origin(nodes, nodes[i].parent)]
        parents = [nodes[i].parent for i in plain]
        if plain and parents.count(parents[0]) == len(parents):  # siblings: one parent
            local[:, _index(plain)] += local[:, parents[0], None]
        elif plain:
            local[:, _index(plain)] += local[:, parents]
        for i in levels[depth]:
            p = nodes[i].parent
            if p in rots:
                local[:, i] = local[:, p] + np.einsum("fij,fj->fi", rots[p], local[:, i])
    return local


def _to_file_axes(v: np.ndarray, axis_map: np.ndarray, scale: float) -> np.ndarray:
    """``v @ axis_map.T * scale`` for vectors ``v`` (..., 3) and a signed permutation ``axis_map``, as a new array."""
    out = np.empty(v.shape)
    for i in range(3):
        j = int(np.flatnonzero(axis_map[i])[0])
        np.multiply(v[..., j], axis_map[i, j] * scale, out=out[..., i])
    return out


def _at_origin(nodes: list[_Node], i: int) -> bool:
    """Whether node ``i`` is a channel-less ROOT at the origin (its children need no offsetting)."""
    node = nodes[i]
    return node.parent is None and node.spec is None and node.offset == (0.0, 0.0, 0.0)


def _coil_axes(nodes: list[_Node], coils: list[int], values: np.ndarray, rots: dict[int, np.ndarray],
               rotation: str) -> tuple[np.ndarray, np.ndarray | None]:
    """``(F, C, 3)`` coil axis per coil (BVH axes) and, in ``"normal"`` mode, the norms of the raw channels.

    The axis is the node's world rotation applied to its rest direction; in
    ``"normal"`` mode the normalised rotation channels themselves.
    """
    rest = _rest_directions(nodes)
    out = np.empty((values.shape[0], len(coils), 3))
    normal, plain = [], []
    by_spec: dict[int, tuple[_Channels, list[tuple[int, int]]]] = {}  # leaves turned by their own channels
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
        out[:, _index(js)] = apply_euler(spec.order, values[:, columns], rest[idx])  # angles (F, k, 3)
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
    tok = _Tokens(path, data)
    nodes, n_cols = _parse_hierarchy(tok)
    values, frame_time = _motion(path, tok, n_cols)
    n_frames = values.shape[0]
    _check_expansion(path, n_frames, len(nodes), len(data))
    rots = _world_rotations(nodes, values, rotation)
    world = _world_positions(nodes, _local_positions(nodes, values), rots)

    coils = [i for i, n in enumerate(nodes) if not (n.parent is None and not n.channels and n.children)]
    if not coils:
        raise EmaFormatError(path, "the hierarchy holds no node that could be a coil", line=1)
    axis_map = BVH_TO_CANONICAL if up == "y" else np.eye(3)
    positions = _to_file_axes(world[:, _index(coils)], axis_map, float(scale))
    del world
    has_rot = any(n.rotates for n in nodes)
    orientations = normal_norms = None
    if has_rot and rotation != "none":
        axes, normal_norms = _coil_axes(nodes, coils, values, rots, rotation)
        orientations = _to_file_axes(axes, axis_map, 1.0)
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
