"""``cospeech render``: stick-figure video (MP4/GIF) of one or more motion files.

    cospeech render real.npz ours.npz wrong.npz prior.npz --out fig1.mp4 \\
        --labels real,ours,wrong,prior --audio speech.wav

Motions at another frame rate are resampled to 15 Hz.  Without
``--audio``, the first motion file carrying ``audio`` and ``sr`` arrays
provides the sound.  GIFs have no sound.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from .. import FPS
from ..errors import UserError
from .common import output_path

DESCRIPTION = ('Render motion files (.npz, dirvecs) as a stick-figure MP4 or GIF: front and side '
               'view per motion, several motions side by side with labels.')


def register(subparsers) -> None:
    p = subparsers.add_parser("render", help="render motion files to a stick-figure MP4 or GIF",
                              description=DESCRIPTION)
    p.add_argument("motions", nargs="+", metavar="MOTION.npz|TRAJ.json",
                   help="motion file(s); several form a grid.  A robot trajectory (.json) draws "
                        "the NAO arms, next to a human motion .npz if one is also given")
    p.add_argument("--out", required=True, help="output video, .mp4 or .gif")
    p.add_argument("--labels", default=None,
                   help="comma-separated labels, one per motion (e.g. real,ours,wrong,prior)")
    p.add_argument("--audio", default=None, metavar="WAV", help="sound track for the MP4")
    p.add_argument("--title", default=None, help="title above the grid")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def parse_labels(text: str | None, n: int) -> list[str] | None:
    """``"a,b,c"`` -> ``["a", "b", "c"]``; the count must equal ``n``."""
    if text is None:
        return None
    labels = [s.strip() for s in text.split(",")]
    if len(labels) != n:
        raise UserError(f"--labels has {len(labels)} label(s) but {n} motion file(s) were given")
    return labels


def read_wav(path: str) -> tuple[np.ndarray, int]:
    """Samples (N,) or (N, channels) float32 and the sample rate of an audio file."""
    import soundfile

    p = Path(path)
    if not p.is_file():
        raise UserError(f"no such audio file: {p}")
    try:
        audio, sr = soundfile.read(p, dtype="float32", always_2d=False)
    except Exception as e:  # libsndfile format errors
        raise UserError(f"{p}: not a readable audio file ({e})") from None
    if audio.size == 0:
        raise UserError(f"{p}: audio file has no samples")
    return audio, int(sr)


def load_motions(paths: list[str]) -> tuple[list[np.ndarray], tuple[np.ndarray, int] | None]:
    """Load motion files as 15 Hz dirvecs; also the first embedded (audio, sr), if any."""
    from ..io import load_motion
    from ..timebase import resample_motion

    motions, audio = [], None
    for path in paths:
        m = load_motion(path)
        d = m.dirvec if m.fps == FPS else resample_motion(m.dirvec, m.fps, FPS)
        motions.append(d)
        if audio is None and "audio" in m.extra and "sr" in m.extra:
            a, sr = np.asarray(m.extra["audio"]), np.asarray(m.extra["sr"])
            if sr.size != 1 or a.ndim not in (1, 2):
                raise UserError(f"{path}: 'audio' must be (N,) samples and 'sr' a scalar")
            audio = (a.astype(np.float32), int(sr.reshape(())))
    return motions, audio


def run_trajectory(args, out: Path) -> int:
    """``cospeech render TRAJ.json [HUMAN.npz] --out nao.mp4``: the robot, beside the human."""
    from ..io import load_trajectory
    from ..robot.render_robot import render_trajectory

    trajs = [m for m in args.motions if m.lower().endswith(".json")]
    humans = [m for m in args.motions if not m.lower().endswith(".json")]
    if len(trajs) != 1 or len(humans) > 1:
        raise UserError("a robot render takes one TRAJ.json and at most one human MOTION.npz")
    human, embedded = load_motions(humans) if humans else ([None], None)
    sound = read_wav(args.audio) if args.audio is not None else embedded
    audio, sr = sound if sound is not None else (None, 16000)
    render_trajectory(load_trajectory(trajs[0]), out, human=human[0], audio=audio, sr=sr,
                      title=args.title, progress=not args.quiet)
    print(out)
    return 0


def run(args) -> int:
    from ..render import render_video

    out = output_path(args.out, ".mp4", ".gif")
    if any(m.lower().endswith(".json") for m in args.motions):
        return run_trajectory(args, out)
    labels = parse_labels(args.labels, len(args.motions))
    motions, embedded = load_motions(args.motions)
    sound = read_wav(args.audio) if args.audio is not None else embedded
    if args.audio is not None and out.suffix.lower() == ".gif":
        print("cospeech render: note: a GIF has no sound; --audio is ignored", file=sys.stderr)
    audio, sr = sound if sound is not None else (None, 16000)
    render_video(motions, out, labels=labels, fps=FPS, audio=audio, sr=sr, title=args.title,
                 progress=not args.quiet)
    print(out)
    return 0
