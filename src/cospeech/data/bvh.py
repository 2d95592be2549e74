"""BVH (Biovision hierarchy) export and import.

Writer — :func:`write_bvh` exports a dirvec motion (T, 126), TED frame, so
it opens in Blender and other DCC tools:

* frame conversion to a Y-up BVH frame, a proper rotation:
  ``(x, y, z)_BVH = (x, −y, −z)_TED`` (x = subject's left, y = up,
  z = forward);
* root = ``spine`` (joint 0) with 6 channels (position is always 0: the
  representation has no root translation); every other joint has 3;
* rest pose = the mean pose (:data:`~cospeech.skeleton.MEAN_DIR_VEC`,
  each bone renormalised); offsets = bone length × ``scale`` × rest
  direction;
* a dirvec frame gives every bone its own direction, so a joint with
  several children (neck, nose, wrists) cannot orient them all with one
  rotation: for each child bone of such a joint a zero-offset intermediate
  joint ``<parent>__<child>`` is inserted and carries that bone's rotation.
  The export is exact (positions round-trip to ~1e-6);
* each bone's global rotation is the minimal (swing) rotation from its rest
  direction to the frame's direction; channels store the local rotation
  (parent⁻¹ · global) as ``Zrotation Xrotation Yrotation`` in degrees, i.e.
  R = Rz·Rx·Ry applied to child offsets (intrinsic ZXY).

Reader — :func:`read_bvh` parses any BVH: channel order per joint as in
the header, 0–6 channels, position channels on any joint, End Sites.  It
parses linearly and never trusts header counts for loops: a ``Frames:``
count larger than the data present uses the lines present (with a
warning); blank lines and a stray short trailing line (e.g. ``.0``) are
ignored; anything else malformed raises :class:`UserError` naming the
line (fuzz-tested: tests/test_bvh_fuzz.py).  :func:`forward_kinematics`
gives joint positions (T, J, 3), vectorised over frames and (for the
local rotations, :func:`local_rotations`) over joints; it can compute just
some joints (and their ancestors) and return their global rotations too
(a 1-minute BEAT take, 7,200 frames × 75 joints: ~0.4 s on one core; the
source adapters run it only on the frames their 15 Hz grid uses).
:func:`bvh_to_dirvec` reads a file written by :func:`write_bvh` back into
dirvecs.
"""

from __future__ import annotations

import math
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from .. import FPS
from ..errors import UserError
from ..io import atomic_write
from ..skeleton import (DIM, JOINT_NAMES, LENGTHS, MEAN_DIR_VEC, N_BONES, N_JOINTS, PAIRS,
                        normalize_vectors, positions_to_dirvec)

#: TED -> BVH axes: (x, y, z)_BVH = (x, -y, -z)_TED.  Its own inverse.
TED_TO_BVH = np.diag([1.0, -1.0, -1.0])
EULER_ORDER = "ZXY"  # channel order written by write_bvh (intrinsic)
ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
JOINT_CHANNELS = ("Zrotation", "Xrotation", "Yrotation")
VALID_CHANNELS = frozenset(f"{a}{k}" for a in "XYZ" for k in ("position", "rotation"))


# ============================================================================
# Writer
# ============================================================================

@dataclass(frozen=True)
class _ExportJoint:
    """One BVH joint of the export hierarchy.

    ``bone`` is the dirvec bone whose rotation this joint carries (-1: none,
    its local rotation is identity); ``offset_bone`` the bone whose vector
    is this joint's offset from its parent (-1: zero offset).
    """

    name: str
    parent: int
    bone: int
    offset_bone: int


def _children() -> dict[int, list[int]]:
    """Skeleton joint -> bones leaving it, in dirvec order."""
    out: dict[int, list[int]] = {j: [] for j in range(N_JOINTS)}
    for b, (p, _) in enumerate(PAIRS):
        out[int(p)].append(b)
    return out


def export_hierarchy() -> list[_ExportJoint]:
    """The BVH joints written by :func:`write_bvh`, in depth-first (file) order.

    Single-child skeleton joints carry their bone's rotation themselves;
    multi-child joints get one zero-offset ``<parent>__<child>`` joint per
    child bone.  Leaf joints (finger tips, ears) carry no bone.
    """
    kids = _children()
    joints: list[_ExportJoint] = []
    # stack items: ("joint", skeleton joint, bvh parent, offset bone) or ("mid", bone, bvh parent, -1)
    stack: list[tuple[str, int, int, int]] = [("joint", 0, -1, -1)]
    while stack:
        kind, k, parent, offset_bone = stack.pop()
        me = len(joints)
        if kind == "mid":
            child = int(PAIRS[k, 1])
            joints.append(_ExportJoint(f"{JOINT_NAMES[int(PAIRS[k, 0])]}__{JOINT_NAMES[child]}",
                                       parent, k, -1))
            stack.append(("joint", child, me, k))
            continue
        bones = kids[k]
        if len(bones) == 1:
            joints.append(_ExportJoint(JOINT_NAMES[k], parent, bones[0], offset_bone))
            stack.append(("joint", int(PAIRS[bones[0], 1]), me, bones[0]))
        else:
            joints.append(_ExportJoint(JOINT_NAMES[k], parent, -1, offset_bone))
            stack.extend(("mid", b, me, -1) for b in reversed(bones))
    return joints


