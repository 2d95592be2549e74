"""Does `cospeech demo --retrain` reproduce the shipped models?  Validation people only (issue #18).

    .venv/bin/python scripts/compare_retrain.py RETRAIN_OUT OUT.json [--world W] [--seeds 5]

RETRAIN_OUT: the ``--out`` folder of ``cospeech demo --retrain`` (its runs ``model``, ``prior``,
``fgd``, ``judge``, ``judge_robot`` and its ``world``).  Both sets of models, the shipped ones and the
retrained ones, generate for the ``val`` mocap people of that world (held out of every training
split; the test split is never read) at their own g_a and g_s, with the package's default sampler and
smoothing, at ``--seeds`` noise seeds.  Every number is measured with the SHIPPED instruments (FGD
autoencoder, human and robot judges), so only the generators differ; the judges' own real-motion
ceilings on these people are reported for both sets as well.

A metric is "reproduced" when the two means differ by at most the seed spread, taken as twice the
larger of the two per-seed standard deviations.  The JSON holds every per-seed value, and the
training time of each retrained run from its ``scalars.jsonl`` (logged every 10 steps): the wall
time, and the time at the median step rate (the run without its pauses, e.g. a stopped process).
"""
import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from cospeech import checkpoint as ckpt
from cospeech import pretrained
from cospeech.benchmark.curves import ValidationBench, _motion_stats
from cospeech.config import MATCH_SMOOTH
from cospeech.eval.conditions import Space, enroll_jitters, enroll_styles, fgd_of, generate_for, load_net
from cospeech.eval.protocol import EvalConfig, EvalModels, windows_of
from cospeech.eval.scorers import Judge

#: the compared metrics: ratios to the people's real motion, FGD, SRA in human and robot space
METRICS = ("arm_amplitude_x", "speed_x", "jitter_x", "coupling_r_x", "fgd", "sra", "robot_sra")


def measure(model: str, bench: ValidationBench, robot: Space, human: Space, seeds: int, say,
            point: tuple[float, float] | None = None, smooth: float | str = MATCH_SMOOTH) -> list[dict]:
    """Per-seed metrics of ``model`` at its own (g_a, g_s), or at ``point``; ``smooth``: the windows' smoothing
    (``"match"``, the package default: each person's enrolled jitter; a number: that fixed σ)."""
    net = load_net(model, ("personalized",), model)
    styles, jitters = enroll_styles(net, bench.test_set), enroll_jitters(bench.test_set)
    d = net.info.config.diffusion
    if point is not None:
        d = replace(d, g_a=float(point[0]), g_s=float(point[1]))
    rows = []
    for seed in range(seeds):
        cfg = EvalConfig(seeds=(seed,), max_eval_seconds=12, smooth=smooth)
        per_person = [generate_for(net, p.eval_audio, style=styles[i], g_a=d.g_a, g_s=d.g_s, cfg=cfg, seed=seed,
                                   jitter=float(jitters[i]))[0] for i, p in enumerate(bench.test_set.people)]
        seqs = [s for x in per_person for s in x]
        st = _motion_stats(seqs, bench.audios)
        row = {f"{k}_x": st[k] / bench.real[k] for k in ("arm_amplitude", "speed", "jitter", "coupling_r")}
        row["fgd"] = fgd_of(bench.fgd, bench.real_latents, [windows_of([s]) for s in seqs])
        row["sra"] = human.score(human.embed_sequences(per_person))["sra"]
        row["robot_sra"] = robot.score(robot.embed_sequences(per_person))["sra"]
        row.update(g_a=d.g_a, g_s=d.g_s, guidance_lowpass=d.guidance_lowpass, seed=seed, smooth=cfg.smooth)
        rows.append(row)
        say(f"{Path(model).parent.name} seed {seed}: " + ", ".join(f"{k} {row[k]:.3f}" for k in METRICS))
    return rows


def compare(shipped: list[dict], retrained: list[dict], seeds: int) -> dict:
    """Per metric: mean and s.d. over seeds of both, the spread (2 x the larger s.d.), reproduced or not."""
    table = {}
    for k in METRICS:
        s, r = (np.array([row[k] for row in rows]) for rows in (shipped, retrained))
        spread = 2 * max(s.std(ddof=1), r.std(ddof=1)) if seeds > 1 else float("nan")
        table[k] = {"shipped": [float(s.mean()), float(s.std(ddof=1))], "retrained": [float(r.mean()),
                    float(r.std(ddof=1))], "spread": float(spread),
                    "reproduced": bool(abs(r.mean() - s.mean()) <= spread)}
    return table


