"""Personalized models side by side on the validation people of several worlds, at one (g_a, g_s).

    .venv/bin/python scripts/compare_refinements.py OUT.json MODEL [MODEL ...] --worlds W [W ...]
        [--seeds 5] [--point 3,3 | --point own]

MODEL: personalized runs or checkpoints (e.g. two refinements of the same prior).  Each generates for
the ``val`` mocap people of every world (held out of every training split; the test split is never
read) with the package's default sampler and smoothing at ``--seeds`` noise seeds, and is measured
with the SHIPPED instruments, as ``scripts/compare_retrain.py`` does (``--point own``: each model at its
own g_a, g_s and low-pass guidance, from its config): arm amplitude, speed, jitter and
speech-motion r as ratios to the people's real motion, FGD, human and robot SRA (mean and s.d. over
the seeds, per world).
"""
import argparse
import json
import sys
from pathlib import Path

import numpy as np

from compare_retrain import METRICS, measure
from cospeech.config import DEFAULT_SMOOTH
from cospeech.benchmark.curves import ValidationBench
from cospeech.eval.conditions import Space
from cospeech.eval.protocol import EvalModels
from cospeech.eval.scorers import Judge


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", type=Path)
    p.add_argument("models", nargs="+")
    p.add_argument("--worlds", nargs="+", required=True, type=Path)
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--point", default="3,3", help="g_a,g_s (default 3,3), or 'own': each model's")
    a = p.parse_args()
    try:
        g_a, g_s = (None, None) if a.point == "own" else (float(v) for v in a.point.split(","))
    except ValueError:
        print(f"error: --point: expected g_a,g_s or own, got {a.point!r}", file=sys.stderr)
        return 2
    for path in (*a.models, *a.worlds):
        if not Path(path).exists():
            print(f"error: no such run or world: {path}", file=sys.stderr)
            return 2
    say = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731
    shipped = EvalModels.shipped()
    res: dict = {m: {} for m in a.models}
    for w in a.worlds:
        bench = ValidationBench.build(w, fgd=shipped.fgd, judge=shipped.judge)
        human = Space(bench.judge, bench.test_set, stride=8)
        robot = Space(Judge(shipped.robot_judge, space="robot"), bench.test_set, stride=8)
        for m in a.models:
            # the trials' records (refine_*, guidance_lowpass, prior_cooldown) were measured at the fixed σ, which
            # compares models without each person's matched smoothing; their commands reproduce them
            rows = measure(m, bench, robot, human, a.seeds, say, point=None if g_a is None else (g_a, g_s),
                           smooth=DEFAULT_SMOOTH)
            res[m][w.name] = {k: [float(np.mean([r[k] for r in rows])), float(np.std([r[k] for r in rows], ddof=1))]
                              for k in METRICS}
    out = {"split": "val", "domain": "mocap", "seeds": a.seeds, "g_a": g_a, "g_s": g_s,
           "instruments": "shipped fgd, judge, judge_robot; default sampler and smoothing",
           "worlds": [str(w) for w in a.worlds], "metrics": res}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(out, indent=1))
    for m in a.models:
        for w in a.worlds:
            say(f"{m} {w.name}: " + ", ".join(f"{k} {res[m][w.name][k][0]:.3f}" for k in METRICS))
    return 0


if __name__ == "__main__":
    sys.exit(main())
