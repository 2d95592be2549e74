"""Body model for Quest takes: face joints, an estimated torso, two-bone arm IK.

Everything works on per-frame arrays in the WebXR reference space (metres,
right-handed, +y up).  Head axes are the viewer pose's local axes expressed
in that space: ``right`` (+x), ``up`` (+y), ``back`` (+z; the viewer looks
along −z).  Torso axes are the subject's ``left``, world ``up`` and
``forward`` (horizontal).  Offsets are adult averages, chosen so that the
synthesised bones point like the TED-Expressive mean pose (neck→nose about
40° forward of vertical, eyes above and behind the nose, ears behind the
eyes, shoulders a little below and in front of the neck).
"""

from __future__ import annotations

import numpy as np

#: Face joints from the viewer origin (between the eyes), in head axes (right, up, back), m.
FACE_OFFSETS = {"nose": (0.0, -0.04, -0.035),
                "right_eye": (0.032, 0.0, 0.0), "left_eye": (-0.032, 0.0, 0.0),
                "right_ear": (0.075, -0.015, 0.085), "left_ear": (-0.075, -0.015, 0.085)}
#: Head pivot (upper neck) from the viewer origin, in head axes (right, up, back), m.
HEAD_PIVOT = (0.0, -0.07, 0.08)
#: Neck base (the TED "neck", between the shoulders) from the pivot, torso axes (left, up, forward).
NECK_FROM_PIVOT = (0.0, -0.14, -0.03)
#: Left shoulder joint from the neck base, torso axes (the right one mirrors the left).
SHOULDER_FROM_NECK = (0.17, -0.045, 0.02)
#: Mid-spine (the TED "spine") from the neck base, torso axes.
SPINE_FROM_NECK = (0.0, -0.30, -0.033)
#: Upper-arm and forearm lengths (m) before scaling to the reach seen in a take.
UPPER_ARM, FOREARM = 0.29, 0.265
#: Elbow pole (the way an elbow points when nothing else says) in torso axes, left arm.
ELBOW_POLE = (0.35, -1.0, -0.25)
#: Weight of the hand's orientation against the pole when placing an IK elbow.
HAND_HINT_WEIGHT = 0.7
#: Joints this model supplies when the take has no body tracking.
ESTIMATED = ("neck", "spine", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow")
#: Joints always synthesised from the head pose.
SYNTHESISED = tuple(FACE_OFFSETS)


def _unit(v: np.ndarray, eps: float = 1e-9) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, eps)


def combine(offset, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """``offset[0]·a + offset[1]·b + offset[2]·c`` for per-frame axes (K, 3)."""
    return offset[0] * a + offset[1] * b + offset[2] * c


def face_joints(p, right, up, back) -> dict[str, np.ndarray]:
    """Nose, eyes and ears (K, 3) from the viewer pose."""
    return {name: p + combine(o, right, up, back) for name, o in FACE_OFFSETS.items()}


def neck_from_head(p, right, up, back, left_t, up_t, fwd_t) -> np.ndarray:
    """Neck base (K, 3) hanging from the head pivot along the torso."""
    pivot = p + combine(HEAD_PIVOT, right, up, back)
    return pivot + combine(NECK_FROM_PIVOT, left_t, up_t, fwd_t)


def torso_from_neck(neck, left_t, up_t, fwd_t) -> dict[str, np.ndarray]:
    """Estimated spine and shoulder joints (K, 3) from the neck and torso axes."""
    lx, uy, fz = SHOULDER_FROM_NECK
    return {"spine": neck + combine(SPINE_FROM_NECK, left_t, up_t, fwd_t),
            "left_shoulder": neck + combine((lx, uy, fz), left_t, up_t, fwd_t),
            "right_shoulder": neck + combine((-lx, uy, fz), left_t, up_t, fwd_t)}


def arm_lengths(shoulder: np.ndarray, wrist: np.ndarray, ok: np.ndarray) -> tuple[float, float]:
    """Upper-arm and forearm lengths (m) for a take.

    The model lengths, scaled up when the 99th percentile of the
    shoulder–wrist distance seen (frames ``ok``) shows a longer arm.
    """
    reach = UPPER_ARM + FOREARM
    if ok.any():
        d = np.linalg.norm(wrist[ok] - shoulder[ok], axis=-1)
        reach = max(reach, float(np.percentile(d, 99)) * 1.02)
    scale = reach / (UPPER_ARM + FOREARM)
    return UPPER_ARM * scale, FOREARM * scale


def two_bone_ik(shoulder, wrist, upper: float, fore: float, *, forearm_hint=None, pole) -> np.ndarray:
    """Elbow positions (K, 3) for a shoulder–wrist chain of fixed bone lengths.

    The elbow lies on the circle of points ``upper`` from the shoulder and
    ``fore`` from the wrist (the wrist distance is clamped to the reachable
    range).  On that circle it is placed towards ``forearm_hint`` — unit
    vectors (K, 3) from the wrist back along the forearm, e.g. the hand's +z
    axis — blended with the ``pole`` directions (K, 3).
    """
    d = wrist - shoulder
    dist = np.linalg.norm(d, axis=-1, keepdims=True)
    u = d / np.maximum(dist, 1e-9)
    dist = np.clip(dist, abs(upper - fore) + 1e-4, (upper + fore) * (1 - 1e-4))
    along = (upper ** 2 - fore ** 2 + dist ** 2) / (2 * dist)
    radius = np.sqrt(np.maximum(upper ** 2 - along ** 2, 0.0))
    centre = shoulder + along * u
    target = _unit(pole)
    if forearm_hint is not None:
        guess = wrist + fore * _unit(forearm_hint) - centre
        target = HAND_HINT_WEIGHT * _unit(guess) + (1 - HAND_HINT_WEIGHT) * target
    perp = target - np.sum(target * u, axis=-1, keepdims=True) * u
    weak = np.linalg.norm(perp, axis=-1) < 1e-6
    if weak.any():  # hint along the arm: fall back to the pole alone
        alt = _unit(pole)[weak]
        perp[weak] = alt - np.sum(alt * u[weak], axis=-1, keepdims=True) * u[weak]
    return centre + radius * _unit(perp)


def elbow_pole(side: str, left_t, up_t, fwd_t) -> np.ndarray:
    """Default elbow pole directions (K, 3) of one arm."""
    x, y, z = ELBOW_POLE
    return combine((x if side == "left" else -x, y, z), left_t, up_t, fwd_t)