def training_time(run: Path) -> dict | None:
    """Steps and seconds of one run from its scalars (None without them): wall, and median-rate."""
    f = run / "scalars.jsonl"
    if not f.is_file():
        return None
    rows = [json.loads(line) for line in f.read_text().splitlines() if line.strip()]
    steps, times = np.array([r["step"] for r in rows]), np.array([r["time"] for r in rows])
    per_step = np.diff(times) / np.maximum(np.diff(steps), 1)
    rate = float(np.median(per_step)) if len(per_step) else float("nan")
    return {"steps": int(steps[-1]), "wall_s": float(times[-1]), "median_s_per_step": rate,
            "median_rate_s": rate * int(steps[-1])}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("retrain", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--world", type=Path, default=None, help="default: RETRAIN/world")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--conditions", default=None,
                   help="where the retraining ran, for the record (e.g. '2 torch threads, 2-core AMD EPYC')")
    a = p.parse_args()
    say = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731
    world = a.world or a.retrain / "world"
    shipped, retrained = EvalModels.shipped(), EvalModels.from_dir(a.retrain)
    missing = [n for n in ("model", "fgd", "judge", "robot_judge") if getattr(retrained, n) is None]
    if missing:
        print(f"error: {a.retrain} lacks the runs {', '.join(missing)}", file=sys.stderr)
        return 2
    bench = ValidationBench.build(world, fgd=shipped.fgd, judge=shipped.judge)
    human = Space(bench.judge, bench.test_set, stride=8)
    robot = Space(Judge(shipped.robot_judge, space="robot"), bench.test_set, stride=8)
    ceilings = {}
    for name, models in (("shipped", shipped), ("retrained", retrained)):
        h = Space(Judge(str(models.judge), space="human"), bench.test_set, stride=8)
        r = Space(Judge(str(models.robot_judge), space="robot"), bench.test_set, stride=8)
        ceilings[name] = {"human": h.ceiling(), "robot": r.ceiling()}
    runs = {name: measure(str(m.model), bench, robot, human, a.seeds, say)
            for name, m in (("shipped", shipped), ("retrained", retrained))}
    # the retrained model again at the shipped (g_a, g_s): the training alone, without the operating point
    # that its own evaluators chose
    sd = ckpt.read_info(shipped.model).config.diffusion  # its (g_a, g_s), without loading the weights
    runs["retrained_at_shipped_point"] = measure(str(retrained.model), bench, robot, human, a.seeds, say,
                                                 point=(sd.g_a, sd.g_s))
    table, at_point = compare(runs["shipped"], runs["retrained"], a.seeds), \
        compare(runs["shipped"], runs["retrained_at_shipped_point"], a.seeds)
    runs_dir = {"prior": a.retrain / "prior", "encoder": a.retrain / "encoder", "refined": a.retrain / "refined",
                "fgd": a.retrain / "fgd", "judge": a.retrain / "judge", "judge_robot": a.retrain / "judge_robot"}
    times = {n: training_time(d) for n, d in runs_dir.items() if d.is_dir()}
    tune = a.retrain / "model" / "guidance.json"  # the guidance choice on val (tune-guidance), seconds
    tune_s = json.loads(tune.read_text()).get("settings", {}).get("seconds") if tune.is_file() else None
    out = {"split": "val", "domain": "mocap", "world": str(world), "seeds": a.seeds, "retrain": str(a.retrain),
           "instruments": "shipped fgd, judge, judge_robot", "ceilings": ceilings, "metrics": table,
           "at_shipped_point": {"g_a": sd.g_a, "g_s": sd.g_s, "metrics": at_point}, "runs": runs,
           "training_time": times, "tune_guidance_s": tune_s, "conditions": a.conditions,
           "rule": "reproduced: |mean_retrained - mean_shipped| <= 2 x max(per-seed s.d.)"}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(out, indent=1))
    for k, v in table.items():
        say(f"{k:16s} shipped {v['shipped'][0]:.3f} ± {v['shipped'][1]:.3f}  retrained {v['retrained'][0]:.3f} ± "
            f"{v['retrained'][1]:.3f}  {'reproduced' if v['reproduced'] else 'NOT reproduced'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
