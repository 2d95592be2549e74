"""Known motion and comparisons shared by the Quest capture tests."""

from __future__ import annotations

import numpy as np

from cospeech import skeleton
from cospeech.data.world.kinematics import pose_dirvec

#: Bones compared for the "arm directions" checks: upper arms and forearms.
ARM_BONES = [skeleton.BONE["left_shoulder", "left_elbow"], skeleton.BONE["left_elbow", "left_wrist"],
             skeleton.BONE["right_shoulder", "right_elbow"], skeleton.BONE["right_elbow", "right_wrist"]]
#: Wrist->finger and finger bones (both hands).
FINGER_BONES = [b for (p, c), b in skeleton.BONE.items() if any(f in c for f in ("index", "middle", "ring", "pinky", "thumb"))]


def known_motion(T: int = 300, seed: int = 0, torso: bool = False) -> np.ndarray:
    """Gesture-like unit dirvecs (T, 126) at 15 Hz from the world's kinematics."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) / 15.0

    def sig(n, amp, band=(0.3, 0.9)):
        fr, ph = rng.uniform(*band, n), rng.uniform(0, 2 * np.pi, n)
        return np.asarray(amp) * np.sin(2 * np.pi * fr[None] * t[:, None] + ph[None])

    amp = [0.5, 0.2, 0.3, 0.4, 0.4, 0.2, 0.1]
    la = np.array([0.5, 0.25, 0.3, 1.3, 0.3, 0.1, 0.0]) + sig(7, amp)
    ra = np.array([0.4, 0.2, 0.2, 1.2, 0.2, 0.1, 0.0]) + sig(7, amp)
    tor = sig(3, [0.05, 0.05, 0.03], (0.05, 0.15)) if torso else np.zeros((T, 3))
    return pose_dirvec(left_arm=la, right_arm=ra, left_curl=0.6 + sig(5, 0.4), right_curl=0.6 + sig(5, 0.4),
                       left_spread=1 + sig(1, 0.2)[:, 0], right_spread=1 + sig(1, 0.2)[:, 0],
                       head=sig(3, [0.3, 0.15, 0.1]), torso=tor)


def bone_errors(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angles (T, 42) in degrees between two dirvec tracks."""
    va, vb = a.reshape(len(a), -1, 3), b.reshape(len(b), -1, 3)
    return np.degrees(np.arccos(np.clip(np.sum(va * vb, -1), -1.0, 1.0)))


def truth_at(P: np.ndarray, times: np.ndarray, fps: float = 15.0) -> np.ndarray:
    """Dirvecs of positions P (K, 43, 3) at ``fps`` interpolated at ``times`` (s)."""
    s = np.clip(np.asarray(times) * fps, 0, len(P) - 1)
    i0 = np.floor(s).astype(int)
    i1 = np.minimum(i0 + 1, len(P) - 1)
    w = (s - i0)[:, None, None]
    return skeleton.positions_to_dirvec((1 - w) * P[i0] + w * P[i1])


def speechy_audio(seconds: float, sr: int = 48000, seed: int = 0) -> np.ndarray:
    """A voiced, syllable-modulated test signal (float32, peak 0.3)."""
    t = np.arange(int(seconds * sr)) / sr
    f0 = 130 + 20 * np.sin(2 * np.pi * 0.5 * t)
    phase = 2 * np.pi * np.cumsum(f0) / sr
    x = sum(np.sin(k * phase) / k for k in range(1, 12))
    env = 0.5 + 0.5 * np.sin(2 * np.pi * 4 * t + np.random.default_rng(seed).uniform(0, 6))
    x = x * env
    return (0.3 * x / np.max(np.abs(x))).astype(np.float32)
