"""Choose c of the matched smoothing on the validation people (issue #18's jitter), against the fixed σ.

    .venv/bin/python scripts/choose_matched_smoothing.py WORLD [WORLD ...] OUT.json
                     [--grid 1.5,1.75,2,2.25,2.5] [--seeds 2] [--confirm-seeds 5]

The shipped choice: `scripts/choose_matched_smoothing.py RUNS/world RUNS/world1 RUNS/world2
docs/shipped/smoothing_match.json` (the three worlds whose ``val`` people chose g_a, g_s and σ).

Matched smoothing (:mod:`cospeech.generation.smoothing`) gives each generated window the smallest σ
whose jitter share is at most c x the jitter share of the person's enrollment motion.  For each c of the
grid and each world, the shipped personalized model (its g_a, g_s) generates for the world's ``val`` mocap
people, and the learning-curve metrics are taken (:func:`cospeech.benchmark.curves.snapshot_row`), with the
fixed :data:`cospeech.config.DEFAULT_SMOOTH` measured alike.  The rule
(:func:`cospeech.eval.operating_point.choose_jitter_factor`, set before the grid ran): the c with the
largest smallest relative margin to issue #18's motion bars over every bar and world, if that beats the
fixed σ's and its mean SRA is at most 1 point lower; then both are measured again at ``--confirm-seeds``
seeds (the record keeps them; the choice must still beat the fixed σ there); the shipped student (the
default generator, which smooths alike) is measured at the fixed σ and the chosen c.  The test split is never
read.  ``cospeech.config.JITTER_MATCH_FACTOR`` is set to the result by hand.
"""
import argparse
import json
import sys
from pathlib import Path

from cospeech import pretrained
from choose_smoothing import worlds_and_out
from cospeech.benchmark.curves import snapshot_row
from cospeech.config import DEFAULT_SMOOTH, MATCH_SMOOTH, MATCH_SMOOTH_GRID
from cospeech.eval.operating_point import MATCH_SRA_TOLERANCE, MOTION_BARS, bar_margin, choose_jitter_factor

KEEP = ("arm_amplitude_ratio", "speed_ratio", "jitter_ratio", "jitter", "coupling_r_ratio", "fgd", "sra", "g_a", "g_s")


def measure(benches: dict, seeds: int, factor: float | None, say, model: str = "model") -> dict:
    """One row: ours on every world, at matched smoothing with c = ``factor`` (None: the fixed σ); ``model``:
    the shipped model's name (``student``: the distilled default generator, at its own sampler)."""
    row = {"jitter_factor": factor, "smooth": MATCH_SMOOTH if factor else DEFAULT_SMOOTH, "worlds": {}}
    for name, bench in benches.items():
        r = snapshot_row(pretrained.path(model), bench, seeds=seeds, smooth=row["smooth"],
                         **({"jitter_factor": factor} if factor else {}))
        cell = {k: r[k] for k in KEEP}
        row["worlds"][name] = {**cell, "margin": bar_margin(cell)}
        say(f"{model} {'c ' + format(factor, 'g') if factor else 'fixed σ ' + format(DEFAULT_SMOOTH, 'g')} "
            f"{Path(name).name} ({seeds} seeds): amp {cell['arm_amplitude_ratio']:.3f} speed {cell['speed_ratio']:.3f} "
            f"jitter {cell['jitter_ratio']:.2f}x r {cell['coupling_r_ratio']:.3f} FGD {cell['fgd']:.1f} "
            f"SRA {cell['sra']:.3f} margin {bar_margin(cell):+.3f}")
    row["margin"] = min(c["margin"] for c in row["worlds"].values())
    return row


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--grid", default="1.5,1.75,2,2.25,2.5")
    p.add_argument("--confirm-seeds", type=int, default=5)
    a, benches, out_path = worlds_and_out(p)
    say = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731
    fixed = measure(benches, a.seeds, None, say)
    rows = [measure(benches, a.seeds, float(c), say) for c in a.grid.split(",")]
    chosen = choose_jitter_factor(rows, fixed)
    confirm = None
    if chosen is not None:
        confirm = {"seeds": a.confirm_seeds, "fixed": measure(benches, a.confirm_seeds, None, say),
                   "chosen": measure(benches, a.confirm_seeds, chosen, say)}
        confirm["holds"] = confirm["chosen"]["margin"] > confirm["fixed"]["margin"]
    # the default generator, the distilled student, smooths alike: measured at the chosen c, not chosen from
    student = None
    if chosen is not None and "student" in pretrained.manifest()["models"]:
        student = {"seeds": a.seeds, "fixed": measure(benches, a.seeds, None, say, "student"),
                   "chosen": measure(benches, a.seeds, chosen, say, "student")}
    out = {"split": "val", "domain": "mocap", "seeds": a.seeds, "worlds": list(benches), "bars": MOTION_BARS,
           "grid": MATCH_SMOOTH_GRID, "fixed_smooth": DEFAULT_SMOOTH, "sra_tolerance": MATCH_SRA_TOLERANCE,
           "fixed": fixed, "rows": rows, "chosen": chosen, "confirm": confirm, "student": student,
           "rule": "largest smallest relative margin to the bars on ours over every bar and world, above the "
                   f"fixed σ's, mean SRA at most {MATCH_SRA_TOLERANCE:g} point below it; confirmed at more seeds"}
    out_path.write_text(json.dumps(out, indent=1))
    say(f"chosen jitter factor = {chosen} -> {out_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
