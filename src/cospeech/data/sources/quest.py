"""``cospeech data prepare quest SESSION_DIR... --out CORPUS``: Quest 3 takes -> corpus.

Each argument is a session folder written by ``cospeech capture serve`` (format:
:mod:`cospeech.capture.session`) or a folder of them.  Every take is converted
by :func:`cospeech.capture.convert.convert_session`: resampled to 15 Hz by
timestamp, mapped from WebXR (right-handed, y up, −z forward, metres) to the
43-joint TED frame, short tracking gaps filled, long ones flagged, excluded
intervals honoured, audio resampled to 16 kHz on the take clock.  Each valid
stretch at least ``--min-seconds`` long becomes one clip (``domain="quest"``).

Clip meta: ``session`` (take id), ``start_s``/``end_s`` (take time),
``body_tracking``, ``estimated_joints`` / ``estimated_fraction`` (shoulders,
elbows, neck and spine estimated from the head pose and two-bone IK when body
tracking was absent), ``synthesised_joints`` (nose, eyes, ears from the head
pose), ``filled_gaps``, ``long_gaps_in_take``, ``excluded``.

Speaker ids: ``--speaker`` if given, else the take's participant code, else
``quest-<take id>``.  Mirrored takes (left/right swapped or a reflected
space) are detected and reported as failures.  Runs through
:func:`cospeech.data.sources.pipeline.run_prepare` (resume key: the take id).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from functools import partial

from ... import FPS
from ...errors import UserError
from ...timebase import WINDOW
from .common import add_common_args, finish
from .pipeline import PrepareReport, Unit, run_prepare

#: Shortest clip kept by default: one 34-frame window (2.27 s).
MIN_SECONDS = WINDOW / FPS


@dataclass(frozen=True)
class QuestOptions:
    split: str = "test"
    speaker: str | None = None
    min_seconds: float = MIN_SECONDS


def discover(session_dirs) -> list[Unit]:
    """One :class:`Unit` per take (key = take id, payload = its folder)."""
    from ...capture.folder import find_sessions, read_meta

    units, seen = [], set()
    for p in find_sessions(session_dirs):
        try:
            key = read_meta(p)["id"]
        except UserError:
            key = f"unreadable:{p}"  # converting it reports why
        if key not in seen:
            seen.add(key)
            units.append(Unit(key, (str(p),)))
    return units


def convert_quest(unit: Unit, opts: QuestOptions) -> list[dict]:
    """Clips (CorpusWriter.add kwargs) of one take; UserError if it yields none."""
    from ...capture.convert import convert_session, take_clips

    take = convert_session(unit.payload[0])
    min_frames = max(int(round(opts.min_seconds * FPS)), 1)
    speaker = opts.speaker or take.meta.get("speaker") or f"quest-{take.session_id}"
    clips = [{"speaker": speaker, "domain": "quest", "split": opts.split, "dirvec": dv, "audio": au,
              "meta": meta} for dv, au, meta in take_clips(take, min_frames)]
    if not clips:
        raise UserError(f"no valid stretch of at least {min_frames / FPS:.1f} s (excluded intervals "
                        f"or tracking gaps cover the take)")
    return clips


def prepare_quest(session_dirs, out, *, split: str = "test", speaker: str | None = None,
                  min_seconds: float = MIN_SECONDS, workers: int | None = None,
                  progress: bool = True) -> PrepareReport:
    """Convert Quest session folders into the corpus ``out`` (see the module doc)."""
    if not split:
        raise UserError("split must be a non-empty name")
    if not min_seconds > 0:
        raise UserError("min_seconds must be positive")
    opts = QuestOptions(split=split, speaker=speaker or None, min_seconds=float(min_seconds))
    meta = {"split": split, "speaker": speaker, "min_seconds": float(min_seconds)}
    return run_prepare("quest", discover(session_dirs), partial(convert_quest, opts=opts), out,
                       workers=workers, progress=progress, source_meta=meta)


def register(prepare_subparsers) -> None:
    """Add ``cospeech data prepare quest``."""
    p = prepare_subparsers.add_parser(
        "quest", help="Quest 3 capture sessions (cospeech capture serve)",
        description=__doc__.split("\n\n", 1)[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("sessions", nargs="+", metavar="SESSION_DIR", help="session folder(s), or folders of them")
    p.add_argument("--speaker", default=None, help="speaker id of every clip (default: the take's code)")
    p.add_argument("--min-seconds", type=float, default=MIN_SECONDS,
                   help=f"shortest valid stretch kept as a clip (default {MIN_SECONDS:.2f} s)")
    add_common_args(p, split="test", mirrored=False)
    p.set_defaults(func=_cmd)


def _cmd(args) -> int:
    report = prepare_quest(args.sessions, args.out, split=args.split, speaker=args.speaker,
                           min_seconds=args.min_seconds, workers=args.workers,
                           progress=not args.no_progress)
    return finish(report, args)
