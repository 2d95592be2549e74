"""Per-person posture and amplitude of distilled students against their teacher's DDPM-500 (issue #20), on the
VALIDATION people (split val, mocap), with a teacher-against-teacher control on other seeds.

    .venv/bin/python scripts/distill_posture.py --teacher MODEL --data WORLD --out OUT.json [--seeds 3] STUDENT...

For each model: per person, the mean arm pose (the mean over every frame of its generated motion, arm
columns of the unit dirvecs) and the arm s.d.  Reported against the teacher's DDPM-500 at seeds 6..6+n-1:
``spread`` (mean distance of a person's mean pose from the people's mean), ``err_to_teacher`` (mean
distance of a person's mean pose from the teacher's), ``posture_slope`` (least-squares slope of the
centred means on the teacher's: 1 = the same between-person differences) and ``amp_corr`` (correlation
of the per-person arm s.d.).  The control row is the teacher's DDPM-500 again at the next n seeds: the
error a perfect student would show from sampling noise alone.
"""
import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from cospeech.benchmark.curves import ValidationBench
from cospeech.config import DEFAULT_ETA
from cospeech.eval.conditions import enroll_styles, generate_for, load_net
from cospeech.eval.protocol import EvalConfig
from cospeech.skeleton import ARM_COLUMNS


def person_stats(bench, path, sampler, steps, seeds):
    net = load_net(str(path), ("personalized", "distilled"), "model")
    styles = enroll_styles(net, bench.test_set)
    d = net.info.config.diffusion
    cfg = EvalConfig(seeds=tuple(seeds), sampler=sampler, steps=steps, eta=DEFAULT_ETA[sampler], smooth=0.0)
    means, amps = [], []
    for i, p in enumerate(bench.test_set.people):
        seqs = []
        for s in cfg.seeds:
            seqs += generate_for(net, p.eval_audio, style=styles[i], g_a=d.g_a, g_s=d.g_s, cfg=cfg, seed=s)[0]
        x = np.concatenate(seqs)[:, ARM_COLUMNS]
        means.append(x.mean(0))
        amps.append(x.std(0).mean())
    return np.array(means), np.array(amps)


def compare(m, a, tm, ta) -> dict:
    c, tc = m - m.mean(0), tm - tm.mean(0)
    return {"spread": float(np.linalg.norm(c, axis=1).mean()), "err_to_teacher": float(np.linalg.norm(m - tm, axis=1).mean()),
            "posture_slope": float((c * tc).sum() / (tc ** 2).sum()), "amp_corr": float(np.corrcoef(a, ta)[0, 1]),
            "amp": a.tolist()}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--teacher", required=True)
    p.add_argument("--data", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--steps", type=int, default=4)
    p.add_argument("students", nargs="+")
    a = p.parse_args()
    torch.set_num_threads(1)
    bench = ValidationBench.build(a.data, seconds=12.0)
    first = list(range(6, 6 + a.seeds))
    tm, ta = person_stats(bench, a.teacher, "ddpm", None, first)
    t = compare(tm, ta, tm, ta)
    rows = {"teacher ddpm-500": {"spread": t["spread"], "amp": t["amp"], "seeds": first}}
    cm, ca = person_stats(bench, a.teacher, "ddpm", None, range(6 + a.seeds, 6 + 2 * a.seeds))
    rows["control: teacher ddpm-500, next seeds"] = compare(cm, ca, tm, ta)
    print("control", rows["control: teacher ddpm-500, next seeds"]["err_to_teacher"], flush=True)
    for s in a.students:
        rows[s] = compare(*person_stats(bench, s, "distilled", a.steps, first), tm, ta)
        print(s, rows[s]["err_to_teacher"], flush=True)
    Path(a.out).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
