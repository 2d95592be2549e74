"""``cospeech demo``: the project's main job, end to end on the synthetic world.

World (its unseen people) -> the shipped models -> enrollment of every
unseen speaker -> own-voice and TTS generation, video grid and NAO robot
video -> the paper's evaluation and report.  ``--seed N`` draws other people
from the same population.  ``--retrain`` first trains every model from
scratch with the shipped recipe (prior, CE encoder, joint refinement, FGD
autoencoder, SRA judges, g_s on the validation people; cached by content);
``--quick`` trains small models with small settings (CI).  See
:mod:`cospeech.pipeline.demo`.
"""

from __future__ import annotations

import json


def register(sub) -> None:
    p = sub.add_parser("demo", help="run the end-to-end demo on the synthetic world")
    p.add_argument("--out", default="demo_out", help="output directory (default demo_out)")
    how = p.add_mutually_exclusive_group()
    how.add_argument("--retrain", action="store_true",
                     help="train every model from scratch with the shipped recipe first (hours on a CPU)")
    how.add_argument("--quick", action="store_true",
                     help="train small models with small settings, for CI (a few minutes); every stage runs")
    p.add_argument("--seed", type=int, default=0,
                   help="world seed: other people of the same population (the shipped models must work for any)")
    p.add_argument("--ablations", action="store_true",
                   help="with --retrain or --quick: also train the encoder-selection and ablation runs and add "
                        "those tables to the report")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..pipeline.demo import run_demo
    from ..pipeline.settings import FULL, QUICK, RETRAIN

    settings = QUICK if args.quick else RETRAIN if args.retrain else FULL
    metrics = run_demo(args.out, settings, seed=args.seed, quiet=args.quiet, ablations=args.ablations)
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
