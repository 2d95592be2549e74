"""Builders for the source-adapter tests: known motion written in real formats.

``world_motion`` makes smooth 43-joint motion with the synthetic world's
joint-angle kinematics; ``ik_bvh_text`` writes it as a BVH on a given
skeleton (BEAT's 75 joints or Trinity's 57, their names, hierarchy and
channel orders) by inverse kinematics, so an adapter that reads the file
back must recover the known dirvecs.  The tests at the bottom check the
builders themselves.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation

from cospeech.data import bvh as bvhmod
from cospeech.data.bvh.to_ted import BEAT_MAP, FACE_JOINTS, face_template, skeleton_facts
from cospeech.data.world.kinematics import pose_dirvec
from cospeech.skeleton import BONE, JOINT, JOINT_NAMES, N_BONES, PAIRS, PARENT, dirvec_to_positions

#: TED frame -> a Y-up BVH frame whose subject faces +Z (left = +X).
TED_TO_YUP = np.diag([1.0, -1.0, -1.0])

# Rest (T-pose) positions of the left half of a BEAT-like skeleton, cm, Y up, facing +Z.
_LEFT = {
    "Shoulder": (3, 150, 0), "Arm": (17, 151, -1), "ForeArm": (45, 151, -1), "Hand": (70, 151, -1),
    "HandMiddle1": (79.5, 151, -0.5), "HandMiddle2": (84, 151, -0.5), "HandMiddle3": (87, 151, -0.5),
    "HandMiddle4": (89.5, 151, -0.5), "HandRing": (72, 151, -2), "HandRing1": (79, 151, -2.5),
    "HandRing2": (83, 151, -2.5), "HandRing3": (86, 151, -2.5), "HandRing4": (88.5, 151, -2.5),
    "HandPinky": (73, 151, -3), "HandPinky1": (78, 151, -4), "HandPinky2": (81, 151, -4),
    "HandPinky3": (83.5, 151, -4), "HandPinky4": (85.5, 151, -4), "HandIndex": (72, 151, 0.5),
    "HandIndex1": (79.5, 151, 1.2), "HandIndex2": (83.5, 151, 1.2), "HandIndex3": (86.5, 151, 1.2),
    "HandIndex4": (89, 151, 1.2), "HandThumb1": (73, 150, 2), "HandThumb2": (76, 149.5, 4),
    "HandThumb3": (78.5, 149, 5.5), "HandThumb4": (81, 148.5, 6.5),
    "UpLeg": (9, 95, 0), "Leg": (9, 52, 0), "Foot": (9, 9, -2), "ForeFoot": (9, 3, 6),
    "ToeBase": (9, 1, 12), "ToeBaseEnd": (9, 1, 18),
}
_MID = {"Hips": (0, 100, 0), "Spine": (0, 110, -1), "Spine1": (0, 120, -1), "Spine2": (0, 130, -1),
        "Spine3": (0, 140, -1), "Neck": (0, 155, 0), "Neck1": (0, 160, 1), "Head": (0, 166, 2),
        "HeadEnd": (0, 184, 2), "pCube4": (0, 140, 8)}


def rest_position(name: str) -> np.ndarray:
    if name in _MID:
        return np.array(_MID[name], float)
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        if name.startswith(side):
            x, y, z = _LEFT[name[len(side):]]
            return np.array([sign * x, y, z], float)
    raise KeyError(name)


def beat_skeleton() -> dict:
    """BEAT's 75 joints (asset order and parents) with rest offsets and 13 End Sites."""
    f = skeleton_facts()
    names, parents = f["beat_joint_names"], f["beat_joint_parents"]
    ends = [n for n in names if n == "HeadEnd" or n.endswith("4") or n.endswith("ToeBaseEnd")]
    return _skeleton(names, parents, {n: np.array([0, 4.0, 0]) if n == "HeadEnd" else
                                      _tip(names, parents, n) for n in ends})


