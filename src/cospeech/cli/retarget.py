"""``cospeech retarget``: human motion (dirvecs) -> NAO arm trajectory (JSON).

    cospeech retarget motion.npz --out traj.json

The trajectory holds L/R ShoulderPitch, ShoulderRoll, ElbowYaw, ElbowRoll in
radians, one keyframe per 15 Hz frame (format: :mod:`cospeech.io`),
Savitzky–Golay smoothed, clamped to the URDF joint limits and below 70 % of
the URDF joint speeds (:func:`cospeech.robot.retarget`).  Motions at another
frame rate are resampled to 15 Hz first.  Written atomically.
"""

from __future__ import annotations

import sys

from .common import output_path

DESCRIPTION = ("Retarget a motion file (.npz, TED-frame dirvecs) to NAO's 8 arm joints and write "
               "the trajectory as JSON (radians, 15 Hz; smoothed, inside joint and speed limits).")


def register(subparsers) -> None:
    p = subparsers.add_parser("retarget", help="retarget a motion file to a NAO arm trajectory (JSON)",
                              description=DESCRIPTION)
    p.add_argument("motion", metavar="MOTION.npz", help="motion file (dirvecs, TED frame)")
    p.add_argument("--out", required=True, metavar="TRAJ.json", help="output trajectory (.json)")
    p.add_argument("--no-smooth", dest="smooth", action="store_false",
                   help="skip the Savitzky-Golay (2, 5) smoothing")
    p.add_argument("--velocity-margin", type=float, default=None, metavar="FRACTION",
                   help="fraction of the URDF joint speeds commands may use (default 0.7)")
    p.add_argument("--frame", choices=("ted", "body"), default="ted",
                   help="torso frame: the nominal TED axes (default) or the clip's measured body axes")
    p.set_defaults(func=run)


def run(args) -> int:
    from .. import FPS
    from ..errors import UserError
    from ..io import load_motion, save_trajectory
    from ..robot import VELOCITY_MARGIN, retarget
    from ..timebase import resample_motion

    out = output_path(args.out, ".json")
    margin = VELOCITY_MARGIN if args.velocity_margin is None else args.velocity_margin
    if not (0 < margin <= 1):
        raise UserError(f"--velocity-margin must be in (0, 1], got {margin}")
    m = load_motion(args.motion)
    dirvec = m.dirvec if m.fps == FPS else resample_motion(m.dirvec, m.fps, FPS)
    traj = retarget(dirvec, fps=FPS, smooth=args.smooth, velocity_margin=margin, frame=args.frame)
    save_trajectory(out, traj)
    print(f"{out}: {len(traj.angles)} frames, {traj.times[-1]:.2f} s", file=sys.stderr)
    print(out)
    return 0
