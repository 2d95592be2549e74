"""``cospeech data prepare quest SESSION_DIR... --out CORPUS``: Quest takes -> corpus.

Each argument is a session folder written by ``cospeech capture serve`` (or
a folder of them).  Every take is converted by
:func:`cospeech.capture.convert.convert_session` (15 Hz, TED frame, 16 kHz
audio); each valid stretch — no excluded interval, no tracking gap longer
than 0.4 s — at least ``min_seconds`` long becomes one clip with
``domain="quest"``.  Clip meta records the session, the time span, whether
body tracking was present and which joints were estimated (``estimated_joints``,
``estimated_fraction``) or synthesised from the head pose.

Speaker ids: ``--speaker`` if given, else the take's ``speaker`` code, else
``quest-<take id>``.  The run is resumable (takes already in the corpus are
skipped), a failing take is reported with its reason and skipped, and the
corpus is written atomically (all of this run's clips or none).
"""

from __future__ import annotations

import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from ... import FPS
from ...errors import UserError
from ...timebase import WINDOW

#: Shortest clip kept by default: one 34-frame window (2.27 s).
MIN_SECONDS = WINDOW / FPS


def _convert_one(path: str, min_frames: int):
    from ...capture.convert import convert_session, take_clips
    try:
        take = convert_session(path)
        clips = list(take_clips(take, min_frames))
        if not clips:
            return path, take.meta, None, (f"no valid stretch of at least {min_frames / FPS:.1f} s "
                                           f"(excluded intervals or tracking gaps cover the take)")
        return path, take.meta, clips, None
    except (UserError, OSError, ValueError) as e:
        return path, None, None, str(e)


def prepare_quest(session_dirs, out, *, split: str = "test", speaker: str | None = None,
                  min_seconds: float = MIN_SECONDS, jobs: int = 1, progress: bool = False) -> dict:
    """Convert Quest session folders into the corpus at ``out`` (created or appended).

    Returns ``{"added": [clip ids], "sessions": n converted, "skipped": [take
    ids already present], "failed": [(folder, reason)]}``.
    """
    from ...capture.folder import find_sessions, read_meta
    from ..corpus import INDEX, Corpus, CorpusWriter

    out = Path(out)
    if not split:
        raise UserError("--split must be a non-empty name")
    min_frames = max(int(round(min_seconds * FPS)), 1)
    done = set()
    if (out / INDEX).exists():
        done = {e.get("meta", {}).get("session") for e in Corpus(out).entries}
    todo, skipped, failed = [], [], []
    for p in find_sessions(session_dirs):
        try:
            sid = read_meta(p)["id"]
        except UserError as e:
            failed.append((str(p), str(e)))
            continue
        if sid in done:
            skipped.append(sid)
        else:
            todo.append(str(p))
    results = []
    bar = None
    if progress and todo:
        from tqdm import tqdm
        bar = tqdm(total=len(todo), unit="take", desc="quest", file=sys.stderr)
    if jobs > 1 and len(todo) > 1:
        with ProcessPoolExecutor(max_workers=min(jobs, len(todo))) as pool:
            for r in pool.map(_convert_one, todo, [min_frames] * len(todo)):
                results.append(r)
                bar and bar.update()
    else:
        for p in todo:
            results.append(_convert_one(p, min_frames))
            bar and bar.update()
    bar and bar.close()
    added = []
    good = [r for r in results if r[3] is None]
    failed += [(p, err) for p, _, _, err in results if err is not None]
    if good:
        with CorpusWriter(out, append=True, meta={"sources": {"quest": "cospeech capture sessions"}}) as w:
            for _, meta, clips, _ in good:
                spk = speaker or meta.get("speaker") or f"quest-{meta['id']}"
                for dirvec, audio, clip_meta in clips:
                    added.append(w.add(speaker=spk, domain="quest", split=split, dirvec=dirvec,
                                       audio=audio, meta=clip_meta))
    return {"added": added, "sessions": len(good), "skipped": skipped, "failed": failed}


def register(prepare_subparsers) -> None:
    """Add the ``quest`` parser to ``cospeech data prepare``'s subparsers."""
    p = prepare_subparsers.add_parser(
        "quest", help="Quest 3 capture sessions -> corpus (domain quest)",
        description="Convert capture sessions (folders written by `cospeech capture serve`, or "
                    "folders of them) into corpus clips: 15 Hz, 43-joint TED frame, 16 kHz audio.")
    p.add_argument("sessions", nargs="+", metavar="SESSION_DIR", help="session folder(s)")
    p.add_argument("--out", required=True, metavar="CORPUS", help="corpus directory (created or appended)")
    p.add_argument("--split", default="test", help="split name for the clips (default test)")
    p.add_argument("--speaker", default=None, help="speaker id for every clip (default: the take's code)")
    p.add_argument("--min-seconds", type=float, default=MIN_SECONDS,
                   help=f"shortest valid stretch kept as a clip (default {MIN_SECONDS:.2f} s)")
    p.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_prepare_quest)


def cmd_prepare_quest(args) -> int:
    res = prepare_quest(args.sessions, args.out, split=args.split, speaker=args.speaker,
                        min_seconds=args.min_seconds, jobs=max(args.jobs, 1), progress=not args.quiet)
    print(f"quest: {res['sessions']} take(s) converted into {len(res['added'])} clip(s) in {args.out}; "
          f"{len(res['skipped'])} already present; {len(res['failed'])} failed")
    for path, reason in res["failed"]:
        print(f"  failed: {path}: {reason}")
    return 1 if res["failed"] else 0
