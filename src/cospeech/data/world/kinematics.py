"""Forward kinematics of joint angles on the 43-joint skeleton.

The synthetic world animates a person by joint angles (shoulder, elbow,
forearm, wrist, finger curls, head, torso) and turns them into the 42 bone
directions of the TED-Expressive skeleton.  Because every bone direction is
the rotation of an anatomical rest direction, the motion is valid by
construction (bone lengths fixed, elbows bend one way, fingers curl toward
the palm).

Axes (TED frame): L = subject's left = +x, U = up = −y, F = forward = −z.
All angles in radians; every function is vectorised over T frames.
"""

from __future__ import annotations

import numpy as np

from ...skeleton import BONE, DIM, MEAN_DIR_VEC, N_BONES

L = np.array([1.0, 0.0, 0.0])
U = np.array([0.0, -1.0, 0.0])
F = np.array([0.0, 0.0, -1.0])

#: Arm degrees of freedom, in column order of an arm-angle array (T, 7).
ARM_DOF = ("flex", "abduct", "rotate", "elbow", "pronate", "wrist_flex", "wrist_dev")
#: Finger curl columns (T, 5) and the order of finger chains in the skeleton.
FINGERS = ("index", "middle", "pinky", "ring", "thumb")
HEAD_DOF = ("yaw", "pitch", "roll")
TORSO_DOF = ("twist", "lean_forward", "lean_side")

_MEAN = MEAN_DIR_VEC.reshape(N_BONES, 3).astype(np.float64)
_MEAN = _MEAN / np.linalg.norm(_MEAN, axis=1, keepdims=True)

# bone indices
_SPINE = BONE["spine", "neck"]
_SHOULDERS = (BONE["neck", "left_shoulder"], BONE["neck", "right_shoulder"])
_HEAD = (BONE["neck", "nose"], BONE["nose", "right_eye"], BONE["nose", "left_eye"],
         BONE["right_eye", "right_ear"], BONE["left_eye", "left_ear"])


def _arm_bones(side: str) -> list[int]:
    """Bone indices of one arm: upper, fore, then 3 bones per finger in FINGERS order."""
    s = side
    out = [BONE[f"{s}_shoulder", f"{s}_elbow"], BONE[f"{s}_elbow", f"{s}_wrist"]]
    for f in FINGERS:
        out += [BONE[f"{s}_wrist", f"{s}_{f}1"], BONE[f"{s}_{f}1", f"{s}_{f}2"],
                BONE[f"{s}_{f}2", f"{s}_{f}3"]]
    return out


LEFT_ARM = _arm_bones("left")
RIGHT_ARM = _arm_bones("right")


def rotation(axis, angle) -> np.ndarray:
    """Rotation matrices (T, 3, 3) about ``axis`` ((3,) or (T, 3), unit) by ``angle`` (T,)."""
    angle = np.asarray(angle, dtype=np.float64)
    axis = np.broadcast_to(np.asarray(axis, dtype=np.float64), angle.shape + (3,))
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    c, s = np.cos(angle), np.sin(angle)
    C = 1 - c
    R = np.empty(angle.shape + (3, 3))
    R[..., 0, 0] = c + x * x * C
    R[..., 0, 1] = x * y * C - z * s
    R[..., 0, 2] = x * z * C + y * s
    R[..., 1, 0] = y * x * C + z * s
    R[..., 1, 1] = c + y * y * C
    R[..., 1, 2] = y * z * C - x * s
    R[..., 2, 0] = z * x * C - y * s
    R[..., 2, 1] = z * y * C + x * s
    R[..., 2, 2] = c + z * z * C
    return R


def _apply(R, v):
    """(T,3,3) @ (T,3) or (3,) -> (T,3)."""
    return np.einsum("tij,...tj->...ti", R, np.broadcast_to(v, R.shape[:-2] + (3,)))


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


# finger base directions in the hand frame: d distal, t thumb side, n palm normal
_FINGER_SPREAD = {"index": 0.25, "middle": 0.05, "pinky": -0.30, "ring": -0.13}


