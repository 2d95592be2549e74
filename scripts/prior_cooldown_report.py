"""One record of the prior-cooldown trial (validation people only), for docs/MODEL_CARD.md.

    .venv/bin/python scripts/prior_cooldown_report.py OUT.json --commands CMDS.json --prior PRIOR.json
        --refine CMP.json [CMP.json ...] --tuning LABEL=GUIDANCE.json [LABEL=GUIDANCE.json ...]

PRIOR.json: ``{checkpoint: {world: cospeech.benchmark.curves.snapshot_row}}`` of priors scored alone
(audio guidance only) on the ``val`` people of each world.  CMP.json: what
``scripts/compare_refinements.py`` writes (personalized models at one (g_a, g_s), ``val`` people,
the shipped instruments).  GUIDANCE.json: the ``guidance.json`` of ``cospeech tune-guidance`` on those
people, summarised by ``scripts/operating_point_worlds.py`` (the chosen point, in how many worlds each
point meets each bound).  CMDS.json: ``{what: command line}`` as run.  Each checkpoint is labelled from its
own header: its learning-rate cooldown, weights (raw or EMA) and step, and for a personalized model the
prior it froze.
"""
import argparse
import json
import sys
from pathlib import Path

from operating_point_worlds import chosen_record, write_record

from cospeech import checkpoint as ckpt

PRIOR_KEYS = ("val_loss", "arm_amplitude_ratio", "speed_ratio", "jitter_ratio", "coupling_r_ratio",
              "coupling_r_within_ratio", "fgd")


def prior_label(path: str) -> str:
    info = ckpt.read_info(path)
    cd = info.config.train.cooldown_steps
    rate = f"cooldown over the last {cd} steps" if cd else "constant rate"
    return f"{rate}, {info.extra.get('weights')} weights, step {info.state['step']}"


def refined_label(path: str) -> str:
    info = ckpt.read_info(path)
    cooled = ckpt.read_info(info.extra["prior"]).config.train.cooldown_steps > 0
    return f"{'cooled' if cooled else 'constant-rate'} prior, refinement step {info.state['step']}"


def _order(label: str) -> tuple:
    return (label.startswith("cooled"), int(label.rsplit(" ", 1)[-1]))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", type=Path)
    p.add_argument("--commands", type=Path, required=True)
    p.add_argument("--prior", type=Path, required=True)
    p.add_argument("--refine", type=Path, nargs="+", required=True)
    p.add_argument("--tuning", nargs="+", required=True)
    a = p.parse_args()
    for f in (a.commands, a.prior, *a.refine, *(t.split("=", 1)[-1] for t in a.tuning)):
        if not Path(f).is_file():
            print(f"error: no such file: {f}", file=sys.stderr)
            return 2
    if any("=" not in t for t in a.tuning):
        print("error: --tuning takes LABEL=GUIDANCE.json", file=sys.stderr)
        return 2
    priors = {prior_label(path): {w: {k: row[k] for k in PRIOR_KEYS} | {"seeds": len(row["seeds"]), "g_a": row["g_a"]}
                                  for w, row in per.items()}
              for path, per in json.loads(a.prior.read_text()).items()}
    refine, point, seeds = {}, None, None
    for f in a.refine:
        rec = json.loads(f.read_text())
        pt = (rec["g_a"], rec["g_s"])
        if point not in (None, pt) or seeds not in (None, rec["seeds"]):
            print(f"error: {f}: measured at another point or seed count than the others", file=sys.stderr)
            return 2
        point, seeds = pt, rec["seeds"]
        refine.update({refined_label(m): {Path(w).name: v for w, v in per.items()} for m, per in rec["metrics"].items()})
    tuning = {}
    for t in a.tuning:
        label, path = t.split("=", 1)
        c = chosen_record(json.loads(Path(path).read_text()))
        tuning[label] = {"model": refined_label(c.pop("source")), **c}
    out = {"split": "val", "domain": "mocap", "instruments": "shipped fgd, judge, judge_robot; default sampler "
           "and smoothing", "prior": priors, "refine": {"g_a": point[0], "g_s": point[1], "seeds": seeds,
                                                          "metrics": dict(sorted(refine.items(),
                                                                                 key=lambda kv: _order(kv[0])))},
           "tuning": tuning, "commands": json.loads(a.commands.read_text())}
    return write_record(a.out, out)


if __name__ == "__main__":
    sys.exit(main())
