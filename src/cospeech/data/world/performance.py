"""Speech-driven performance: audio energy -> gesture strokes -> joint angles.

Speech drives timing: candidate strokes are the syllable nuclei (peaks of
the 15 Hz energy envelope); a person's stroke rate decides how many become
gestures, the stroke apex lands on the peak, holds and retractions follow
the person's habits, and the arms go back to rest in pauses.  Between key
poses the arms move along minimum-jerk profiles, like human reaching.

Everything here is at the motion rate (15 Hz, times in frames).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from ... import FPS
from .kinematics import pose_dirvec
from .population import SpeakerStyle

# Anatomical ranges of the 12 per-arm controls (7 arm angles, 5 curls), radians.
LOWER = np.array([-0.6, -0.2, -0.9, 0.02, -1.4, -1.0, -0.4, -0.3, -0.3, -0.3, -0.3, -0.2])
UPPER = np.array([2.4, 1.8, 1.4, 2.5, 1.4, 1.0, 0.4, 1.6, 1.6, 1.6, 1.6, 1.2])


@dataclass
class Performance:
    """Joint-angle tracks of one clip, all (T, ·) at 15 Hz."""
    left: np.ndarray  # (T, 12) arm angles + curls
    right: np.ndarray
    head: np.ndarray  # (T, 3)
    torso: np.ndarray  # (T, 3)
    spread: tuple[float, float]
    strokes: np.ndarray  # (S,) apex frames (for analysis/tests)

    def dirvec(self) -> np.ndarray:
        T = len(self.left)
        return pose_dirvec(left_arm=self.left[:, :7], right_arm=self.right[:, :7],
                           left_curl=self.left[:, 7:], right_curl=self.right[:, 7:],
                           left_spread=np.full(T, self.spread[0]),
                           right_spread=np.full(T, self.spread[1]),
                           head=self.head, torso=self.torso)


def speech_activity(energy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T,) frame energy -> (normalised envelope (T,), speaking mask (T,) bool)."""
    e = np.asarray(energy, dtype=np.float64)
    ref = np.percentile(e, 95) if e.size and np.percentile(e, 95) > 0 else 1.0
    env = gaussian_filter1d(e / ref, 0.8)
    speaking = gaussian_filter1d((env > 0.12).astype(float), 2.0) > 0.3
    return env, speaking


def syllable_peaks(env: np.ndarray, min_height: float = 0.25) -> np.ndarray:
    """Frames where the energy envelope has a local maximum above ``min_height``."""
    if len(env) < 3:
        return np.zeros(0, dtype=np.int64)
    mid = env[1:-1]
    peak = (mid > env[:-2]) & (mid >= env[2:]) & (mid > min_height)
    return np.nonzero(peak)[0] + 1


def _min_jerk(s):
    return s ** 3 * (10 - 15 * s + 6 * s * s)


class _KeyTrack:
    """Key poses of one arm, interpolated with minimum-jerk segments."""

    def __init__(self, pose0: np.ndarray):
        self.t = [0.0]
        self.p = [pose0.copy()]

    def at(self, t: float) -> np.ndarray:
        if t >= self.t[-1]:
            return self.p[-1].copy()
        if t <= self.t[0]:
            return self.p[0].copy()
        i = int(np.searchsorted(self.t, t, side="right")) - 1
        s = (t - self.t[i]) / max(self.t[i + 1] - self.t[i], 1e-9)
        return self.p[i] + _min_jerk(s) * (self.p[i + 1] - self.p[i])

    def cut(self, t: float) -> None:
        """Drop key poses after ``t`` (a new movement starts), keeping continuity."""
        pose = self.at(t)
        while len(self.t) > 1 and self.t[-1] > t:
            self.t.pop()
            self.p.pop()
        if t > self.t[-1]:
            self.t.append(t)
            self.p.append(pose)

    def add(self, t: float, pose: np.ndarray) -> None:
        if t <= self.t[-1]:
            t = self.t[-1] + 1.0
        self.t.append(t)
        self.p.append(np.clip(pose, LOWER, UPPER))

    def render(self, T: int) -> np.ndarray:
        t = np.arange(T, dtype=np.float64)
        kt = np.asarray(self.t)
        kp = np.asarray(self.p)
        i = np.clip(np.searchsorted(kt, t, side="right") - 1, 0, len(kt) - 1)
        j = np.minimum(i + 1, len(kt) - 1)
        span = np.maximum(kt[j] - kt[i], 1e-9)
        s = np.clip((t - kt[i]) / span, 0, 1)
        s = np.where(j == i, 0.0, s)
        w = _min_jerk(s)[:, None]
        return kp[i] + w * (kp[j] - kp[i])


