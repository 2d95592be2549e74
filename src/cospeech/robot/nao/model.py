"""NAO arm model: joint limits, velocity limits, link offsets, forward kinematics.

All numbers come from ``cospeech/assets/nao_joints.json``, a copy of the
values in ``qibullet/robot_data/nao.urdf`` (qibullet 1.4.6, robot
``NaoH25V50``); ``tests/test_robot_urdf.py`` checks them against that URDF.

Units: radians, rad/s, metres.  Frame: NAO's ``torso`` link frame, x forward,
y left, z up.  Zero pose (all joints 0) = both arms straight forward,
horizontal.

Kinematic chain of one arm (URDF joint origins have rpy = 0)::

    torso --ShoulderPitch (axis y, origin (0, ±0.098, 0.100))--> Shoulder
          --ShoulderRoll  (axis z, origin 0)                 --> Bicep
          --ElbowYaw      (axis x, origin (0.105, ±0.015, 0)) --> Elbow
          --ElbowRoll     (axis z, origin 0)                 --> ForeArm
          --WristYaw      (axis x, origin (0.05595, 0, 0))   --> wrist
          --Hand          (origin (0.05775, 0, -0.0123))     --> gripper

(+ for the left arm, − for the right.)  So the wrist centre lies on the
forearm's x axis, but the elbow centre is offset 15 mm sideways from the
bicep's x axis ("ElbowOffsetY").
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cached_property
from importlib import resources

import numpy as np

from ...io import NAO_ARM_JOINTS


def _load() -> dict:
    return json.loads(resources.files("cospeech.assets").joinpath("nao_joints.json").read_text())


NAO_JOINTS: dict = _load()

#: Indices of the 8 arm joints, in :data:`cospeech.io.NAO_ARM_JOINTS` order.
L_PITCH, L_ROLL, L_YAW, L_ELBOW, R_PITCH, R_ROLL, R_YAW, R_ELBOW = range(8)
#: Joints whose angle is a free rotation angle on the circle (computed with
#: atan2 in (−π, π]); the others come from asin/acos-type expressions.
WRAPPED_JOINTS: tuple[int, ...] = (L_PITCH, L_YAW, R_PITCH, R_YAW)


@dataclass(frozen=True)
class NaoArmModel:
    """Limits and geometry of NAO's two 4-DoF arms.

    Attributes (arrays in :data:`~cospeech.io.NAO_ARM_JOINTS` order):
    ``lower``, ``upper`` (8,) joint limits in radians; ``velocity`` (8,)
    the URDF's no-load speed limits in rad/s; link offsets in metres.
    """

    joints: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    shoulder_offset_y: float
    shoulder_offset_z: float
    upper_arm_length: float
    elbow_offset_y: float
    lower_arm_length: float
    hand_offset_x: float
    hand_offset_z: tuple[float, float]  # (left, right), positive numbers; enter as −z

    @classmethod
    def from_json(cls, data: dict | None = None) -> "NaoArmModel":
        """Build the model from a ``nao_joints.json`` dict (default: the package copy)."""
        d = NAO_JOINTS if data is None else data
        j = d["joints"]
        off = d["arm_link_offsets_m"]
        return cls(
            joints=tuple(NAO_ARM_JOINTS),
            lower=np.array([j[n]["lower"] for n in NAO_ARM_JOINTS], dtype=np.float64),
            upper=np.array([j[n]["upper"] for n in NAO_ARM_JOINTS], dtype=np.float64),
            velocity=np.array([j[n]["velocity"] for n in NAO_ARM_JOINTS], dtype=np.float64),
            shoulder_offset_y=float(off["ShoulderOffsetY"]),
            shoulder_offset_z=float(off["ShoulderOffsetZ"]),
            upper_arm_length=float(off["UpperArmLength"]),
            elbow_offset_y=float(off["ElbowOffsetY"]),
            lower_arm_length=float(off["LowerArmLength"]),
            hand_offset_x=float(off["HandOffsetX"]),
            hand_offset_z=(float(off["HandOffsetZ_left"]), float(off["HandOffsetZ_right"])),
        )

    @cached_property
    def elbow_offset_angle(self) -> np.ndarray:
        """(2,) angle (rad) between the upper-arm axis and the shoulder→elbow-centre line, L and R.

        ``atan2(±ElbowOffsetY, UpperArmLength)`` = ±0.1419 rad (8.13°): seen
        from the shoulder, the elbow joint centre sits at ShoulderRoll + this
        angle.
        """
        return np.arctan2(np.array([1.0, -1.0]) * self.elbow_offset_y, self.upper_arm_length)

    @cached_property
    def stand(self) -> np.ndarray:
        """(8,) qibullet's NAO ``Stand`` posture (rad): arms down, elbows slightly bent."""
        p = NAO_JOINTS["postures_rad_qibullet"]["Stand"]
        return np.array([p[n] for n in NAO_ARM_JOINTS], dtype=np.float64)

    def forward_kinematics(self, angles) -> np.ndarray:
        """Arm joint positions for joint angles ``angles`` (..., 8) in radians.

        Returns (..., 2, 4, 3) metres in the torso frame: for [left, right]
        arm, the [shoulder, elbow, wrist, hand] centres (shoulder = the
        ShoulderPitch joint, elbow = ElbowYaw, wrist = WristYaw with
        WristYaw = 0, hand = the ``LHand``/``RHand`` joint origin).
        """
        a = np.asarray(angles, dtype=np.float64)
        sign = np.array([1.0, -1.0])
        q = a.reshape(*a.shape[:-1], 2, 4)
        p, r, y, e = (q[..., i] for i in range(4))
        rot = rot_y(p) @ rot_z(r)  # torso <- bicep
        rot_fore = rot @ rot_x(y) @ rot_z(e)  # torso <- forearm
        shoulder = np.stack(np.broadcast_arrays(
            np.zeros_like(p), sign * self.shoulder_offset_y, np.full_like(p, self.shoulder_offset_z)), -1)
        elbow_local = np.stack(np.broadcast_arrays(
            np.full_like(p, self.upper_arm_length), sign * self.elbow_offset_y, np.zeros_like(p)), -1)
        elbow = shoulder + (rot @ elbow_local[..., None])[..., 0]
        wrist = elbow + self.lower_arm_length * rot_fore[..., :, 0]
        hand_local = np.stack(np.broadcast_arrays(
            np.full_like(p, self.hand_offset_x), np.zeros_like(p),
            -np.array(self.hand_offset_z) + np.zeros_like(p)), -1)
        hand = wrist + (rot_fore @ hand_local[..., None])[..., 0]
        return np.stack([shoulder, elbow, wrist, hand], axis=-2)

    def arm_directions(self, angles) -> np.ndarray:
        """Unit upper-arm and forearm directions for ``angles`` (..., 8).

        Returns (..., 2, 2, 3): [left, right] × [upper arm, forearm], torso
        frame.  The upper arm is the bicep's long axis (= the ElbowYaw axis,
        R_b·x̂), the forearm the elbow→wrist line (= the WristYaw axis); these
        are what :mod:`cospeech.robot.retarget` matches to the human's
        shoulder→elbow and elbow→wrist directions.  (The line between the
        shoulder and elbow joint centres is :attr:`elbow_offset_angle` off the
        upper-arm axis.)
        """
        a = np.asarray(angles, dtype=np.float64)
        q = a.reshape(*a.shape[:-1], 2, 4)
        p, r, y, e = (q[..., i] for i in range(4))
        rot = rot_y(p) @ rot_z(r)
        fore = rot @ rot_x(y) @ rot_z(e)
        return np.stack([rot[..., :, 0], fore[..., :, 0]], axis=-2)


def rot_x(a) -> np.ndarray:
    """Rotation matrices (..., 3, 3) about x by ``a`` radians (right-hand rule)."""
    a = np.asarray(a, dtype=np.float64)
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([o, z, z, z, c, -s, z, s, c], -1).reshape(*a.shape, 3, 3)


def rot_y(a) -> np.ndarray:
    """Rotation matrices (..., 3, 3) about y by ``a`` radians (right-hand rule)."""
    a = np.asarray(a, dtype=np.float64)
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([c, z, s, z, o, z, -s, z, c], -1).reshape(*a.shape, 3, 3)


def rot_z(a) -> np.ndarray:
    """Rotation matrices (..., 3, 3) about z by ``a`` radians (right-hand rule)."""
    a = np.asarray(a, dtype=np.float64)
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([c, -s, z, s, c, z, z, z, o], -1).reshape(*a.shape, 3, 3)


#: The NAO model every function of :mod:`cospeech.robot` uses by default.
NAO = NaoArmModel.from_json()
