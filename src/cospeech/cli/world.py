"""``cospeech world make``: synthesise the embedded co-speech world."""

from __future__ import annotations

import json


def register(sub) -> None:
    p = sub.add_parser("world", help="synthetic co-speech world (the embedded default corpus)")
    wsub = p.add_subparsers(dest="world_command", metavar="ACTION")
    wsub.required = True
    m = wsub.add_parser("make", help="synthesise a multi-speaker corpus with known identities")
    m.add_argument("--out", required=True, help="new corpus directory")
    m.add_argument("--preset", default="tiny", help="tiny | demo | small | paper (default tiny)")
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--workers", type=int, default=None, help="worker processes (default: all cores)")
    m.add_argument("--quiet", action="store_true", help="no progress bar")
    m.set_defaults(func=_make)


def _make(args) -> int:
    from ..data.world import make_world

    summary = make_world(args.out, preset=args.preset, seed=args.seed, workers=args.workers,
                         progress=not args.quiet)
    print(json.dumps({"corpus": args.out, **{k: round(v, 2) if isinstance(v, float) else v
                                             for k, v in summary.items()}}))
    return 0