def rest_directions() -> np.ndarray:
    """Rest-pose bone directions (42, 3) in the BVH frame: the renormalised mean pose."""
    rest = normalize_vectors(MEAN_DIR_VEC.astype(np.float64)[None])[0].reshape(N_BONES, 3)
    return rest @ TED_TO_BVH.T


def swing_rotations(src: np.ndarray, dst: np.ndarray) -> Rotation:
    """Minimal rotations taking unit vectors ``src`` to ``dst`` (both (N, 3)).

    For (near-)opposite vectors the axis is any vector perpendicular to
    ``src``; the result is a :class:`Rotation` of length N.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    axis = np.cross(src, dst)
    sin = np.linalg.norm(axis, axis=-1)
    cos = np.einsum("ij,ij->i", src, dst)
    angle = np.arctan2(sin, cos)
    unit = np.zeros_like(axis)
    ok = sin > 1e-12
    unit[ok] = axis[ok] / sin[ok, None]
    flip = ~ok & (cos < 0)
    if flip.any():
        # any axis perpendicular to src: cross with the least aligned basis vector
        basis = np.eye(3)[np.argmin(np.abs(src[flip]), axis=-1)]
        perp = np.cross(src[flip], basis)
        unit[flip] = perp / np.linalg.norm(perp, axis=-1, keepdims=True)
        angle[flip] = math.pi
    return Rotation.from_rotvec(unit * angle[:, None])


def _local_euler(dirvec: np.ndarray, joints: list[_ExportJoint]) -> np.ndarray:
    """Per-frame local ZXY Euler angles in degrees, (T, n_joints, 3)."""
    t = len(dirvec)
    d = dirvec.astype(np.float64).reshape(t, N_BONES, 3) @ TED_TO_BVH.T
    rest = rest_directions()
    glob = {}  # joint index -> Rotation (T,)
    ident = Rotation.identity(t)
    euler = np.zeros((t, len(joints), 3))
    with warnings.catch_warnings():
        # exact at gimbal lock too: scipy zeroes the third angle and folds it into the first
        warnings.filterwarnings("ignore", message=".*[Gg]imbal lock.*")
        for i, j in enumerate(joints):
            parent = glob[j.parent] if j.parent >= 0 else ident
            if j.bone < 0:
                glob[i] = parent
                continue
            g = swing_rotations(np.broadcast_to(rest[j.bone], (t, 3)), d[:, j.bone])
            glob[i] = g
            euler[:, i] = (parent.inv() * g).as_euler(EULER_ORDER, degrees=True)
    return euler


def _header_lines(joints: list[_ExportJoint], scale: float) -> list[str]:
    """HIERARCHY section text (lines) of the export skeleton."""
    rest = rest_directions()
    kids: dict[int, list[int]] = {i: [] for i in range(len(joints))}
    for i, j in enumerate(joints):
        if j.parent >= 0:
            kids[j.parent].append(i)
    lines = ["HIERARCHY"]
    # explicit stack of ("open", i) / ("close", depth) so depth never hits recursion limits
    stack: list[tuple[str, int]] = [("open", 0)]
    depth_of = {0: 0}
    while stack:
        kind, i = stack.pop()
        if kind == "close":
            lines.append("\t" * i + "}")
            continue
        j, dep = joints[i], depth_of[i]
        ind = "\t" * dep
        off = (np.zeros(3) if j.offset_bone < 0
               else LENGTHS[j.offset_bone] * scale * rest[j.offset_bone])
        lines.append(f"{ind}{'ROOT' if j.parent < 0 else 'JOINT'} {j.name}")
        lines.append(f"{ind}{{")
        lines.append(f"{ind}\tOFFSET {off[0]:.6f} {off[1]:.6f} {off[2]:.6f}")
        ch = ROOT_CHANNELS if j.parent < 0 else JOINT_CHANNELS
        lines.append(f"{ind}\tCHANNELS {len(ch)} {' '.join(ch)}")
        if not kids[i]:
            # End Site a quarter bone further along the bone, so viewers draw the tip
            tip = 0.25 * off
            lines += [f"{ind}\tEnd Site", f"{ind}\t{{",
                      f"{ind}\t\tOFFSET {tip[0]:.6f} {tip[1]:.6f} {tip[2]:.6f}", f"{ind}\t}}"]
        stack.append(("close", dep))
        for k in reversed(kids[i]):
            depth_of[k] = dep + 1
            stack.append(("open", k))
    return lines


def write_bvh(path, dirvec: np.ndarray, fps: float = FPS, scale: float = 100.0) -> Path:
    """Export unit dirvecs (T, 126), TED frame, at ``fps`` Hz to a BVH file.

    ``scale`` multiplies the skeleton's bone lengths (skeleton units) into
    BVH offset units.  Written atomically; returns the path.
    """
    dirvec = np.asarray(dirvec)
    if dirvec.ndim != 2 or dirvec.shape[1] != DIM or len(dirvec) == 0:
        raise UserError(f"dirvec must be (T, {DIM}) with T >= 1, got shape {dirvec.shape}")
    if not np.all(np.isfinite(dirvec)):
        raise UserError("dirvec contains NaN or infinite values")
    if not (math.isfinite(fps) and fps > 0):
        raise UserError(f"fps must be positive, got {fps}")
    if not (math.isfinite(scale) and scale > 0):
        raise UserError(f"scale must be positive, got {scale}")
    dirvec = normalize_vectors(dirvec.astype(np.float64))
    joints = export_hierarchy()
    euler = _local_euler(dirvec, joints)
    t = len(dirvec)
    # root: 3 zero positions + ZXY rotation; others: ZXY rotation
    frames = np.concatenate([np.zeros((t, 3)), euler.reshape(t, -1)], axis=1)
    frames[np.abs(frames) < 5e-7] = 0.0  # no "-0.000000"
    lines = _header_lines(joints, scale)
    lines += ["MOTION", f"Frames: {t}", f"Frame Time: {1.0 / fps:.8f}"]
    body = "\n".join(" ".join(f"{v:.6f}" for v in row) for row in frames)
    path = Path(path)
    with atomic_write(path, "w") as f:
        f.write("\n".join(lines) + "\n" + body + "\n")
    return path


# ============================================================================
# Reader
# ============================================================================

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


# ============================================================================
# Forward kinematics
# ============================================================================

def axis_rotation(axis: str, degrees: np.ndarray) -> np.ndarray:
    """Right-handed rotation matrices (T, 3, 3) about ``axis`` ('X', 'Y' or 'Z')."""
    a = np.radians(np.asarray(degrees, dtype=np.float64))
    c, s = np.cos(a), np.sin(a)
    m = np.zeros(a.shape + (3, 3))
    i = "XYZ".index(axis)
    j, k = (i + 1) % 3, (i + 2) % 3
    m[..., i, i] = 1.0
    m[..., j, j] = c
    m[..., k, k] = c
    m[..., j, k] = -s
    m[..., k, j] = s
    return m


_SKEW = np.zeros((4, 3, 3))  # generators of rotations about X, Y, Z (and none)
_SKEW[0, 1, 2], _SKEW[0, 2, 1] = -1.0, 1.0
_SKEW[1, 0, 2], _SKEW[1, 2, 0] = 1.0, -1.0
_SKEW[2, 0, 1], _SKEW[2, 1, 0] = -1.0, 1.0


def local_rotations(bvh: BVHMotion, joints) -> np.ndarray:
    """Local rotations (T, K, 3, 3) of the joints ``joints`` (indices), all at once.

    Rotation channels compose in file order as intrinsic rotations
    (``Zrotation Xrotation Yrotation`` → Rz·Rx·Ry, applied to column
    vectors).  Each elementary rotation is I + sin a·K + (1 − cos a)·K²
    (Rodrigues, K the axis generator), vectorised over frames and joints.
    """
    t, joints = bvh.n_frames, list(joints)
    slots = max([sum(c.endswith("rotation") for c in bvh.channels[j]) for j in joints] + [0])
    out = np.broadcast_to(np.eye(3), (t, len(joints), 3, 3)).copy()
    for k in range(slots):
        axis = np.full(len(joints), 3)
        cols = np.zeros(len(joints), dtype=np.int64)
        for i, j in enumerate(joints):
            rots = [(n, c) for n, c in enumerate(bvh.channels[j]) if c.endswith("rotation")]
            if k < len(rots):
                axis[i] = "XYZ".index(rots[k][1][0])
                cols[i] = bvh.channel_starts[j] + rots[k][0]
        a = np.where(axis < 3, np.radians(bvh.frames[:, cols]), 0.0)  # (T, K)
        gen = _SKEW[axis]
        m = (np.eye(3) + np.sin(a)[..., None, None] * gen
             + (1.0 - np.cos(a))[..., None, None] * (gen @ gen))
        out = np.matmul(out, m)
    return out


def local_transforms(bvh: BVHMotion, j: int) -> tuple[np.ndarray, np.ndarray]:
    """Joint ``j``'s local rotation (T, 3, 3) and translation (T, 3).

    Rotations as in :func:`local_rotations`.  Position channels replace the
    matching component of the OFFSET (the common convention: a root's
    position channels are its absolute position).
    """
    return local_rotations(bvh, [j])[:, 0], _translation(bvh, j).copy()


def _translation(bvh: BVHMotion, j: int) -> np.ndarray:
    """Joint ``j``'s local translation (T, 3): OFFSET, position channels replacing components."""
    pos = [(k, c) for k, c in enumerate(bvh.channels[j]) if c.endswith("position")]
    if not pos:
        return np.broadcast_to(bvh.offsets[j], (bvh.n_frames, 3))
    trans = np.broadcast_to(bvh.offsets[j], (bvh.n_frames, 3)).copy()
    for k, name in pos:
        trans[:, "XYZ".index(name[0])] = bvh.frames[:, int(bvh.channel_starts[j]) + k]
    return trans