def left_arm_directions(arm: np.ndarray, curl: np.ndarray, spread: np.ndarray) -> np.ndarray:
    """Bone directions (T, 17, 3) of a LEFT arm in body coordinates.

    ``arm`` (T, 7) in ARM_DOF order: flex (forward raise), abduct (sideways
    raise), rotate (internal humeral rotation; brings a bent forearm across
    the body), elbow flexion (0 = straight), pronate (forearm twist),
    wrist flexion toward the palm, wrist deviation.  ``curl`` (T, 5) per
    finger in FINGERS order (0 = straight, ~1.5 = fist); ``spread`` (T,)
    scales the finger fan.  Rest (all zero): arm hanging, palm facing the
    body, thumb forward.
    """
    T = len(arm)
    a = np.asarray(arm, dtype=np.float64)
    R_upper = rotation(L, -a[:, 0]) @ rotation(F, a[:, 1]) @ rotation(-U, a[:, 2])
    R_fore = R_upper @ rotation(L, -a[:, 3])
    R_hand = R_fore @ rotation(-U, a[:, 4]) @ rotation(-F, a[:, 5]) @ rotation(-L, a[:, 6])
    out = np.empty((T, 17, 3))
    out[:, 0] = _apply(R_upper, -U)
    out[:, 1] = _apply(R_fore, -U)
    d, n, t = -U, -L, F  # hand frame at rest: distal, palm normal, thumb side
    k = 2
    for i, finger in enumerate(FINGERS):
        c = curl[:, i]
        if finger == "thumb":
            base = np.broadcast_to(_unit(0.55 * d + 0.75 * t + 0.35 * n), (T, 3))
        else:
            s = _FINGER_SPREAD[finger] * spread
            base = _unit(d[None] + s[:, None] * t[None] + 0.05 * n[None])
        axis = _unit(np.cross(base, n[None] if finger != "thumb" else -d[None] * 0.3 + n[None]))
        for seg, gain in enumerate((0.15, 1.0, 1.9)):
            local = np.einsum("tij,tj->ti", rotation(axis, c * gain), base)
            out[:, k] = np.einsum("tij,tj->ti", R_hand, local)
            k += 1
    return out


def _mirror(v):
    """Reflect body-left to body-right (x -> -x)."""
    m = v.copy()
    m[..., 0] = -m[..., 0]
    return m


def pose_dirvec(*, left_arm, right_arm, left_curl, right_curl, left_spread, right_spread,
                head, torso) -> np.ndarray:
    """Joint angles -> unit dirvecs (T, 126) in the TED frame.

    ``left_arm``/``right_arm`` (T, 7) and curls (T, 5) as in
    :func:`left_arm_directions` (the right arm uses the same anatomical
    convention, mirrored); ``head`` (T, 3) yaw/pitch/roll relative to the
    torso; ``torso`` (T, 3) twist/lean_forward/lean_side.
    """
    T = len(left_arm)
    vec = np.broadcast_to(_MEAN, (T, N_BONES, 3)).copy()
    R_torso = (rotation(U, torso[:, 0]) @ rotation(L, -torso[:, 1]) @ rotation(F, torso[:, 2]))
    # Rest pose of the torso and head comes from the TED mean (spine, shoulders, face).
    vec[:, _SPINE] = _apply(R_torso, _MEAN[_SPINE])
    for b in _SHOULDERS:
        vec[:, b] = _apply(R_torso, _MEAN[b])
    R_head = R_torso @ rotation(U, head[:, 0]) @ rotation(L, -head[:, 1]) @ rotation(F, head[:, 2])
    for b in _HEAD:
        vec[:, b] = _apply(R_head, _MEAN[b])
    left = left_arm_directions(left_arm, left_curl, left_spread)
    right = _mirror(left_arm_directions(right_arm, right_curl, right_spread))
    vec[:, LEFT_ARM] = np.einsum("tij,tbj->tbi", R_torso, left)
    vec[:, RIGHT_ARM] = np.einsum("tij,tbj->tbi", R_torso, right)
    vec = _unit(vec)
    return vec.reshape(T, DIM).astype(np.float32)