def trinity_skeleton() -> dict:
    """Trinity / GENEA 2020's 57 joints (asset order) with a hierarchy of the same naming."""
    names = skeleton_facts()["trinity_joint_names"]
    parent_name = {"Hips": None, "Spine": "Hips", "Spine1": "Spine", "Spine2": "Spine1",
                   "Spine3": "Spine2", "Neck": "Spine3", "Neck1": "Neck", "Head": "Neck1",
                   "pCube4": "Spine3"}
    for side in ("Left", "Right"):
        s = side
        parent_name.update({f"{s}Shoulder": "Spine3", f"{s}Arm": f"{s}Shoulder",
                            f"{s}ForeArm": f"{s}Arm", f"{s}Hand": f"{s}ForeArm",
                            f"{s}UpLeg": "Hips", f"{s}Leg": f"{s}UpLeg", f"{s}Foot": f"{s}Leg",
                            f"{s}ForeFoot": f"{s}Foot", f"{s}ToeBase": f"{s}ForeFoot"})
        for fng in ("Thumb", "Index", "Middle", "Ring", "Pinky"):
            parent_name.update({f"{s}Hand{fng}1": f"{s}Hand", f"{s}Hand{fng}2": f"{s}Hand{fng}1",
                                f"{s}Hand{fng}3": f"{s}Hand{fng}2"})
    parents = [-1 if parent_name[n] is None else names.index(parent_name[n]) for n in names]
    ends = {"Head": np.array([0, 18.0, 0])}
    for n in names:
        if n.endswith("3") or n.endswith("ToeBase"):
            ends[n] = _tip(names, parents, n)
    return _skeleton(names, parents, ends)


def _tip(names, parents, n):
    """End Site offset: continue the joint's incoming bone by 2.5 cm."""
    d = rest_position(n) - rest_position(names[parents[names.index(n)]])
    return 2.5 * d / np.linalg.norm(d)


def _skeleton(names, parents, ends: dict) -> dict:
    rest = np.array([rest_position(n) for n in names])
    offsets = np.array([rest[j] - (rest[p] if p >= 0 else 0) for j, p in enumerate(parents)])
    return {"names": list(names), "parents": np.array(parents), "offsets": offsets, "rest": rest,
            "ends": ends}


def world_motion(n_frames: int, fps: float, seed: int = 0, speed: float = 1.0) -> np.ndarray:
    """Smooth, varied 43-joint motion (T, 126) from the world's joint-angle FK."""
    rng = np.random.default_rng(seed)

    def track(n, lo, hi):
        x = gaussian_filter1d(rng.normal(size=(n_frames + 200, n)), 0.35 * fps / speed, axis=0)[100:-100]
        x = (x - x.mean(0)) / (x.std(0) + 1e-9)
        return lo + (hi - lo) * (0.5 + 0.35 * np.clip(x, -1.4, 1.4))

    lo = np.array([-0.3, 0.0, -0.5, 0.1, -0.8, -0.4, -0.3])
    hi = np.array([1.5, 1.2, 0.8, 2.0, 0.8, 0.4, 0.3])
    return pose_dirvec(left_arm=track(7, lo, hi), right_arm=track(7, lo, hi),
                       left_curl=track(5, 0.0, 1.2), right_curl=track(5, 0.0, 1.2),
                       left_spread=track(1, 0.5, 1.5)[:, 0], right_spread=track(1, 0.5, 1.5)[:, 0],
                       head=track(3, -0.3, 0.3), torso=track(3, -0.15, 0.15))


def _swing(src, dst):
    return bvhmod.swing_rotations(src, dst).as_matrix()


