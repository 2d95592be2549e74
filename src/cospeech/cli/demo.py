"""``cospeech demo``: the project's main job, end to end on the synthetic world.

World -> prior, CE encoder, joint refinement, FGD autoencoder, SRA judges
(cached by content, so a second run is fast) -> enrollment of every unseen
speaker -> own-voice and TTS generation, video grid and NAO robot video ->
the paper's evaluation and report.  ``--quick`` runs every stage with
smaller settings (CI).  See :mod:`cospeech.pipeline.demo`.
"""

from __future__ import annotations

import json


def register(sub) -> None:
    p = sub.add_parser("demo", help="run the end-to-end demo on the synthetic world")
    p.add_argument("--out", default="demo_out", help="output directory (default demo_out)")
    p.add_argument("--quick", action="store_true",
                   help="small settings for CI (a few minutes); every stage still runs")
    p.add_argument("--seed", type=int, default=0, help="world seed (the method must work for any)")
    p.add_argument("--ablations", action="store_true",
                   help="also train the encoder-selection and ablation runs and add those tables to the report")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..pipeline.demo import run_demo
    from ..pipeline.settings import FULL, QUICK

    metrics = run_demo(args.out, QUICK if args.quick else FULL, seed=args.seed, quiet=args.quiet,
                       ablations=args.ablations)
    main = metrics.get("main", {})

    def mean(d, *keys):
        for k in keys:
            d = d.get(k, {}) if isinstance(d, dict) else {}
        return round(float(sum(d) / len(d)), 3) if isinstance(d, list) and d else None

    summary = {"out": args.out, "seconds": metrics["demo"]["seconds"], "videos": metrics["demo"]["videos"]}
    for dom in ("mocap", "quest"):
        if dom in main:
            m = main[dom]
            summary[dom] = {"chance": round(m["chance"], 3), "ceiling": mean(m, "ceiling", "sra"),
                            "prior": mean(m, "prior", "sra"), "wrong": mean(m, "wrong", "sra"),
                            "owner": mean(m, "wrong", "owner"), "ours": mean(m, "ours", "sra"),
                            "fgd_prior": mean(m, "prior", "fgd"), "fgd_ours": mean(m, "ours", "fgd")}
    print(json.dumps(summary, indent=2))
    return 0
