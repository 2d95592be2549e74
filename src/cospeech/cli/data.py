"""``cospeech data ...``: inspect (and, in later subcommands, prepare) corpora.

``cospeech data info CORPUS [--json] [--jerk-clips N]`` prints clip and
speaker counts and durations per split and domain, and the mean jerk
(paper Eq. 1, dirvec units per frame³) per domain, estimated on at most N
clips per domain (evenly spaced through the index, at most
:data:`JERK_MAX_FRAMES` frames each) so it stays fast on large corpora.
"""

from __future__ import annotations

import json

import numpy as np

#: Longest stretch of a clip read for the jerk estimate (10 min at 15 Hz).
JERK_MAX_FRAMES = 9000


def register(subparsers) -> None:
    p = subparsers.add_parser("data", help="inspect and prepare corpora",
                              description="Inspect and prepare corpora.")
    sub = p.add_subparsers(dest="data_command", metavar="ACTION", parser_class=type(p))
    sub.required = True
    info = sub.add_parser("info", help="speakers, clips, hours and jerk of a corpus",
                          description="Print clip and speaker counts and durations per split "
                                      "and domain, and the mean jerk per domain (on a bounded "
                                      "sample of clips).")
    info.add_argument("corpus", metavar="CORPUS", help="corpus directory")
    info.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    info.add_argument("--jerk-clips", type=int, default=50, metavar="N",
                      help="clips per domain used for the mean jerk (default 50; 0 = skip)")
    info.set_defaults(func=cmd_info)


def domain_jerk(corpus, max_clips: int = 50) -> dict:
    """``{domain: {"jerk": mean jerk, "clips": n used}}`` over a bounded sample of clips."""
    from ..eval.metrics import jerk
    from ..data.corpus import Clip

    out = {}
    for domain in sorted({e["domain"] for e in corpus.entries}):
        entries = [e for e in corpus.select(domain=domain) if e["n_frames"] >= 4]
        if max_clips <= 0 or not entries:
            continue
        pick = np.unique(np.linspace(0, len(entries) - 1, min(max_clips, len(entries))).round().astype(int))
        vals = [jerk(Clip(corpus, entries[i]).motion(0, JERK_MAX_FRAMES)) for i in pick]
        out[domain] = {"jerk": float(np.mean(vals)), "clips": len(vals)}
    return out


def cmd_info(args) -> int:
    from ..data.corpus import Corpus

    corpus = Corpus(args.corpus)
    s = corpus.summary()
    s["jerk"] = domain_jerk(corpus, args.jerk_clips)
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    print(f"corpus {s['path']} ({s['format']} v{s['version']})")
    print(f"  {s['clips']} clips, {s['speakers']} speakers, {s['hours']:.2f} h "
          f"({s['hours'] * 60:.1f} min)")
    print(f"  domains: {', '.join(s['domains']) or '-'}; splits: {', '.join(s['splits']) or '-'}")
    if s["groups"]:
        print(f"\n  {'split':<12}{'domain':<8}{'speakers':>9}{'clips':>8}{'minutes':>10}")
        for g in s["groups"]:
            print(f"  {g['split']:<12}{g['domain']:<8}{g['speakers']:>9}{g['clips']:>8}"
                  f"{g['hours'] * 60:>10.1f}")
        for key in ("splits", "domains"):
            print(f"\n  {'per ' + key[:-1]:<20}{'speakers':>9}{'clips':>8}{'minutes':>10}")
            for name, g in s[key].items():
                print(f"  {name:<20}{g['speakers']:>9}{g['clips']:>8}{g['hours'] * 60:>10.1f}")
    if s["jerk"]:
        print(f"\n  {'mean jerk':<20}{'value':>12}{'clips':>8}")
        for name, j in s["jerk"].items():
            print(f"  {name:<20}{j['jerk']:>12.5f}{j['clips']:>8}")
    return 0
