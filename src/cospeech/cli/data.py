"""``cospeech data ...``: inspect and prepare corpora.

``cospeech data prepare SOURCE ...`` converts a real dataset into a corpus;
one nested subcommand per adapter in
:data:`cospeech.data.sources.PREPARE_SOURCES` (each module's
``register(prepare_subparsers)`` adds its own).  ``cospeech data
migrate-tedx SRC DST`` rewrites an original (pyarrow-serialised)
TED-Expressive lmdb as a pickled one, once, in a side environment.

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

    from ..data.sources import PREPARE_SOURCES, load_source

    prep = sub.add_parser("prepare", help="convert a real dataset (BEAT, Trinity, TED-Expressive, ...) "
                                          "into a corpus",
                          description="Convert a dataset into a corpus: parallel, resumable (items "
                                      "already in the corpus are skipped), failures reported and "
                                      "skipped, committed atomically.  Exit code 1 if any item failed.")
    psub = prep.add_subparsers(dest="source", metavar="SOURCE", parser_class=type(p))
    psub.required = True
    for name in PREPARE_SOURCES:
        load_source(name).register(psub)
    mig = sub.add_parser("migrate-tedx", help="rewrite a pyarrow-serialised TED-Expressive lmdb as pickles",
                         description="One-time migration of the original TED-Expressive lmdb "
                                     "(values written with pyarrow.serialize, which pyarrow >= 12 "
                                     "cannot read) to a pickled lmdb that `data prepare tedx` reads. "
                                     "Runs the migration script under a Python that has "
                                     "pyarrow==11.0.0, numpy<2 and lmdb: --python, or a side venv "
                                     "that --venv creates (needs PyPI access, Python <= 3.11).")
    mig.add_argument("src", metavar="SRC", help="original lmdb directory")
    mig.add_argument("dst", metavar="DST", help="new lmdb directory (must not exist)")
    g = mig.add_mutually_exclusive_group(required=True)
    g.add_argument("--python", metavar="PY", help="interpreter that has pyarrow 11, numpy<2, lmdb")
    g.add_argument("--venv", metavar="DIR", help="create (or reuse) a side venv here and use it")
    mig.set_defaults(func=cmd_migrate_tedx)


def cmd_migrate_tedx(args) -> int:
    from ..data.sources.tedx import migrate_tedx

    n = migrate_tedx(args.src, args.dst, python=args.python, venv=args.venv)
    print(f"migrated {n} entries: {args.src} -> {args.dst}")
    return 0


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