def _ancestors(bvh: BVHMotion, wanted: list[int]) -> list[int]:
    """``wanted`` joints and all their ancestors, in file order (parents first)."""
    need = set()
    for j in wanted:
        while j >= 0 and j not in need:
            need.add(j)
            j = int(bvh.parents[j])
    return sorted(need)


def forward_kinematics(bvh: BVHMotion, *, end_sites: bool = False, joints=None,
                       rotations: bool = False):
    """World positions of joints, (T, J, 3) (or (T, J + E, 3) with ``end_sites``).

    Units are those of the file's offsets.  Vectorised over frames; one
    pass over the joints (parents come first).  End-site positions follow
    the joints in declaration order.  ``joints`` (names) restricts the
    output to those joints, in that order, and computes only them and
    their ancestors (``end_sites`` then adds the end sites of those
    joints).  With ``rotations=True`` the result is ``(positions,
    global_rotations)``, the latter (T, K, 3, 3) for the returned joints
    (end sites take their parent's rotation).
    """
    n = len(bvh.names)
    out_idx = list(range(n)) if joints is None else [bvh.index(name) for name in joints]
    order = _ancestors(bvh, out_idx) if joints is not None else list(range(n))
    pos: dict[int, np.ndarray] = {}
    glob: dict[int, np.ndarray] = {}
    local = local_rotations(bvh, order)
    for i, j in enumerate(order):
        rot, trans = local[:, i], _translation(bvh, j)
        p = int(bvh.parents[j])
        if p < 0:
            pos[j], glob[j] = trans, rot
        else:
            pos[j] = pos[p] + np.einsum("tij,tj->ti", glob[p], trans)
            glob[j] = np.matmul(glob[p], rot)
    out = [pos[j] for j in out_idx]
    out_rot = [glob[j] for j in out_idx]
    if end_sites:
        keep = set(out_idx)
        for p, off in zip(bvh.end_site_parents, bvh.end_site_offsets):
            if int(p) in keep:
                out.append(pos[int(p)] + glob[int(p)] @ off)
                out_rot.append(glob[int(p)])
    t = bvh.n_frames
    positions = np.stack(out, axis=1) if out else np.zeros((t, 0, 3))
    if not rotations:
        return positions
    return positions, (np.stack(out_rot, axis=1) if out_rot else np.zeros((t, 0, 3, 3)))


def bvh_to_dirvec(path) -> np.ndarray:
    """Read a BVH written by :func:`write_bvh` back to unit dirvecs (T, 126), TED frame.

    Picks the 43 skeleton joints by name, undoes the axis conversion (scale
    drops out of the directions).  Other BVH skeletons need their own
    adapter (BEAT, Trinity).
    """
    bvh = read_bvh(path)
    missing = [n for n in JOINT_NAMES if n not in bvh.names]
    if missing:
        raise UserError(f"{path}: not a cospeech BVH export; missing joints "
                        f"{', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''}")
    if bvh.n_frames == 0:
        raise UserError(f"{path}: BVH has no frames")
    pos = forward_kinematics(bvh)[:, [bvh.index(n) for n in JOINT_NAMES]]
    return positions_to_dirvec(pos @ TED_TO_BVH.T)
