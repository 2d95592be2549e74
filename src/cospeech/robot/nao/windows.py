"""Streamed trajectory windows for the NAOqi player: the window type, splitting and safety checks.

Holds :class:`TrajectoryWindow`, :func:`split_trajectory`, :func:`check_window`
(limits, strictly increasing times, URDF speeds) and :func:`resync_window`
(re-timing a late window to the speech clock) and :func:`blend_in` (starting
window 0 from wherever the arms are), with the window constants
(:data:`WINDOW_S`, :data:`WINDOW_FRAMES`, :data:`RESYNC_SPEED_FRACTION`, :data:`BLEND_S`,
:data:`SEND_LEAD_S`, :data:`LIMIT_TOL`).  Angles in radians in :data:`cospeech.io.NAO_ARM_JOINTS`
order, times in seconds on the 15 Hz grid.  Re-exported by
:mod:`cospeech.robot.nao`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ... import FPS
from ...errors import UserError
from ...io import NAO_ARM_JOINTS, Trajectory
from .model import NAO_JOINTS

#: The paper's window: 34 frames at 15 Hz = 2.267 s (the latency budget of one window).
WINDOW_S: float = 34 / FPS
#: Frames per streamed window of a precomputed trajectory (the generator's 30-frame hop, 2 s).
WINDOW_FRAMES: int = 30
#: Fraction of the URDF speeds a late window's catch-up move may use (:func:`resync_window`).
RESYNC_SPEED_FRACTION: float = 0.7
#: Shortest blend (s) from the arms' pose into window 0 after a get-ready move made ahead (:func:`blend_in`).
BLEND_S: float = 0.4
#: Seconds added to "now" when re-timing a late window (the command's trip to the robot).
SEND_LEAD_S: float = 0.02
#: Limit tolerance (rad) for float noise (trajectory JSON keeps 6 decimals).
LIMIT_TOL: float = 1e-6

_LOWER = np.array([NAO_JOINTS["joints"][n]["lower"] for n in NAO_ARM_JOINTS])
_UPPER = np.array([NAO_JOINTS["joints"][n]["upper"] for n in NAO_ARM_JOINTS])
_VELOCITY = np.array([NAO_JOINTS["joints"][n]["velocity"] for n in NAO_ARM_JOINTS])


@dataclass
class TrajectoryWindow:
    """One streamed piece of an utterance's arm trajectory.

    ``times`` (n,) seconds from the start of the utterance (15 Hz grid);
    ``angles`` (n, 8) radians, :data:`~cospeech.io.NAO_ARM_JOINTS` order.
    ``timing``: optional production times in seconds reported by whoever
    made the window, e.g. ``{"generate_s": 0.41, "retarget_s": 0.0004}``.
    """

    times: np.ndarray
    angles: np.ndarray
    timing: dict = field(default_factory=dict)

    def __post_init__(self):
        self.times = np.asarray(self.times, dtype=np.float64).reshape(-1)
        self.angles = np.asarray(self.angles, dtype=np.float64)
        if self.angles.ndim != 2 or self.angles.shape[1] != len(NAO_ARM_JOINTS):
            raise UserError(f"window angles must be (n, {len(NAO_ARM_JOINTS)}), got {self.angles.shape}")
        if len(self.times) != len(self.angles) or len(self.times) == 0:
            raise UserError(f"window has {len(self.times)} times for {len(self.angles)} keyframes")

    @classmethod
    def from_trajectory(cls, traj: Trajectory, timing: dict | None = None) -> "TrajectoryWindow":
        if tuple(traj.joints) != tuple(NAO_ARM_JOINTS):
            raise UserError(f"trajectory joints must be {', '.join(NAO_ARM_JOINTS)}; got {', '.join(traj.joints)}")
        return cls(traj.times, traj.angles, dict(timing or {}))

    @property
    def duration(self) -> float:
        """Seconds of motion this window adds: its keyframe count / 15 Hz."""
        return len(self.times) / FPS


def split_trajectory(traj: Trajectory, frames: int = WINDOW_FRAMES) -> list[TrajectoryWindow]:
    """Cut a precomputed trajectory into consecutive windows of ``frames`` keyframes (last one shorter)."""
    if frames < 1:
        raise UserError(f"frames per window must be >= 1, got {frames}")
    w = TrajectoryWindow.from_trajectory(traj)
    return [TrajectoryWindow(w.times[i:i + frames], w.angles[i:i + frames]) for i in range(0, len(w.times), frames)]


def check_window(window: TrajectoryWindow, prev_angles=None, prev_time: float | None = None) -> None:
    """Refuse (:class:`UserError`) a window the robot must not receive.

    Finite values; inside the URDF limits (±:data:`LIMIT_TOL`); times strictly
    increasing and after ``prev_time``; joint speeds between consecutive
    keyframes (and from ``prev_angles`` at ``prev_time``) within the URDF
    velocity limits.  The player never clips or alters a command.
    """
    t, a = window.times, window.angles
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(a))):
        raise UserError("window contains NaN or infinite values")
    bad = (a < _LOWER - LIMIT_TOL) | (a > _UPPER + LIMIT_TOL)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise UserError(f"{NAO_ARM_JOINTS[j]} = {a[i, j]:.4f} rad at t = {t[i]:.3f} s is outside "
                        f"[{_LOWER[j]:.4f}, {_UPPER[j]:.4f}]")
    if prev_time is not None:
        t = np.concatenate([[prev_time], t])
        a = np.vstack([np.asarray(prev_angles, dtype=np.float64).reshape(1, -1), a])
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.flatnonzero(dt <= 0)[0])
        raise UserError(f"keyframe times must increase strictly (t = {t[i]:.4f} then {t[i + 1]:.4f} s)")
    if len(t) > 1:
        speed = np.abs(np.diff(a, axis=0)) / dt[:, None]
        over = speed > _VELOCITY * (1 + 1e-6)
        if over.any():
            i, j = np.argwhere(over)[0]
            raise UserError(f"{NAO_ARM_JOINTS[j]} would move at {speed[i, j]:.2f} rad/s at t = {t[i + 1]:.3f} s "
                            f"(URDF limit {_VELOCITY[j]:.2f} rad/s)")


def resync_window(times: np.ndarray, angles: np.ndarray, pose, speech_now: float):
    """Re-time a late window to the speech clock: ``(relative times, angles, keyframes dropped)``.

    The arms hold ``pose`` (rad) and the speech is at ``speech_now`` (s,
    utterance time) already past the window's start.  Keyframes whose time
    has passed are dropped, and so are the next ones until the first kept
    keyframe can be reached from ``pose`` at :data:`RESYNC_SPEED_FRACTION` of
    the URDF speeds; the kept ones play at their utterance times, i.e.
    relative times ``t − speech_now``.  ``(None, None, n)`` if no keyframe
    of the window can be kept in time (the arms hold, the next window retries).
    """
    times = np.asarray(times, dtype=np.float64)
    angles = np.asarray(angles, dtype=np.float64)
    vmax = RESYNC_SPEED_FRACTION * _VELOCITY
    for i in range(len(times)):
        rel = times[i] - speech_now
        if rel > 0 and rel >= float(np.max(np.abs(angles[i] - pose) / vmax)):
            return times[i:] - speech_now, angles[i:], i
    return None, None, len(times)


def blend_in(times: np.ndarray, angles: np.ndarray, pose, *, min_s: float = BLEND_S):
    """Window 0 started from the arms' current ``pose`` (rad): ``(blended angles (n, 8), blend seconds)``.

    Used when the arms were sent to a ready pose ahead of time (while the
    speech was synthesised), so that window 0 and the speech can start at
    once instead of after a blocking move to window 0's first keyframe.  The
    offset to the pose fades out over D seconds, the motion itself is kept::

        a'(t) = a(t) + (1 − w(τ)) (pose − a(times[0])),   w = smoothstep(τ / D),  τ = t − times[0]

    so a'(times[0]) = pose, a' = a from τ = D on, and a' = a exactly when
    the pose is window 0's first keyframe.  Where that shifted motion would
    leave a joint's limits, the convex blend pose + w (a(t) − pose) is used
    instead (it stays inside them).  D is the shortest multiple of 1/15 s ≥
    ``min_s`` that keeps every joint within :data:`RESYNC_SPEED_FRACTION` of
    its URDF speed, or under the window's own speed where that is higher.
    ``(None, None)`` if no D inside the window does (the caller then makes
    the blocking get-ready move).
    """
    times = np.asarray(times, dtype=np.float64)
    angles = np.asarray(angles, dtype=np.float64)
    pose = np.asarray(pose, dtype=np.float64).reshape(1, -1)
    if len(times) < 2:
        return None, None
    tau = times - times[0]
    dt = np.diff(times)[:, None]
    vmax = np.maximum(RESYNC_SPEED_FRACTION * _VELOCITY, np.abs(np.diff(angles, axis=0)) / dt)
    for convex in (False, True):
        for k in range(max(1, int(np.ceil(min_s * FPS - 1e-9))), len(times)):
            u = np.clip(tau / (k / FPS), 0.0, 1.0)
            w = (u * u * (3.0 - 2.0 * u))[:, None]
            out = pose + w * (angles - pose) if convex else angles + (1.0 - w) * (pose - angles[:1])
            if not convex and np.any((out < _LOWER - LIMIT_TOL) | (out > _UPPER + LIMIT_TOL)):
                break  # a longer fade leaves the limits too: take the convex blend
            if np.all(np.abs(np.diff(out, axis=0)) / dt <= vmax * (1 + 1e-9)):
                return out, k / FPS
    return None, None
