"""BVH reader: parse any BVH file into a :class:`BVHMotion`.

Holds :class:`BVHMotion`, the linear hierarchy/motion parser (channel order
per joint as in the header, 0-6 channels, End Sites, header counts never
trusted for loops, malformed input raises :class:`UserError` naming the
line) and its entry points :func:`read_bvh` and :func:`parse_bvh`.
Re-exported by :mod:`cospeech.data.bvh`.
"""

from __future__ import annotations

import math
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...errors import UserError

VALID_CHANNELS = frozenset(f"{a}{k}" for a in "XYZ" for k in ("position", "rotation"))


@dataclass
class BVHMotion:
    """A parsed BVH file.

    ``names`` (J,), ``parents`` (J,) int (−1 for roots; parents precede
    children), ``offsets`` (J, 3), ``channels``: per joint the channel
    names in file order, ``end_site_parents`` (E,) / ``end_site_offsets``
    (E, 3), ``frame_time`` seconds, ``frames`` (T, C) float64 with columns
    in file order (joint by joint).
    """

    names: list[str]
    parents: np.ndarray
    offsets: np.ndarray
    channels: list[tuple[str, ...]]
    frame_time: float
    frames: np.ndarray
    end_site_parents: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    end_site_offsets: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    #: (J,) first column of each joint's channels in ``frames`` (derived).
    channel_starts: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        counts = np.array([len(c) for c in self.channels], dtype=np.int64)
        self.channel_starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
        self._index = {n: i for i, n in enumerate(self.names)}

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    @property
    def n_frames(self) -> int:
        return len(self.frames)

    def index(self, name: str) -> int:
        """Joint index by name; :class:`UserError` if absent."""
        try:
            return self._index[name]
        except KeyError:
            raise UserError(f"BVH has no joint named {name!r}") from None

    def channel(self, joint: str, name: str) -> np.ndarray:
        """One channel of one joint over time, (T,)."""
        j = self.index(joint)
        if name not in self.channels[j]:
            raise UserError(f"joint {joint!r} has no channel {name!r} (has {self.channels[j]})")
        return self.frames[:, self.channel_starts[j] + self.channels[j].index(name)]


class _Hierarchy:
    """Mutable state of the hierarchy parser (one pass over the header lines)."""

    def __init__(self):
        self.names: list[str] = []
        self.name_set: set[str] = set()
        self.parents: list[int] = []
        self.offsets: list[np.ndarray | None] = []
        self.channels: list[tuple[str, ...]] = []
        self.end_parents: list[int] = []
        self.end_offsets: list[np.ndarray | None] = []
        # stack entries: ("joint", index) or ("end", end index); with the '{' line
        self.stack: list[tuple[str, int, int]] = []
        self.pending: tuple[str, int, int] | None = None  # declared, waiting for '{'


def _err(lineno: int, msg: str) -> UserError:
    return UserError(f"BVH line {lineno}: {msg}")


def _numbers(tokens: list[str], n: int, lineno: int, what: str) -> np.ndarray:
    if len(tokens) != n:
        raise _err(lineno, f"{what} needs {n} numbers, got {len(tokens)}")
    try:
        v = np.array([float(t) for t in tokens])
    except ValueError:
        raise _err(lineno, f"{what} values are not numbers: {' '.join(tokens)}") from None
    if not np.all(np.isfinite(v)):
        raise _err(lineno, f"{what} values must be finite: {' '.join(tokens)}")
    return v


def _canonical_channel(token: str, lineno: int) -> str:
    m = re.fullmatch(r"([XYZxyz])(position|rotation)", token, flags=re.IGNORECASE)
    if not m:
        raise _err(lineno, f"unknown channel {token!r} (expected e.g. Xposition, Zrotation)")
    return m.group(1).upper() + m.group(2).lower()


def _parse_hierarchy_line(h: _Hierarchy, tokens: list[str], lineno: int) -> None:
    """Apply one non-empty header line (after HIERARCHY, before MOTION) to ``h``."""
    key = tokens[0].upper()
    if h.pending is not None and key != "{":
        raise _err(lineno, f"expected '{{' after the declaration on line {h.pending[2]}, "
                           f"got {tokens[0]!r}")
    if key in ("{", "}"):
        for tok in tokens:
            if tok == "{":
                if h.pending is None:
                    raise _err(lineno, "unexpected '{'")
                h.stack.append(h.pending)
                h.pending = None
            elif tok == "}":
                _close(h, lineno)
            else:
                raise _err(lineno, f"unexpected {tok!r} after a brace")
        return
    if key in ("ROOT", "JOINT"):
        _declare_joint(h, key, tokens, lineno)
    elif key == "END":
        if len(tokens) < 2 or tokens[1].upper() != "SITE" or tokens[2:] not in ([], ["{"]):
            raise _err(lineno, f"expected 'End Site', got {' '.join(tokens)!r}")
        top = _top(h, lineno, "End Site")
        h.end_parents.append(top)
        h.end_offsets.append(None)
        h.pending = ("end", len(h.end_parents) - 1, lineno)
        if tokens[-1] == "{":
            h.stack.append(h.pending)
            h.pending = None
    elif key == "OFFSET":
        if not h.stack:
            raise _err(lineno, "OFFSET outside a joint")
        kind, idx, _ = h.stack[-1]
        store = h.offsets if kind == "joint" else h.end_offsets
        if store[idx] is not None:
            raise _err(lineno, "second OFFSET for the same joint")
        store[idx] = _numbers(tokens[1:], 3, lineno, "OFFSET")
    elif key == "CHANNELS":
        _channels(h, tokens, lineno)
    else:
        raise _err(lineno, f"unexpected {tokens[0]!r} in HIERARCHY")


