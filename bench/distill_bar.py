"""The two-sided quality bar of a distilled run against its teacher's DDPM-500 (issue #20), on the
VALIDATION people only (split ``val``, mocap: :class:`cospeech.benchmark.curves.ValidationBench`).

    python bench/distill_bar.py --teacher RUN --distill RUN2 --data WORLD --fgd FGD --judge JUDGE \\
        --out RUN2/bar.json [--seeds 18] [--first-seed 0] [--rows teacher,students] [--steps 4] [--precision int8]

Rows: the teacher under ``ddpm`` (500 steps, the reference), its shipped default sampler and its own
``distilled``-4 (= DDIM-4 undistilled, the control), then every stage of the distilled run at its
own step count (and at ``--steps``).  Each row: arm amplitude, mean speed, jitter share,
speech-motion r, FGD, SRA (mean over the seeds; no temporal smoothing unless ``--smooth``) and the
bar: amplitude, speed, FGD, r within ±10 % of the reference, SRA within ±3 points, jitter <= 1.5x; rows
keep their per-seed values (``per_seed``), and the SRA's standard error over seeds is printed with it.
``--timing``: ms per window (1 thread, median) of each sampler.  Rows are appended to ``--out`` as
they finish (a JSON list), so a partial run keeps its rows; rows already there are not recomputed:
copy the teacher rows of an earlier bar into a new ``--out`` to score new students against the
same reference (the DDPM-500 row takes about 35 min at 18 seeds on one thread).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from cospeech import checkpoint as ckpt
from cospeech.benchmark.curves import ValidationBench, snapshot_row
from cospeech.benchmark.quality import distill_bar_check
from cospeech.config import DEFAULT_SAMPLER, DEFAULT_STEPS


def seed_se(row: dict, key: str) -> float:
    """Standard error of a row's seed mean of ``key`` (s.d. over its seeds / √seeds; nan for one seed or a
    row written before rows kept their seeds)."""
    v = np.asarray(row.get("per_seed", {}).get(key, []), float)
    return float(v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else float("nan")


def ms_per_window(run, sampler: str, steps, repeats: int, style: np.ndarray) -> float:
    """Median ms of one window (audio encoding + sampling), 1 thread, fp32, after one warm-up."""
    from cospeech.generation import load_generator
    torch.set_num_threads(1)
    g = load_generator(run, style, sampler=sampler, steps=steps).window_generator()
    audio = (0.1 * np.random.default_rng(0).normal(size=36267)).astype(np.float32)
    seed = g.initial_seed()
    g.window(0, audio, seed)
    times = []
    for k in range(repeats):
        t0 = time.perf_counter()
        g.window(k, audio, seed)
        times.append(1000 * (time.perf_counter() - t0))
    return float(np.median(times))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--teacher", required=True)
    p.add_argument("--distill", required=True)
    p.add_argument("--data", required=True)
    p.add_argument("--fgd", required=True)
    p.add_argument("--judge", required=True)
    p.add_argument("--out", required=True)
    # 18: at 6 seeds the teacher's and a student's speech r each carry a standard error of 0.04-0.07, more than
    # the ±10 % bar (±0.026), and a student that passed every line at seeds 0-5 failed three at seeds 6-23; at 18
    # seeds the error is about 0.02 (docs/shipped/distill/match/README.md, session 13)
    p.add_argument("--seeds", type=int, default=18)
    p.add_argument("--first-seed", type=int, default=0,
                   help="seeds first..first+seeds-1 (e.g. to confirm on fresh noise a snapshot chosen at seeds 0-5)")
    p.add_argument("--seconds", type=float, default=12.0)
    p.add_argument("--rows", default="teacher,students")
    p.add_argument("--timing", action="store_true")
    p.add_argument("--smooth", type=float, default=0.0,
                   help="σ (frames) of the windows' temporal smoothing (default 0: none, as the first run's bar; "
                        "rows already in --out must have the same)")
    p.add_argument("--precision", default="fp32", choices=("fp32", "bf16", "int8"),
                   help="the students' arithmetic (the teacher rows stay fp32); rows are named with it unless fp32")
    p.add_argument("--steps", default="", help="also score every stage at these distilled step counts "
                   "(comma-separated, e.g. 4), besides its own")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    out = Path(a.out)
    rows = json.loads(out.read_text()) if out.is_file() else []
    done = {(r["name"]) for r in rows}
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    mixed = [r["name"] for r in rows if "seeds" in r and r["seeds"] != seeds]
    if mixed:
        p.error(f"{out} holds rows of other seeds than {a.first_seed}..{a.first_seed + a.seeds - 1} "
                f"({mixed[0]}, ...): not comparable")
    other = sorted({r.get("smooth", 0.0) for r in rows} - {a.smooth})  # rows of the first bar: no "smooth", none
    if other:
        p.error(f"{out} holds rows with smooth {other}, not --smooth {a.smooth}: not comparable")
    bench = ValidationBench.build(a.data, seconds=a.seconds, fgd=a.fgd, judge=a.judge)
    print(f"validation people: {[p.name for p in bench.test_set.people]}", file=sys.stderr)
    todo = []
    which = set(a.rows.split(","))
    t = Path(a.teacher)
    if "teacher" in which:
        todo += [("teacher ddpm-500", t, "ddpm", None), (f"teacher {DEFAULT_SAMPLER}-{DEFAULT_STEPS[DEFAULT_SAMPLER]}", t,
                                                          DEFAULT_SAMPLER, None),
                 ("teacher distilled-4 (undistilled DDIM-4)", t, "distilled", 4)]
    if "students" in which:
        d = Path(a.distill)
        for stage in sorted((s for s in d.iterdir() if (s / ckpt.RUN_MODEL).is_file()),
                            key=lambda s: -int(ckpt.read_info(s).extra["steps"])):
            n = int(ckpt.read_info(stage).extra["steps"])
            q = "" if a.precision == "fp32" else f" {a.precision}"
            todo.append((f"student {stage.name} distilled-{n}{q}", stage, "distilled", n, a.precision))
            todo += [(f"student {stage.name} distilled-{m}{q}", stage, "distilled", m, a.precision)
                     for m in map(int, filter(None, a.steps.split(","))) if m != n]
    todo = [t if len(t) == 5 else (*t, "fp32") for t in todo]  # the teacher rows: fp32
    for name, run, sampler, steps, precision in todo:
        if name in done:
            continue
        t0 = time.perf_counter()
        row = snapshot_row(run, bench, seeds=a.seeds, sampler=sampler, steps=steps, smooth=a.smooth,
                           precision=precision, first_seed=a.first_seed)
        row.update(name=name, path=str(run), seconds=time.perf_counter() - t0, real=bench.real)
        rows.append(row)
        out.write_text(json.dumps(rows, indent=1))
        print(f"{name}: amp {row['arm_amplitude']:.4f} speed {row['speed']:.4f} jitter {row['jitter']:.4f} "
              f"r {row['coupling_r']:.3f} fgd {row.get('fgd', float('nan')):.2f} sra {row.get('sra', float('nan')):.3f} "
              f"± {seed_se(row, 'sra'):.3f} "
              f"({row['seconds']:.0f} s)", file=sys.stderr, flush=True)
    ref = next((r for r in rows if r["name"] == "teacher ddpm-500"), None)
    if ref is not None:
        for r in rows:
            r["bar"] = {k: [float(v), bool(ok)] for k, (v, ok) in distill_bar_check(r, ref).items()}
        out.write_text(json.dumps(rows, indent=1))
    if a.timing:
        from cospeech.enrollment import enroll
        model, _ = ckpt.load(a.teacher)
        style = enroll(model, bench.test_set.people[0].enroll)
        final = Path(a.distill)
        timing = {"threads": 1,
                  "distilled-4 (student)": ms_per_window(final, "distilled", None, 20, style),
                  f"teacher {DEFAULT_SAMPLER}-{DEFAULT_STEPS[DEFAULT_SAMPLER]}":
                      ms_per_window(a.teacher, DEFAULT_SAMPLER, DEFAULT_STEPS[DEFAULT_SAMPLER], 10, style),
                  "teacher ddpm-500": ms_per_window(a.teacher, "ddpm", None, 2, style)}
        (out.parent / (out.stem + "_timing.json")).write_text(json.dumps(timing, indent=1))
        print(json.dumps(timing), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
