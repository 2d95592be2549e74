"""Choose the temporal smoothing σ of the generated windows on the validation people (issue #18's jitter).

    .venv/bin/python scripts/choose_smoothing.py WORLD [WORLD ...] OUT.json [--grid 0.55,0.6,0.7,1]
                                                 [--seeds 2]

The shipped choice: `scripts/choose_smoothing.py RUNS/world RUNS/world1 RUNS/world2
docs/shipped/smoothing.json` (RUNS of train_shipped.sh: the training world and the worlds of seeds 1
and 2, the same three worlds whose ``val`` people chose g_a and g_s).

WORLD: a world whose ``val`` mocap people are held out of every training split.  For each σ of the
grid and each world, the shipped personalized model (its g_a, g_s) and the shipped prior generate for
those people with the default sampler, and the learning-curve metrics
(:func:`cospeech.benchmark.curves.snapshot_row`) are taken: arm amplitude, speed, jitter share and
speech–motion correlation as ratios to the people's real motion, FGD and SRA.  The test split is
never read.

The rule (:func:`cospeech.eval.operating_point.choose_smoothing`): the σ with the largest *smallest
relative margin* to issue #18's motion bars on "ours" (arm amplitude >= 0.75 x real, speed within
+-25 % of real, jitter share <= 2 x real's, speech–motion r >= 0.7 x real's), the smallest taken over
every bar and every world, so that no bar and no world is traded for another.
``cospeech.config.DEFAULT_SMOOTH`` is set to the result by hand.
"""
import argparse
import json
import sys
from pathlib import Path

from cospeech import pretrained
from cospeech.benchmark.curves import ValidationBench, snapshot_row
from cospeech.eval.operating_point import MOTION_BARS, bar_margin, choose_smoothing

#: the row keys kept in the record
KEEP = ("arm_amplitude_ratio", "speed_ratio", "jitter_ratio", "jitter", "coupling_r_ratio", "fgd", "sra",
        "g_a", "g_s")


def worlds_and_out(p: argparse.ArgumentParser):
    """``WORLD [WORLD ...] OUT.json [--seeds N]`` added to ``p`` and parsed: ``(args, {world: the validation bench
    of its val people, with the shipped FGD autoencoder and judge}, OUT.json)``; a bad command line is p.error."""
    p.add_argument("paths", type=Path, nargs="+", metavar="WORLD ... OUT.json")
    p.add_argument("--seeds", type=int, default=2)
    a = p.parse_args()
    if len(a.paths) < 2:
        p.error("give at least one WORLD and the OUT.json")
    worlds, out_path = a.paths[:-1], a.paths[-1]
    if out_path.suffix != ".json":
        p.error(f"the last path is the output and must end in .json, got {out_path}")
    benches = {str(w): ValidationBench.build(w, seconds=12.0, fgd=pretrained.path("fgd"),
                                             judge=pretrained.path("judge")) for w in worlds}
    return a, benches, out_path


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--grid", default="0.55,0.6,0.65,0.7,0.85,1,1.2")
    a, benches, out_path = worlds_and_out(p)
    grid = [float(g) for g in a.grid.split(",")]
    rows = []
    for sigma in grid:
        row = {"smooth": sigma, "worlds": {}}
        for name, bench in benches.items():
            ours = snapshot_row(pretrained.path("model"), bench, seeds=a.seeds, smooth=sigma)
            prior = snapshot_row(pretrained.path("prior"), bench, seeds=a.seeds, smooth=sigma)
            cell = {"ours": {k: ours[k] for k in KEEP if k in ours},
                    "prior": {k: prior[k] for k in KEEP if k in prior}}
            cell["margin"] = bar_margin(cell["ours"])
            row["worlds"][name] = cell
            print(f"sigma {sigma:g} {Path(name).name}: ours amp {ours['arm_amplitude_ratio']:.3f} "
                  f"speed {ours['speed_ratio']:.3f} jitter {ours['jitter_ratio']:.2f}x "
                  f"r {ours['coupling_r_ratio']:.3f} FGD {ours['fgd']:.1f} SRA {ours['sra']:.3f}; "
                  f"prior jitter {prior['jitter_ratio']:.2f}x FGD {prior['fgd']:.1f}; margin {cell['margin']:+.3f}",
                  flush=True)
        row["margin"] = min(c["margin"] for c in row["worlds"].values())
        rows.append(row)
    chosen = choose_smoothing([{"smooth": r["smooth"], "worlds": {n: c["ours"] for n, c in r["worlds"].items()}}
                               for r in rows])
    best = next(r for r in rows if r["smooth"] == chosen)
    out = {"split": "val", "domain": "mocap", "seeds": a.seeds, "worlds": list(benches), "bars": MOTION_BARS,
           "real": {name: b.real for name, b in benches.items()}, "rows": rows, "chosen": best["smooth"],
           "rule": "largest smallest relative margin to the bars on ours, over every bar and every world"}
    out_path.write_text(json.dumps(out, indent=1))
    print(f"chosen smooth = {best['smooth']:g} (margin {best['margin']:+.3f}) -> {out_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
