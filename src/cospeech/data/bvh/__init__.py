"""BVH (Biovision hierarchy) export and import.

Writer — :func:`write_bvh` exports a dirvec motion (T, 126), TED frame, so
it opens in Blender and other DCC tools:

* frame conversion to a Y-up BVH frame, a proper rotation:
  ``(x, y, z)_BVH = (x, −y, −z)_TED`` (x = subject's left, y = up,
  z = forward);
* root = ``spine`` (joint 0) with 6 channels (position is always 0: the
  representation has no root translation); every other joint has 3;
* rest pose = the mean pose (:data:`~cospeech.skeleton.MEAN_DIR_VEC`,
  each bone renormalised); offsets = bone length × ``scale`` × rest
  direction;
* a dirvec frame gives every bone its own direction, so a joint with
  several children (neck, nose, wrists) cannot orient them all with one
  rotation: for each child bone of such a joint a zero-offset intermediate
  joint ``<parent>__<child>`` is inserted and carries that bone's rotation.
  The export is exact (positions round-trip to ~1e-6);
* each bone's global rotation is the minimal (swing) rotation from its rest
  direction to the frame's direction; channels store the local rotation
  (parent⁻¹ · global) as ``Zrotation Xrotation Yrotation`` in degrees, i.e.
  R = Rz·Rx·Ry applied to child offsets (intrinsic ZXY).

Reader — :func:`read_bvh` parses any BVH: channel order per joint as in
the header, 0–6 channels, position channels on any joint, End Sites.  It
parses linearly and never trusts header counts for loops: a ``Frames:``
count larger than the data present uses the lines present (with a
warning); blank lines and a stray short trailing line (e.g. ``.0``) are
ignored; anything else malformed raises :class:`UserError` naming the
line (fuzz-tested: tests/test_bvh_fuzz.py).  :func:`forward_kinematics`
gives joint positions (T, J, 3), vectorised over frames and (for the
local rotations, :func:`local_rotations`) over joints; it can compute just
some joints (and their ancestors) and return their global rotations too
(a 1-minute BEAT take, 7,200 frames × 75 joints: ~0.4 s on one core; the
source adapters run it only on the frames their 15 Hz grid uses).
:func:`bvh_to_dirvec` reads a file written by :func:`write_bvh` back into
dirvecs.

Modules: :mod:`.reader` (parsing), :mod:`.kinematics` (forward
kinematics), :mod:`.writer` (export), and :mod:`.to_ted` — the skeleton
conversion of another mocap skeleton (BEAT, Trinity) onto the 43-joint TED
skeleton (:func:`~.to_ted.bvh_to_ted`; not to be confused with
:mod:`cospeech.robot.retarget`, which maps TED motion onto NAO's joints).
"""

from __future__ import annotations

import numpy as np

from ...errors import UserError
from ...skeleton import JOINT_NAMES, positions_to_dirvec
from .kinematics import axis_rotation, forward_kinematics, local_rotations, local_transforms
from .reader import VALID_CHANNELS, BVHMotion, parse_bvh, read_bvh
from .writer import (EULER_ORDER, JOINT_CHANNELS, ROOT_CHANNELS, TED_TO_BVH, export_hierarchy, rest_directions,
                        swing_rotations, write_bvh)


def bvh_to_dirvec(path) -> np.ndarray:
    """Read a BVH written by :func:`write_bvh` back to unit dirvecs (T, 126), TED frame.

    Picks the 43 skeleton joints by name, undoes the axis conversion (scale
    drops out of the directions).  Other BVH skeletons need their own
    adapter (BEAT, Trinity).
    """
    bvh = read_bvh(path)
    missing = [n for n in JOINT_NAMES if n not in bvh.names]
    if missing:
        raise UserError(f"{path}: not a cospeech BVH export; missing joints "
                        f"{', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''}")
    if bvh.n_frames == 0:
        raise UserError(f"{path}: BVH has no frames")
    pos = forward_kinematics(bvh)[:, [bvh.index(n) for n in JOINT_NAMES]]
    return positions_to_dirvec(pos @ TED_TO_BVH.T)


__all__ = ["EULER_ORDER", "JOINT_CHANNELS", "ROOT_CHANNELS", "TED_TO_BVH", "VALID_CHANNELS", "BVHMotion",
           "axis_rotation", "bvh_to_dirvec", "export_hierarchy", "forward_kinematics", "local_rotations",
           "local_transforms", "parse_bvh", "read_bvh", "rest_directions", "swing_rotations", "write_bvh"]
