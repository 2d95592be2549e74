"""``cospeech export``: write a motion file as BVH (opens in Blender).

    cospeech export motion.npz --out motion.bvh

The BVH is Y-up, root ``spine``, rest pose = the mean pose, at the motion's
own frame rate; see :mod:`cospeech.data.bvh` for the exact hierarchy.
"""

from __future__ import annotations

from .common import output_path

DESCRIPTION = ('Export a motion file (.npz, dirvecs) to BVH for Blender and other tools (Y-up, '
               "root 'spine', rest pose = the mean pose).")


def register(subparsers) -> None:
    p = subparsers.add_parser("export", help="export a motion file to BVH",
                              description=DESCRIPTION)
    p.add_argument("motion", metavar="MOTION.npz", help="motion file")
    p.add_argument("--out", required=True, help="output .bvh file")
    p.add_argument("--scale", type=float, default=100.0,
                   help="BVH units per skeleton unit (default 100)")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..data.bvh import write_bvh
    from ..io import load_motion

    out = output_path(args.out, ".bvh")
    m = load_motion(args.motion)
    write_bvh(out, m.dirvec, fps=m.fps, scale=args.scale)
    print(out)
    return 0
