"""Capture domains: how a recording system corrupts true motion.

``mocap``: marker-suit capture, clean (tiny marker noise).
``quest``: headset tracking — body joints smoothed with tracking latency,
moderate noise, noisier finger tracking, occasional frozen frames.
``video``: monocular 3-D reconstruction — strong frame-wise jitter, worst on
fingers, occasional implausible limb extensions.

All functions take and return unit dirvecs (T, 126) at 15 Hz.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter

from ...skeleton import BONE, N_BONES, normalize_vectors
from .kinematics import LEFT_ARM, RIGHT_ARM

DOMAINS = ("mocap", "quest", "video")

_FINGER_BONES = np.array(LEFT_ARM[2:] + RIGHT_ARM[2:])
_LIMBS = np.array([LEFT_ARM[0], LEFT_ARM[1], RIGHT_ARM[0], RIGHT_ARM[1]])
_HEAD = np.array([BONE["neck", "nose"], BONE["nose", "right_eye"], BONE["nose", "left_eye"],
                  BONE["right_eye", "right_ear"], BONE["left_eye", "left_ear"]])


def _per_bone_sigma(body: float, fingers: float, head: float | None = None) -> np.ndarray:
    s = np.full(N_BONES, body)
    s[_FINGER_BONES] = fingers
    if head is not None:
        s[_HEAD] = head
    return np.repeat(s, 3)


def degrade(dirvec: np.ndarray, domain: str, rng: np.random.Generator) -> np.ndarray:
    """Apply ``domain``'s capture artefacts to clean dirvecs (T, 126)."""
    x = np.asarray(dirvec, dtype=np.float64).copy()
    T = len(x)
    if domain == "mocap":
        x += rng.normal(0, 1, x.shape) * _per_bone_sigma(0.0075, 0.013)
    elif domain == "quest":
        # tracking latency: one-pole smoothing (~70 ms), then tracking noise
        a = 0.35
        x = lfilter([1 - a], [1, -a], x, axis=0, zi=x[:1] * a)[0]
        x += rng.normal(0, 1, x.shape) * _per_bone_sigma(0.009, 0.021, 0.005)
        frozen = rng.random(T) < 0.01  # dropped tracking frames hold the last value
        for t in np.nonzero(frozen)[0]:
            if t > 0:
                x[t] = x[t - 1]
    elif domain == "video":
        x += rng.normal(0, 1, x.shape) * _per_bone_sigma(0.055, 0.14, 0.033)
        spikes = rng.random((T, 4)) < 0.02  # implausible limb extensions
        for t, j in np.argwhere(spikes):
            b = _LIMBS[j]
            x[t, 3 * b:3 * b + 3] += rng.normal(0, 0.5, 3)
    else:
        raise ValueError(f"unknown domain {domain!r}; expected one of {DOMAINS}")
    return normalize_vectors(x.astype(np.float64)).astype(np.float32)
