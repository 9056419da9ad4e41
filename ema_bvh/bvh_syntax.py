"""The BVH HIERARCHY section: tokens, nodes with their channels and end sites, and the start of MOTION (numpy, no bpy)."""

from __future__ import annotations

import dataclasses
import math
import os
import re

from ._scan import line_at, token_offset
from .errors import EmaFormatError

__all__ = ["CHANNEL_KINDS", "Channels", "INTEGER", "MAX_NAME_PARTS", "NUMBER", "NUMBER_B", "Node", "SMALL_COUNTS",
           "SPACE", "Tokens", "channel_spec", "column_index", "find_motion", "parse_channels",
           "parse_end_site", "parse_hierarchy", "show_token", "token_text"]


NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|[+-]?(?:nan|inf|infinity)", re.I | re.A)
INTEGER = re.compile(r"[0-9]{1,18}")
CHANNEL_KINDS = {f"{ax}{kind}".encode(): (kind, "xyz".index(ax)) for ax in "xyz"
                  for kind in ("position", "rotation")}
SPACE = frozenset(b" \t\r\n\f\v")
SMALL_COUNTS = {str(n).encode(): n for n in range(7)}
NUMBER_B = re.compile(NUMBER.pattern.encode(), re.I | re.A)
MAX_NAME_PARTS = 64


@dataclasses.dataclass(frozen=True)
class Channels:
    """One distinct CHANNELS declaration, shared by every node that declares the same names."""

    names: list[str]  # as written in the file
    kinds: tuple[tuple[str, int], ...]  # ('position'|'rotation', axis 0/1/2) per channel
    positions: tuple[tuple[int, int], ...]  # (axis, channel index) of the position channels
    rotations: tuple[int, ...]  # channel indices of the rotation channels, in file order
    order: str  # rotation channel letters, e.g. "ZYX"


@dataclasses.dataclass(slots=True)
class Node:
    name: str
    parent: int | None
    depth: int
    token: int  # index of the ROOT/JOINT keyword among the header tokens
    offset: tuple[float, float, float] | None = None
    spec: Channels | None = None  # None: no CHANNELS line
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


class Tokens:
    """The hierarchy's whitespace tokens (one ``bytes.split``); offsets and lines only for errors."""

    def __init__(self, path: str | os.PathLike, data: bytes) -> None:
        self.path, self.data = path, data
        self.motion = find_motion(data)
        self.tokens = data[:self.motion].split()
        self.k = 0  # index of the next token
        self.channel_specs: dict[tuple[bytes, ...], Channels] = {}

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
            if not INTEGER.fullmatch(tok.decode("latin-1")):
                raise self.error(self.k - 1, f"expected {what} (a non-negative integer), found {show_token(tok)}")
            return int(tok)
        if not NUMBER_B.fullmatch(tok):
            raise self.error(self.k - 1, f"expected {what} (a number), found {show_token(tok)}")
        value = float(tok)
        if not math.isfinite(value):
            raise self.error(self.k - 1, f"{what} must be finite, found {show_token(tok)}")
        return value

    def vector(self, what: str) -> tuple[float, float, float]:
        k = self.k
        x, y, z = self.tokens[k:k + 3] if k + 3 <= len(self.tokens) else (b"", b"", b"")
        if NUMBER_B.fullmatch(x) and NUMBER_B.fullmatch(y) and NUMBER_B.fullmatch(z):
            v = (float(x), float(y), float(z))
            if math.isfinite(v[0] + v[1] + v[2]):
                self.k = k + 3
                return v
        # the slow way, for the error message
        return (self.number(f"{what} x"), self.number(f"{what} y"), self.number(f"{what} z"))


def find_motion(data: bytes, chunk: int = 1 << 20) -> int | None:
    """Offset of the first token MOTION (any case), or None; looks at 1 MB at a time (it is near the start)."""
    for lo in range(0, len(data), chunk):
        upper = data[lo:lo + chunk + 5].upper()  # 5 bytes of overlap: a word cut at the chunk's end
        at = upper.find(b"MOTION")
        while at >= 0:
            start, end = lo + at, lo + at + 6
            if (start == 0 or data[start - 1] in SPACE) and (end == len(data) or data[end] in SPACE):
                return start
            at = upper.find(b"MOTION", at + 1)
    return None


def column_index(idx: list[int]) -> slice | list[int]:
    """``idx`` (increasing) as a slice when it is a run of consecutive integers (cheaper than fancy indexing)."""
    if idx and idx[-1] - idx[0] == len(idx) - 1:
        return slice(idx[0], idx[-1] + 1)
    return idx


def show_token(tok: bytes) -> str:
    """A token for an error message (at most 40 characters)."""
    return repr(token_text(tok[:40]))


def token_text(tok: bytes) -> str:
    try:
        return tok.decode("utf-8")
    except UnicodeDecodeError:
        return tok.decode("latin-1")