def _top(h: _Hierarchy, lineno: int, what: str) -> int:
    """Index of the innermost open joint (not End Site); error if none."""
    if not h.stack or h.stack[-1][0] != "joint":
        raise _err(lineno, f"{what} must be inside a joint")
    return h.stack[-1][1]


def _declare_joint(h: _Hierarchy, key: str, tokens: list[str], lineno: int) -> None:
    opens = tokens[-1] == "{"
    name_tokens = tokens[1:-1] if opens else tokens[1:]
    if not name_tokens:
        raise _err(lineno, f"{key} without a name")
    name = " ".join(name_tokens)
    if key == "ROOT":
        if h.stack:
            raise _err(lineno, "ROOT inside another joint")
        parent = -1
    else:
        parent = _top(h, lineno, "JOINT")
    if name in h.name_set:
        raise _err(lineno, f"duplicate joint name {name!r}")
    h.name_set.add(name)
    h.names.append(name)
    h.parents.append(parent)
    h.offsets.append(None)
    h.channels.append(())
    h.pending = ("joint", len(h.names) - 1, lineno)
    if opens:
        h.stack.append(h.pending)
        h.pending = None


def _channels(h: _Hierarchy, tokens: list[str], lineno: int) -> None:
    j = _top(h, lineno, "CHANNELS")
    if h.channels[j]:
        raise _err(lineno, f"second CHANNELS line for joint {h.names[j]!r}")
    if len(tokens) < 2 or not re.fullmatch(r"[0-9]+", tokens[1]):
        raise _err(lineno, "CHANNELS needs a count")
    n = int(tokens[1])
    names = tuple(_canonical_channel(t, lineno) for t in tokens[2:])
    if len(names) != n:
        raise _err(lineno, f"CHANNELS says {n} but lists {len(names)} names")
    if len(set(names)) != len(names):
        raise _err(lineno, f"repeated channel in {' '.join(tokens[2:])}")
    h.channels[j] = names


def _close(h: _Hierarchy, lineno: int) -> None:
    if not h.stack:
        raise _err(lineno, "unmatched '}'")
    kind, idx, decl = h.stack.pop()
    store = h.offsets if kind == "joint" else h.end_offsets
    if store[idx] is None:
        what = f"joint {h.names[idx]!r}" if kind == "joint" else "End Site"
        raise _err(lineno, f"{what} (line {decl}) has no OFFSET")


def _parse_header(lines: list[str]) -> tuple[_Hierarchy, int]:
    """Parse HIERARCHY; returns the hierarchy and the index of the MOTION line."""
    i = 0
    n = len(lines)
    while i < n and not lines[i].strip():
        i += 1
    if i == n or lines[i].split()[0].upper() != "HIERARCHY":
        raise _err(i + 1 if i < n else max(n, 1), "a BVH file starts with HIERARCHY")
    if len(lines[i].split()) != 1:
        raise _err(i + 1, "unexpected text after HIERARCHY")
    h = _Hierarchy()
    for i in range(i + 1, n):
        tokens = lines[i].split()
        if not tokens:
            continue
        if tokens[0].upper() == "MOTION":
            if h.pending is not None or h.stack:
                raise _err(i + 1, "MOTION before the hierarchy is closed (missing '}')")
            if not h.names:
                raise _err(i + 1, "MOTION before any ROOT")
            if len(tokens) != 1:
                raise _err(i + 1, "unexpected text after MOTION")
            return h, i
        _parse_hierarchy_line(h, tokens, i + 1)
    if h.stack or h.pending is not None:
        where = (h.pending or h.stack[-1])[2]
        raise _err(n, f"truncated hierarchy: the block opened on line {where} is never closed")
    if not h.names:
        raise _err(n, "no ROOT in HIERARCHY")
    raise _err(n, "missing MOTION section")


def _header_value(line: str, lineno: int, key: str) -> str:
    pattern = r"\s+".join(key.split())
    m = re.fullmatch(rf"\s*{pattern}\s*:?\s*(\S+)\s*", line, flags=re.IGNORECASE)
    if not m:
        raise _err(lineno, f"expected '{key}: <value>', got {line.strip()!r}")
    return m.group(1)