def _smooth_noise(rng, T, n, sigma_frames, scale):
    x = rng.normal(0, 1, (T + 60, n))
    x = gaussian_filter1d(x, sigma_frames, axis=0)[30:30 + T]
    x /= max(x.std(), 1e-9)
    return x * scale


def perform(style: SpeakerStyle, energy: np.ndarray, shapes: np.ndarray,
            rng: np.random.Generator) -> Performance:
    """Animate one clip of speech for one person.

    ``energy``: (T,) RMS energy per 15 Hz frame of the clip's audio;
    ``shapes``: the population's shape library (N, 12).
    """
    T = len(energy)
    env, speaking = speech_activity(energy)
    peaks = syllable_peaks(env)
    rest = np.concatenate([style.rest, np.full(5, style.rest_curl)])
    centre = np.concatenate([style.centre, np.full(5, style.curl)])
    arms = {"left": _KeyTrack(rest), "right": _KeyTrack(rest)}
    busy = {"left": -1e9, "right": -1e9}
    prep = style.stroke_time * FPS
    apexes = []
    for pk in peaks:
        if not speaking[pk]:
            continue
        p_stroke = style.stroke_rate * min(1.0, 1.3 * env[pk])
        free = [a for a in arms if busy[a] < pk - prep]
        if not free or rng.random() > p_stroke:
            continue
        if rng.random() < style.both_prob:
            who = ["left", "right"]
        else:
            who = ["right" if rng.random() < style.right_bias else "left"]
        who = [a for a in who if a in free]
        if not who:
            continue
        shape = shapes[rng.choice(style.repertoire, p=style.repertoire_p)]
        offset = shape + rng.normal(0, 0.07, 12)
        offset[1:3] *= style.width
        # louder (prosodically prominent) syllables get bigger gestures
        offset[:7] *= style.amplitude * (0.5 + 0.6 * min(env[pk], 1.5))
        offset[7:] *= style.curl_gain
        apex = pk + rng.normal(0, 0.6)
        hold = rng.exponential(style.hold_time * FPS) if rng.random() < style.hold_prob else 0.0
        retract = 1.3 * prep
        ahead = speaking[int(min(T - 1, apex + hold + retract + FPS)):int(min(T, apex + hold + retract + 1.5 * FPS)) + 1]
        back = centre if ahead.size and ahead.mean() > 0.5 else rest
        for a in who:
            arms[a].cut(apex - prep)
            target = centre + offset
            arms[a].add(apex, target)
            if hold > 0:
                arms[a].add(apex + hold, target + 0.15 * (centre - target))
            arms[a].add(apex + hold + retract, back + rng.normal(0, 0.03, 12))
            busy[a] = apex + hold
        apexes.append(apex)
    left = arms["left"].render(T)
    right = arms["right"].render(T)
    tremor = 0.012
    left += _smooth_noise(rng, T, 12, 3.0, tremor)
    right += _smooth_noise(rng, T, 12, 3.0, tremor)
    left = np.clip(left, LOWER, UPPER)
    right = np.clip(right, LOWER, UPPER)

    nod = np.zeros(T)
    if apexes:
        idx = np.clip(np.round(apexes).astype(int), 0, T - 1)
        np.add.at(nod, idx, 1.0)
    nod = gaussian_filter1d(nod, 1.5) * style.head_nod * 3.0
    head = np.stack([
        _smooth_noise(rng, T, 1, 8.0, style.head_sway)[:, 0],
        0.05 + nod + 0.3 * _smooth_noise(rng, T, 1, 6.0, style.head_sway)[:, 0],
        style.head_tilt + 0.5 * _smooth_noise(rng, T, 1, 10.0, style.head_sway)[:, 0],
    ], axis=1)
    torso = np.stack([
        _smooth_noise(rng, T, 1, 12.0, style.torso_sway)[:, 0] + 0.4 * (right[:, 0] - left[:, 0]) * style.torso_sway,
        style.lean + _smooth_noise(rng, T, 1, 15.0, style.torso_sway * 0.6)[:, 0],
        _smooth_noise(rng, T, 1, 15.0, style.torso_sway * 0.5)[:, 0],
    ], axis=1)
    spread = (style.spread, style.spread)
    return Performance(left=left, right=right, head=head, torso=torso, spread=spread,
                       strokes=np.asarray(apexes))
