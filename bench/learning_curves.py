"""Learning curves of the shipped-model runs (scripts/train_shipped.sh) on the validation people.

    python bench/learning_curves.py RUNS_DIR [--out DIR] [--seeds 1] [--runs prior,refined] [--weights run|raw]

Writes DIR/curves.json (every row of cospeech.benchmark.curves) and DIR/curves.png.  Priors are
scored alone (audio guidance), refinement snapshots as "ours" (enrolled styles, the run's g_s, or
--gs); every row at the checkpoint's g_a, or --ga.  Uses RUNS/fgd and RUNS/judge when they are there.
"""
import argparse
import json
import sys
from pathlib import Path

from cospeech.benchmark.curves import ValidationBench, learning_curve, plot_curves


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", type=Path)
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--runs", dest="names", default="prior,refined")
    p.add_argument("--gs", type=float, default=None)
    p.add_argument("--ga", type=float, default=None, help="audio guidance of every row (default: each checkpoint's)")
    p.add_argument("--weights", choices=("run", "raw"), default="run",
                   help="the snapshots as saved (EMA for an EMA run), or the raw weights an EMA run keeps beside them")
    p.add_argument("--seconds", type=float, default=12.0)
    a = p.parse_args()
    out = a.out or a.runs / "curves"
    out.mkdir(parents=True, exist_ok=True)
    have = lambda n: (a.runs / n / "model.safetensors").is_file()  # noqa: E731
    bench = ValidationBench.build(a.runs / "world", seconds=a.seconds, fgd=a.runs / "fgd" if have("fgd") else None,
                                  judge=a.runs / "judge" if have("judge") else None)
    say = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731
    say(f"real: {bench.real}")
    curves = {n: learning_curve(a.runs / n, bench, seeds=a.seeds, g_s=a.gs, g_a=a.ga, weights=a.weights, say=say)
              for n in a.names.split(",") if (a.runs / n).is_dir()}
    (out / "curves.json").write_text(json.dumps({"real": bench.real, "curves": curves}, indent=1))
    plot_curves(curves, bench.real, out / "curves.png")
    say(f"wrote {out / 'curves.json'} and {out / 'curves.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
