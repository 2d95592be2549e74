"""BVH forward kinematics: per-joint local rotations and global joint positions.

Holds :func:`axis_rotation`, :func:`local_rotations`, :func:`local_transforms`
and :func:`forward_kinematics` (positions (T, J, 3), vectorised over frames,
optionally only some joints and their ancestors, optionally with global
rotations) for a :class:`~cospeech.data.bvh.reader.BVHMotion`.
Re-exported by :mod:`cospeech.data.bvh`.
"""

from __future__ import annotations

import numpy as np

from .reader import BVHMotion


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
