"""NAO embodiment: retargeting human arm motion to NAO's 8 arm joints.

:func:`retarget` turns unit TED-frame dirvecs (T, 126, 15 Hz) into a
:class:`cospeech.io.Trajectory` (radians, joint order
:data:`cospeech.io.NAO_ARM_JOINTS`) that is smooth, inside the joint limits
and below the joints' speed limits; :func:`arm_angles` is the unfiltered
closed form.  :data:`NAO` holds the URDF limits and link offsets and does
forward kinematics.  This package never imports :mod:`cospeech.training`.
"""

from .nao.model import NAO, NAO_JOINTS, WRAPPED_JOINTS, NaoArmModel, rot_x, rot_y, rot_z
from .retarget import (
    ARM_BONES,
    SG_MODE,
    SG_ORDER,
    SG_WINDOW,
    SINGULAR_ELBOW_SIN,
    SINGULAR_SHOULDER_SIN,
    TED_TO_NAO,
    VELOCITY_MARGIN,
    angles_from_directions,
    arm_angles,
    arm_directions,
    clamp_angles,
    rate_limit,
    retarget,
    smooth_angles,
    torso_rotation,
)

__all__ = [
    "NAO", "NAO_JOINTS", "WRAPPED_JOINTS", "NaoArmModel", "rot_x", "rot_y", "rot_z",
    "ARM_BONES", "SG_MODE", "SG_ORDER", "SG_WINDOW", "SINGULAR_ELBOW_SIN", "SINGULAR_SHOULDER_SIN", "TED_TO_NAO", "VELOCITY_MARGIN",
    "angles_from_directions", "arm_angles", "arm_directions", "clamp_angles", "rate_limit",
    "retarget", "smooth_angles", "torso_rotation",
]
