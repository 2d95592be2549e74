"""BVH writer: export a dirvec motion (T, 126), TED frame, as a BVH file.

Holds the axis/channel constants of the export (:data:`TED_TO_BVH`,
:data:`EULER_ORDER`, :data:`ROOT_CHANNELS`, :data:`JOINT_CHANNELS`), the
exported hierarchy (:func:`export_hierarchy`, :func:`rest_directions`),
:func:`swing_rotations` and :func:`write_bvh`.  See :mod:`cospeech.data.bvh`
(which re-exports these names) for the exact hierarchy.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ... import FPS
from ...errors import UserError
from ...io import atomic_write
from ...skeleton import DIM, JOINT_NAMES, LENGTHS, MEAN_DIR_VEC, N_BONES, N_JOINTS, PAIRS, normalize_vectors

#: TED -> BVH axes: (x, y, z)_BVH = (x, -y, -z)_TED.  Its own inverse.
TED_TO_BVH = np.diag([1.0, -1.0, -1.0])
EULER_ORDER = "ZXY"  # channel order written by write_bvh (intrinsic)
ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
JOINT_CHANNELS = ("Zrotation", "Xrotation", "Yrotation")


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