def _kabsch(src, dst, w):
    """Rotations (T, 3, 3) best mapping unit vectors src (T, K, 3) onto dst (T, K, 3)."""
    h = np.einsum("k,tki,tkj->tij", w, src, dst)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.einsum("tji,tkj->tik", vt, u)))
    fix = np.ones((len(d), 3))
    fix[:, 2] = d
    return np.einsum("tji,tj,tkj->tik", vt, fix, u)


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def ik_global_rotations(dirvec, skel, mapping=None, *, to_bvh=TED_TO_YUP, root_pos=None):
    """Global rotations (T, J, 3, 3) and positions (T, J, 3) that reproduce ``dirvec``."""
    mapping = mapping or BEAT_MAP.joints
    names, parents, offsets = skel["names"], skel["parents"], skel["offsets"]
    t = len(dirvec)
    d = _unit(np.asarray(dirvec, float).reshape(t, N_BONES, 3) @ to_bvh.T)
    inv = {b: ted for ted, b in mapping.items()}
    idx = {n: i for i, n in enumerate(names)}
    kids = {j: [c for c in range(len(names)) if parents[c] == j] for j in range(len(names))}
    G = np.zeros((t, len(names), 3, 3))
    P = np.zeros((t, len(names), 3))
    P[:, 0] = offsets[0] if root_pos is None else root_pos
    coeffs, _ = face_template()
    for j, name in enumerate(names):
        parent_rot = G[:, parents[j]] if parents[j] >= 0 else np.broadcast_to(np.eye(3), (t, 3, 3))
        src, dst = [], []
        for c in kids[j]:
            ted = inv.get(names[c])
            if ted is None or PARENT[JOINT[ted]] < 0:
                continue
            dd = d[:, BONE[JOINT_NAMES[PARENT[JOINT[ted]]], ted]]
            origin = P[:, idx[mapping[JOINT_NAMES[PARENT[JOINT[ted]]]]]]
            if idx[mapping[JOINT_NAMES[PARENT[JOINT[ted]]]]] == j:
                v = dd
            else:  # ray from the TED parent, sphere around this joint: the child lies on both
                oc = origin - P[:, j]
                b = np.einsum("ti,ti->t", dd, oc)
                disc = b ** 2 - (np.einsum("ti,ti->t", oc, oc) - offsets[c] @ offsets[c])
                lam = -b + np.sqrt(np.maximum(disc, 0.0))
                v = origin + lam[:, None] * dd - P[:, j]
            src.append(np.broadcast_to(_unit(offsets[c]), (t, 3)))
            dst.append(_unit(v))
        if name == BEAT_MAP.head:
            face = _face_vectors(dirvec) @ to_bvh.T  # (T, 5, 3) neck -> face joint
            G[:, j] = _kabsch(np.broadcast_to(coeffs, face.shape), face, np.ones(5))
        elif len(src) == 1:
            G[:, j] = _swing(np.einsum("tij,tj->ti", parent_rot, src[0]), dst[0]) @ parent_rot
        elif src:
            w = np.array([1e6] + [1.0] * (len(src) - 1))
            G[:, j] = _kabsch(np.stack(src, 1), np.stack(dst, 1), w)
        else:
            G[:, j] = parent_rot
        for c in kids[j]:
            P[:, c] = P[:, j] + G[:, j] @ offsets[c]
    return G, P


def _face_vectors(dirvec):
    """Neck -> face joint vectors (T, 5, 3), TED frame, skeleton units."""
    pos = dirvec_to_positions(dirvec)
    return pos[:, [JOINT[n] for n in FACE_JOINTS]] - pos[:, [JOINT["neck"]]]


