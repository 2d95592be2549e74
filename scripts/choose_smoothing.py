"""Choose the temporal smoothing σ of the generated windows on the validation people (issue #18's jitter).

    .venv/bin/python scripts/choose_smoothing.py WORLD OUT.json [--grid 0,0.4,0.55,0.7,1] [--seeds 2]

The shipped choice: `scripts/choose_smoothing.py RUNS/world docs/shipped/smoothing.json` (RUNS of train_shipped.sh).

WORLD: the shipped models' training world (``scripts/train_shipped.sh``'s RUNS/world; the ``val``
mocap people are held out of every training split).  For each σ of the grid, the shipped
personalized model (its g_a, g_s) and the shipped prior generate for those people with the default
sampler, and the learning-curve metrics (:func:`cospeech.benchmark.curves.snapshot_row`) are taken:
arm amplitude, speed, jitter share and speech–motion correlation as ratios to the people's real
motion, FGD and SRA.  The test split is never read.

The rule: the σ with the largest *smallest relative margin* to issue #18's motion bars on "ours"
(arm amplitude >= 0.75 x real, jitter share <= 2 x real's, speech–motion r >= 0.7 x real's), so no
bar is traded for another.  ``cospeech.config.DEFAULT_SMOOTH`` is set to the result by hand.
"""
import argparse
import json
import sys
from pathlib import Path

from cospeech import pretrained
from cospeech.benchmark.curves import ValidationBench, snapshot_row

#: issue #18's bars on ours: (row key, bound, "min" = at least / "max" = at most)
BARS = (("arm_amplitude_ratio", 0.75, "min"), ("jitter_ratio", 2.0, "max"), ("coupling_r_ratio", 0.7, "min"))


def margin(row: dict) -> float:
    """The smallest relative margin of ``row`` to :data:`BARS` (negative: a bar is missed)."""
    return min((row[k] - b) / b if how == "min" else (b - row[k]) / b for k, b, how in BARS)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("world", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--grid", default="0,0.4,0.55,0.7,1")
    p.add_argument("--seeds", type=int, default=2)
    a = p.parse_args()
    grid = [float(g) for g in a.grid.split(",")]
    bench = ValidationBench.build(a.world, seconds=12.0, fgd=pretrained.path("fgd"), judge=pretrained.path("judge"))
    keep = ("arm_amplitude_ratio", "speed_ratio", "jitter_ratio", "jitter", "coupling_r_ratio", "fgd", "sra",
            "g_a", "g_s")
    rows = []
    for sigma in grid:
        ours = snapshot_row(pretrained.path("model"), bench, seeds=a.seeds, smooth=sigma)
        prior = snapshot_row(pretrained.path("prior"), bench, seeds=a.seeds, smooth=sigma)
        row = {"smooth": sigma, "ours": {k: ours[k] for k in keep if k in ours},
               "prior": {k: prior[k] for k in keep if k in prior}}
        row["margin"] = margin(row["ours"])
        rows.append(row)
        print(f"sigma {sigma:g}: ours amp {ours['arm_amplitude_ratio']:.3f} speed {ours['speed_ratio']:.3f} "
              f"jitter {ours['jitter_ratio']:.2f}x r {ours['coupling_r_ratio']:.3f} FGD {ours['fgd']:.1f} "
              f"SRA {ours['sra']:.3f}; prior jitter {prior['jitter_ratio']:.2f}x FGD {prior['fgd']:.1f}; "
              f"margin {row['margin']:+.3f}", flush=True)
    best = max(rows, key=lambda r: r["margin"])
    out = {"split": "val", "domain": "mocap", "seeds": a.seeds, "world": str(a.world), "bars": BARS,
           "real": bench.real, "rows": rows, "chosen": best["smooth"],
           "rule": "largest smallest relative margin to the bars on ours"}
    a.out.write_text(json.dumps(out, indent=1))
    print(f"chosen smooth = {best['smooth']:g} (margin {best['margin']:+.3f}) -> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