def parse_hierarchy(tok: Tokens) -> tuple[list[Node], int]:
    """Nodes in declaration order (parents before children) and the total number of motion columns."""
    word = tok.next("HIERARCHY")
    if word.upper() != b"HIERARCHY":
        raise tok.error(0, f"expected HIERARCHY at the start of a BVH file, found {show_token(word)}")
    nodes: list[Node] = []
    stack: list[int] = []
    n_cols = 0

    tokens = tok.tokens

    def open_node(parent: int | None, keyword: int) -> None:
        k = tok.k
        if k + 1 < len(tokens) and tokens[k + 1] == b"{" and tokens[k] not in (b"{", b"}"):  # one-word name
            tok.k = k + 2
            nodes.append(Node(token_text(tokens[k]), parent, len(stack), keyword))
            if parent is not None:
                nodes[parent].children.append(len(nodes) - 1)
            stack.append(len(nodes) - 1)
            return
        parts = []
        while True:
            word = tok.next("a node name and '{'")
            if word == b"{":
                break
            if word == b"}" or len(parts) >= MAX_NAME_PARTS:
                raise tok.error(tok.k - 1, "expected '{' after the node name")
            parts.append(token_text(word))
        if not parts:
            raise tok.error(keyword, "node without a name")
        nodes.append(Node("_".join(parts), parent, len(stack), keyword))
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
                raise tok.error(at, f"expected ROOT or MOTION, found {show_token(word)}")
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
            n_cols += parse_channels(tok, node, at, n_cols)
        elif key == b"JOINT":
            open_node(stack[-1], at)
        elif key == b"END":
            parse_end_site(tok, node, at)
        elif word == b"}":
            if node.offset is None:
                raise tok.error(at, f"node {node.name!r} has no OFFSET")
            stack.pop()
        else:
            raise tok.error(at, f"unexpected {show_token(word)} in node {node.name!r}")


def parse_channels(tok: Tokens, node: Node, at: int, first_col: int) -> int:
    """``CHANNELS n name…`` of ``node`` (the keyword is token ``at``); returns n."""
    k = tok.k
    count = SMALL_COUNTS.get(tok.tokens[k]) if k < len(tok.tokens) else None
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
        spec = tok.channel_specs[names] = channel_spec(tok, names, at, node.name)
    node.spec, node.first_col = spec, first_col
    return count


def channel_spec(tok: Tokens, names: tuple[bytes, ...], at: int, node: str) -> Channels:
    """Check a CHANNELS declaration (the keyword is token ``at``; the names end at the current token)."""
    kinds = []
    for j, name in enumerate(names):
        kind = CHANNEL_KINDS.get(name.lower())
        if kind is None:
            raise tok.error(tok.k - len(names) + j,
                            f"unknown channel {show_token(name)} (expected X/Y/Z position/rotation)")
        kinds.append(kind)
    if len(set(kinds)) != len(kinds):
        raise tok.error(at, f"repeated channel in node {node!r}")
    rotations = tuple(k for k, (kind, _) in enumerate(kinds) if kind == "rotation")
    if len(rotations) not in (0, 3):
        raise tok.error(at, f"node {node!r} has {len(rotations)} rotation channels; BVH needs 0 or 3")
    return Channels(names=[n.decode("ascii") for n in names], kinds=tuple(kinds),
                     positions=tuple((ax, k) for k, (kind, ax) in enumerate(kinds) if kind == "position"),
                     rotations=rotations, order="".join("XYZ"[kinds[k][1]] for k in rotations))


def parse_end_site(tok: Tokens, node: Node, at: int) -> None:
    """``End Site { OFFSET x y z }`` of ``node`` (``End`` is token ``at``)."""
    k = tok.k
    site, brace, offset, x, y, z, close = tok.tokens[k:k + 7] if k + 7 <= len(tok.tokens) else (b"",) * 7
    if (site.upper() == b"SITE" and brace == b"{" and offset.upper() == b"OFFSET" and close == b"}"
            and node.end_site is None and NUMBER_B.fullmatch(x) and NUMBER_B.fullmatch(y)
            and NUMBER_B.fullmatch(z)):
        v = (float(x), float(y), float(z))
        if math.isfinite(v[0] + v[1] + v[2]):
            node.end_site, tok.k = v, k + 7
            return
    word = tok.next("Site")
    if word.upper() != b"SITE":
        raise tok.error(tok.k - 1, f"expected 'End Site', found 'End {token_text(word[:40])}'")
    if node.end_site is not None:
        raise tok.error(at, f"second End Site in node {node.name!r}")
    for expected in (b"{", b"OFFSET"):
        word = tok.next(f"{expected.decode()!r} in End Site")
        if word.upper() != expected:
            raise tok.error(tok.k - 1, f"expected {expected.decode()!r} in End Site, found {show_token(word)}")
    node.end_site = tok.vector("End Site OFFSET")
    word = tok.next("'}' closing End Site")
    if word != b"}":
        raise tok.error(tok.k - 1, f"expected '}}' closing End Site, found {show_token(word)}")