def ik_bvh_text(dirvec, skel, *, fps, root_order="XYZ", order="YXZ", mapping=None,
                turn=None, declared_frames=None, trailing="", sway=True) -> str:
    """A BVH (text) of ``dirvec`` on ``skel``: root 6 channels, others 3 rotations.

    The skeleton is Y-up facing +Z; ``turn`` (3, 3) rotates the whole take
    (e.g. to face -Z, or to be Z-up).  ``order`` is the rotation channel
    order (e.g. BEAT ``YXZ``, Trinity ``ZXY``); ``declared_frames``
    overrides the ``Frames:`` count (a quirk); ``trailing`` is appended
    after the frame lines (e.g. ``".0\\n"``).
    """
    t = len(dirvec)
    turn = np.eye(3) if turn is None else np.asarray(turn, float)
    root = np.broadcast_to(skel["rest"][0], (t, 3)).copy()
    if sway:
        root[:, 0] += 2.0 * np.sin(np.arange(t) / fps * 0.7)
    G, _ = ik_global_rotations(dirvec, skel, mapping, root_pos=root)
    parents = skel["parents"]
    cols = [root @ turn.T]
    for j in range(len(skel["names"])):
        local = (turn @ G[:, j] if parents[j] < 0
                 else np.einsum("tji,tjk->tik", G[:, parents[j]], G[:, j]))
        with warnings.catch_warnings():  # exact at gimbal lock too (third angle folded in)
            warnings.filterwarnings("ignore", message=".*[Gg]imbal lock.*")
            cols.append(Rotation.from_matrix(local).as_euler(order, degrees=True))
    frames = np.concatenate(cols, axis=1)
    header = _header(skel, root_order, order)
    n = t if declared_frames is None else declared_frames
    body = "\n".join(" ".join(f"{v:.5f}" for v in row) for row in frames)
    return "\n".join(header + ["MOTION", f"Frames: {n}", f"Frame Time: {1.0 / fps:.7f}"]) + \
        "\n" + body + "\n" + trailing


def _header(skel, root_order, order) -> list[str]:
    names, parents, offsets, ends = skel["names"], skel["parents"], skel["offsets"], skel["ends"]
    rot = " ".join(f"{a}rotation" for a in order)
    lines = ["HIERARCHY"]

    def emit(j, depth):
        ind = "\t" * depth
        o = offsets[j]
        lines.append(f"{ind}{'ROOT' if parents[j] < 0 else 'JOINT'} {names[j]}")
        lines.append(f"{ind}{{")
        lines.append(f"{ind}\tOFFSET {o[0]:.6f} {o[1]:.6f} {o[2]:.6f}")
        if parents[j] < 0:
            pos = " ".join(f"{a}position" for a in root_order)
            lines.append(f"{ind}\tCHANNELS 6 {pos} {rot}")
        else:
            lines.append(f"{ind}\tCHANNELS 3 {rot}")
        for c in [c for c in range(len(names)) if parents[c] == j]:
            emit(c, depth + 1)
        if names[j] in ends:
            e = ends[names[j]]
            lines.extend([f"{ind}\tEnd Site", f"{ind}\t{{", f"{ind}\t\tOFFSET {e[0]:.6f} {e[1]:.6f} {e[2]:.6f}",
                          f"{ind}\t}}"])
        lines.append(f"{ind}}}")

    emit(0, 0)
    return lines


def mirror_text_x(text: str) -> str:
    """Reflect a BVH's geometry across x = 0 (a left-handed copy with the same names).

    OFFSETs and Xposition negate x; Yrotation and Zrotation change sign.
    """
    b = bvhmod.parse_bvh(text)
    frames = b.frames.copy()
    for j, ch in enumerate(b.channels):
        for k, name in enumerate(ch):
            if name in ("Xposition", "Yrotation", "Zrotation"):
                frames[:, b.channel_starts[j] + k] *= -1
    head, _, _ = text.partition("MOTION")
    out = []
    for line in head.splitlines():
        s = line.strip()
        if s.startswith("OFFSET"):
            x, y, z = (float(v) for v in s.split()[1:])
            line = line[:len(line) - len(line.lstrip())] + f"OFFSET {-x:.6f} {y:.6f} {z:.6f}"
        out.append(line)
    body = "\n".join(" ".join(f"{v:.5f}" for v in row) for row in frames)
    return "\n".join(out + ["MOTION", f"Frames: {b.n_frames}", f"Frame Time: {b.frame_time:.7f}"]) + \
        "\n" + body + "\n"


def swap_names_text(text: str) -> str:
    """Swap every Left/Right joint name (a mislabelled copy with proper geometry)."""
    return text.replace("Left", "\0").replace("Right", "Left").replace("\0", "Right")


def angle_deg(a, b) -> np.ndarray:
    """Per-bone angles (T, 42) in degrees between two dirvec tracks."""
    a = np.asarray(a, float).reshape(len(a), N_BONES, 3)
    b = np.asarray(b, float).reshape(len(b), N_BONES, 3)
    cos = np.einsum("tbi,tbi->tb", a, b) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


