"""Command validation for the virtual NAO: joint tables and the argument checks.

Holds the joint/chain/posture tables the virtual robot knows (:data:`JOINTS`,
:data:`CHAINS`, :data:`POSTURES`, :data:`INITIAL_POSE`), the
:class:`CommandRejected` error, the qi-argument helpers and
:class:`_Checks`, the validation mixin of
:class:`~cospeech.robot.virtual.VirtualNao` (joint names, numbers,
keyframe lists, stiffness, limits and speeds).  Angles in radians, times in
seconds, speeds in rad/s.  Re-exported by :mod:`cospeech.robot.virtual`.
"""

from __future__ import annotations

import math

import numpy as np

from ...io import NAO_ARM_JOINTS
from ..nao.player import REST_POSE
from ..nao.windows import LIMIT_TOL
from ..nao.model import NAO_JOINTS

#: Every joint the virtual robot knows: name -> (lower rad, upper rad, velocity rad/s), from the URDF.
JOINTS: dict[str, tuple[float, float, float]] = {
    n: (float(j["lower"]), float(j["upper"]), float(j["velocity"])) for n, j in NAO_JOINTS["joints"].items()}
_ARM = ("ShoulderPitch", "ShoulderRoll", "ElbowYaw", "ElbowRoll", "WristYaw", "Hand")
#: NAOqi chain names accepted wherever joint names are.
CHAINS: dict[str, tuple[str, ...]] = {
    "Head": ("HeadYaw", "HeadPitch"),
    "LArm": tuple("L" + j for j in _ARM),
    "RArm": tuple("R" + j for j in _ARM),
    "Body": tuple(JOINTS),
}
#: Arm angles of the postures ALRobotPosture knows (rad), from qibullet's NAO postures.
POSTURES: dict[str, dict[str, float]] = {k: dict(v) for k, v in NAO_JOINTS["postures_rad_qibullet"].items()
                                         if k != "source"}
#: Pose when the virtual robot starts: arms at the rest pose, every other joint 0.
INITIAL_POSE: dict[str, float] = {n: 0.0 for n in JOINTS} | dict(zip(NAO_ARM_JOINTS, REST_POSE.tolist()))


class CommandRejected(ValueError):
    """A command the virtual NAO refuses (unknown joint, out of limits, too fast, ...)."""


def _jsonable(x):
    """qi arguments -> strict JSON (non-finite floats become strings)."""
    if isinstance(x, bool) or x is None or isinstance(x, str):
        return x
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else str(float(x))
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, np.ndarray)):
        return [_jsonable(v) for v in x]
    return repr(x)


def _is_number(x) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool)


class _Checks:
    """Validation helpers of :class:`~cospeech.robot.virtual.VirtualNao` (uses ``self._stiffness``)."""

    @staticmethod
    def joint_names(names, what: str) -> list[str]:
        if isinstance(names, str):
            names = [names]
        if not isinstance(names, (list, tuple)) or not names:
            raise CommandRejected(f"{what}: names must be a joint/chain name or a non-empty list of them")
        out = []
        for n in names:
            if not isinstance(n, str):
                raise CommandRejected(f"{what}: joint names must be strings, got {n!r}")
            if n in CHAINS:
                out += CHAINS[n]
            elif n in JOINTS:
                out.append(n)
            else:
                raise CommandRejected(f"{what}: unknown joint {n!r} (known: {', '.join(JOINTS)}; "
                                      f"chains {', '.join(CHAINS)})")
        dup = sorted({n for n in out if out.count(n) > 1})
        if dup:
            raise CommandRejected(f"{what}: joint(s) given twice: {', '.join(dup)}")
        return out

    @staticmethod
    def numbers(values, n: int, what: str) -> list[float]:
        """A number or a list of ``n`` numbers -> ``n`` floats (finite)."""
        vals = [values] * n if _is_number(values) else values
        if not isinstance(vals, (list, tuple)) or len(vals) != n or not all(_is_number(v) for v in vals):
            raise CommandRejected(f"{what}: expected a number or {n} numbers, got {_jsonable(values)!r}")
        vals = [float(v) for v in vals]
        if not all(math.isfinite(v) for v in vals):
            raise CommandRejected(f"{what}: NaN or infinite value in {_jsonable(vals)}")
        return vals

    @staticmethod
    def keyframe_lists(values, n: int, what: str, shared_ok: bool) -> list[list]:
        """angleLists/timeLists -> one list of numbers per joint (not yet checked for finiteness)."""
        if _is_number(values):
            lists = [[values]] * n if shared_ok or n == 1 else None
        elif isinstance(values, (list, tuple)) and values and all(_is_number(v) for v in values):
            if n == 1:
                lists = [list(values)]
            elif len(values) == n and not shared_ok:
                lists = [[v] for v in values]
            else:
                lists = [list(values)] * n if shared_ok else None
        elif isinstance(values, (list, tuple)) and len(values) == n:
            lists = []
            for v in values:
                if _is_number(v):
                    lists.append([v])
                elif isinstance(v, (list, tuple)) and v and all(_is_number(x) for x in v):
                    lists.append(list(v))
                else:
                    lists = None
                    break
        else:
            lists = None
        if lists is None:
            raise CommandRejected(f"{what}: expected one number or list of numbers per joint ({n} joints)")
        return lists

    def check_stiff(self, joints, what: str) -> None:
        limp = [j for j in joints if self._stiffness[j] <= 0.0]
        if limp:
            raise CommandRejected(f"{what}: stiffness is 0 on {', '.join(limp)}; call setStiffnesses "
                                  "(or wakeUp) before moving")

    def check_keyframes(self, joint: str, times: np.ndarray, angles: np.ndarray, start: float, what: str) -> None:
        lo, hi, vmax = JOINTS[joint]
        if not np.all(np.isfinite(times)):
            raise CommandRejected(f"{what}: {joint} has a NaN or infinite time")
        if not np.all(np.isfinite(angles)):
            raise CommandRejected(f"{what}: {joint} has a NaN or infinite angle")
        if times[0] <= 0:
            raise CommandRejected(f"{what}: {joint} first time {times[0]:g} s must be > 0")
        dt = np.diff(times)
        if np.any(dt <= 0):
            i = int(np.flatnonzero(dt <= 0)[0])
            raise CommandRejected(f"{what}: {joint} times must increase strictly "
                                  f"({times[i]:g} then {times[i + 1]:g} s)")
        bad = np.flatnonzero((angles < lo - LIMIT_TOL) | (angles > hi + LIMIT_TOL))
        if len(bad):
            i = int(bad[0])
            raise CommandRejected(f"{what}: {joint} angle {angles[i]:.6f} rad at {times[i]:g} s is outside "
                                  f"its limits [{lo:.6f}, {hi:.6f}]")
        speed = np.abs(np.diff(np.concatenate([[start], angles]))) / np.diff(np.concatenate([[0.0], times]))
        fast = np.flatnonzero(speed > vmax * (1 + 1e-6))
        if len(fast):
            i = int(fast[0])
            raise CommandRejected(f"{what}: {joint} would move at {speed[i]:.3f} rad/s before {times[i]:g} s "
                                  f"(limit {vmax:.3f} rad/s)")
