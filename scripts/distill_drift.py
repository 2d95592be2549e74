"""Where a distilled student's arm amplitude sits against its teacher's DDPM-500 (issue #20): the
movement within each 2-s generation window, and the drift of the posture between windows.

    .venv/bin/python scripts/distill_drift.py --teacher T --data WORLD --out OUT.json LABEL=STUDENT [...]

The validation people of WORLD (split val, mocap; 12 s of speech each, 2 seeds, no smoothing), streamed
as generation does: the teacher under DDPM-500 and each student under its own distilled sampler (4
steps).  Per sequence, over the arm coordinates: ``total`` = the temporal s.d. of the whole sequence,
``within`` = the mean temporal s.d. inside each 30-frame hop, ``between`` = the s.d. of the hops' mean
poses, ``first_off`` = how far hop 0's mean pose lies from the sequence's; each the mean over
coordinates and sequences.  The test split is never read.
"""
import argparse
import json
import sys
from pathlib import Path

import numpy as np

from cospeech.benchmark.curves import ValidationBench
from cospeech.eval.conditions import enroll_styles, generate_for, load_net
from cospeech.eval.protocol import EvalConfig
from cospeech.skeleton import ARM_COLUMNS
from cospeech.timebase import HOP


def decompose(seqs) -> dict:
    rows = []
    for s in seqs:
        x = s[:, ARM_COLUMNS]
        hops = [x[HOP * i:HOP * (i + 1)] for i in range(len(x) // HOP)]
        means = np.array([h.mean(0) for h in hops])
        rows.append((x.std(0).mean(), np.mean([h.std(0).mean() for h in hops]), means.std(0).mean(),
                     np.abs(means[0] - x.mean(0)).mean()))
    return dict(zip(("total", "within", "between", "first_off"), map(float, np.mean(rows, axis=0))))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--teacher", required=True)
    p.add_argument("--data", required=True, type=Path)
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("students", nargs="+", help="LABEL=PATH of distilled checkpoints")
    a = p.parse_args()
    bench = ValidationBench.build(a.data, seconds=12.0)
    ts = bench.test_set
    rows = [{"label": "real", **decompose([m for q in ts.people for m in q.eval_motion])}]
    runs = [("teacher DDPM-500", a.teacher, "ddpm", None)] + [(*s.split("=", 1), "distilled", 4) for s in a.students]
    for label, path, sampler, steps in runs:
        net = load_net(path, ("personalized", "distilled"), label)
        d = net.info.config.diffusion
        styles = enroll_styles(net, ts)
        cfg = EvalConfig(seeds=tuple(range(a.seeds)), sampler=sampler, steps=steps, smooth=0.0)
        seqs = [s for seed in cfg.seeds for i, q in enumerate(ts.people)
                for s in generate_for(net, q.eval_audio, style=styles[i], g_a=d.g_a, g_s=d.g_s, cfg=cfg, seed=seed)[0]]
        rows.append({"label": label, "path": str(path), **decompose(seqs)})
        print(label, {k: round(v, 4) for k, v in rows[-1].items() if isinstance(v, float)}, flush=True)
    a.out.write_text(json.dumps({"split": "val", "seeds": a.seeds, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