ARM_BONES = [BONE[p, c] for p, c in (("spine", "neck"), ("neck", "left_shoulder"),
                                     ("neck", "right_shoulder"), ("left_shoulder", "left_elbow"),
                                     ("left_elbow", "left_wrist"), ("right_shoulder", "right_elbow"),
                                     ("right_elbow", "right_wrist"))]


# ----------------------------------------------------------------------------
# The builders themselves
# ----------------------------------------------------------------------------

def test_beat_skeleton_file_has_the_real_layout():
    skel = beat_skeleton()
    text = ik_bvh_text(world_motion(4, 120), skel, fps=120)
    lines = text.splitlines()
    # BEAT headers: 431 lines before the first frame ("Frames:" on line index 429)
    assert lines[429].startswith("Frames:") and lines[430].startswith("Frame Time:")
    b = bvhmod.parse_bvh(text)
    assert b.names == skeleton_facts()["beat_joint_names"]
    assert b.parents.tolist() == skeleton_facts()["beat_joint_parents"]
    assert len(b.end_site_parents) == 13 and b.frames.shape == (4, 6 + 3 * 74)


def test_ik_reproduces_the_arm_directions_exactly():
    m = world_motion(30, 120, seed=3)
    skel = beat_skeleton()
    _, pos = ik_global_rotations(m, skel)
    idx = {n: i for i, n in enumerate(skel["names"])}
    for b in ARM_BONES:
        p, c = (JOINT_NAMES[k] for k in PAIRS[b])
        v = pos[:, idx[BEAT_MAP.joints[c]]] - pos[:, idx[BEAT_MAP.joints[p]]]
        want = m.reshape(30, N_BONES, 3)[:, b] @ TED_TO_YUP.T
        cos = np.einsum("ti,ti->t", v / np.linalg.norm(v, axis=1, keepdims=True), want)
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 0.05


FACE_BONES = [b for b, (p, c) in enumerate(PAIRS) if JOINT_NAMES[c] in FACE_JOINTS]


def ik_dirvec(dirvec, skel, mapping=None) -> np.ndarray:
    """The dirvecs the IK'd skeleton really has (its own FK); face bones from ``dirvec``.

    Equals ``dirvec`` on the arms and spine; on finger bases it shows what
    the BVH skeleton could represent (a rigid palm cannot follow every
    finger base of the world exactly).
    """
    mapping = mapping or BEAT_MAP.joints
    _, pos = ik_global_rotations(dirvec, skel, mapping)
    idx = {n: i for i, n in enumerate(skel["names"])}
    out = np.asarray(dirvec, float).reshape(len(dirvec), N_BONES, 3).copy()
    for b, (p, c) in enumerate(PAIRS):
        if b in FACE_BONES:
            continue
        v = pos[:, idx[mapping[JOINT_NAMES[c]]]] - pos[:, idx[mapping[JOINT_NAMES[p]]]]
        out[:, b] = _unit(v) @ TED_TO_YUP  # BVH -> TED (the matrix is its own inverse)
    return out.reshape(len(dirvec), -1)


def test_beat_map_is_the_asset_table_and_matches_trinity_naming():
    from cospeech.data.bvh.to_ted import TRINITY_MAP
    facts = skeleton_facts()
    assert BEAT_MAP.joints == {k: v for k, v in facts["beat_to_ted"].items() if v}
    assert BEAT_MAP.joints == TRINITY_MAP.joints  # same joint naming in both datasets
    assert set(BEAT_MAP.required) <= set(facts["beat_joint_names"])
    assert set(TRINITY_MAP.required) <= set(facts["trinity_joint_names"])
    # BEAT Shoulder is the clavicle: the TED shoulder is BEAT's Arm
    assert BEAT_MAP.joints["left_shoulder"] == "LeftArm" and BEAT_MAP.joints["left_elbow"] == "LeftForeArm"