def _motion_preamble(lines: list[str], start: int) -> tuple[int, float, int]:
    """Parse ``Frames:`` and ``Frame Time:`` after MOTION (line index ``start``).

    Returns (declared frame count, frame time in s, index of the first data line).
    """
    idx = []
    i = start + 1
    while i < len(lines) and len(idx) < 2:
        if lines[i].strip():
            idx.append(i)
        i += 1
    if len(idx) < 2:
        raise _err(len(lines), "MOTION needs 'Frames:' and 'Frame Time:' lines")
    raw_n = _header_value(lines[idx[0]], idx[0] + 1, "Frames")
    if not re.fullmatch(r"[0-9]+", raw_n):
        raise _err(idx[0] + 1, f"Frames must be a non-negative integer, got {raw_n!r}")
    raw_dt = _header_value(lines[idx[1]], idx[1] + 1, "Frame Time")
    try:
        dt = float(raw_dt)
    except ValueError:
        raise _err(idx[1] + 1, f"Frame Time is not a number: {raw_dt!r}") from None
    if not (math.isfinite(dt) and dt > 0):
        raise _err(idx[1] + 1, f"Frame Time must be positive, got {raw_dt}")
    return int(raw_n), dt, idx[1] + 1


def _parse_frames(lines: list[str], first: int, n_channels: int, declared: int) -> np.ndarray:
    """Parse the frame block (lines[first:]) into (T, n_channels) float64.

    Blank lines are skipped.  A last line shorter than a frame (a stray
    ``.0`` or a cut-off frame) is dropped with a warning.  More lines than
    ``declared`` are cut to ``declared``; fewer are used as they are, with a
    warning.  Any other wrong column count or non-finite value raises.
    """
    numbered = [(k + 1, s) for k, s in enumerate(lines[first:], start=first) if s.strip()]
    if numbered:
        last_no, last = numbered[-1]
        n_last = len(last.split())
        if n_last < n_channels:
            warnings.warn(f"BVH line {last_no}: ignoring a trailing line of {n_last} value(s) "
                          f"(a frame has {n_channels})", stacklevel=3)
            numbered.pop()
    if len(numbered) > declared:
        warnings.warn(f"BVH header says Frames: {declared} but {len(numbered)} frame lines are "
                      f"present; using the first {declared}", stacklevel=3)
        numbered = numbered[:declared]
    elif len(numbered) < declared:
        warnings.warn(f"BVH header says Frames: {declared} but {len(numbered)} frame lines are "
                      "present; using those", stacklevel=3)
    if not numbered:
        return np.zeros((0, n_channels))
    data = _loadtxt([s for _, s in numbered], n_channels)
    if data is None:
        _raise_bad_line(numbered, n_channels)
    bad = ~np.isfinite(data).all(axis=1)
    if bad.any():
        raise _err(numbered[int(np.argmax(bad))][0], "non-finite value in frame data")
    return data


def _loadtxt(rows: list[str], n_channels: int) -> np.ndarray | None:
    """Fast C parse of whitespace-separated rows; None if anything is off."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            data = np.loadtxt(rows, dtype=np.float64, ndmin=2, comments=None)
    except ValueError:
        return None
    if data.shape != (len(rows), n_channels):
        return None
    return data


def _raise_bad_line(numbered: list[tuple[int, str]], n_channels: int) -> None:
    """Find and report the first frame line with a wrong count or a non-number."""
    for lineno, s in numbered:
        tokens = s.split()
        if len(tokens) != n_channels:
            raise _err(lineno, f"frame has {len(tokens)} values, expected {n_channels}")
        try:
            [float(t) for t in tokens]
        except ValueError:
            raise _err(lineno, "frame contains a value that is not a number") from None
    raise UserError("BVH frame data could not be parsed")  # pragma: no cover - loadtxt disagreed


def read_bvh(path) -> BVHMotion:
    """Read a BVH file; see the module docstring for what is accepted."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig", errors="replace")
    except FileNotFoundError:
        raise UserError(f"no such BVH file: {path}") from None
    except (IsADirectoryError, PermissionError) as e:
        raise UserError(f"cannot read {path}: {e}") from None
    return parse_bvh(text, source=str(path))


def parse_bvh(text: str, source: str = "<string>") -> BVHMotion:
    """Parse BVH text (see :func:`read_bvh`); ``source`` prefixes error messages."""
    lines = text.splitlines()
    try:
        h, motion_at = _parse_header(lines)
        declared, dt, first = _motion_preamble(lines, motion_at)
        n_channels = sum(len(c) for c in h.channels)
        if n_channels == 0:
            raise _err(motion_at + 1, "the hierarchy declares no channels")
        frames = _parse_frames(lines, first, n_channels, declared)
    except UserError as e:
        raise UserError(f"{source}: {e}") from None
    return BVHMotion(
        names=h.names, parents=np.array(h.parents, dtype=np.int64),
        offsets=np.array(h.offsets, dtype=np.float64).reshape(-1, 3), channels=h.channels,
        frame_time=dt, frames=frames,
        end_site_parents=np.array(h.end_parents, dtype=np.int64),
        end_site_offsets=np.array(h.end_offsets, dtype=np.float64).reshape(-1, 3))
