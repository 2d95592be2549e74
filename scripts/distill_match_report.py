"""Write docs/shipped/distill/match/README.md from the JSON files beside it (issue #20, sessions 11-13).

    .venv/bin/python scripts/distill_match_report.py [docs/shipped/distill/match]
"""
import json
import sys
from pathlib import Path

BAR_KEYS = (("arm_amplitude", "arm amp."), ("speed", "speed"), ("fgd", "FGD"), ("sra", "SRA"),
            ("jitter", "jitter"), ("coupling_r", "speech r"))


def cell(row: dict, key: str) -> str:
    v, ok = row["bar"][key]
    text = f"{v:+.1f} pts" if key == "sra" else f"{v:.2f}x"
    return f"{text} {'✓' if ok else '✗'}"


def bar_table(rows: list[dict], label) -> list[str]:
    out = ["| row | " + " | ".join(n for _, n in BAR_KEYS) + " |", "|---" * (len(BAR_KEYS) + 1) + "|"]
    for r in rows:
        out.append(f"| {label(r)} | " + " | ".join(cell(r, k) for k, _ in BAR_KEYS) + " |")
    return out


def passes(rows: list[dict]) -> str:
    """How many of ``rows`` pass each line of the bar, e.g. "Passed: arm amp. 4/5, speed 5/5, ..."."""
    return "Passed: " + ", ".join(f"{name} {sum(r['bar'][k][1] for r in rows)}/{len(rows)}" for k, name in BAR_KEYS) + "."


def ratio(d: Path, i: int) -> str:
    """Row ``i`` of ``stages_6seeds.json``: its speech r as a ratio to the teacher's 6-seed DDPM-500."""
    r = json.loads((d / "stages_6seeds.json").read_text())[i]
    return f"{r['bar']['coupling_r'][0]:.2f}x"


def g1600_lines(d: Path) -> list[str]:
    """The run at the default guidance length (``guidance1600_6seeds.json``), if measured."""
    f = d / "guidance1600_6seeds.json"
    if not f.is_file():
        return []
    rows = json.loads(f.read_text())
    return ["## The default guidance length (1,600 steps; 6 seeds)", "",
            "The same recipe with `distill.guidance_steps=1600` (the default; the runs above used 500), then the",
            "rounds 16 -> 8 -> 4 x 350 and try 7's stage (`guidance1600_6seeds.json`).  The audio-guidance head's",
            f"relative error at the end of the guidance stage: {rows[0].get('rel_da', float('nan')):.2f} "
            "(0.50 after 500 steps).", "",
            *bar_table(rows, lambda r: r["label"]), "",
            "The longer guidance stage helps its own speech coupling (the 500-step student had 0.76x), but the",
            "rounds take it away again, and the match stage does not bring it back; without the rounds the",
            "coupling survives at some snapshots while the SRA falls.", ""]


def six_seed_lines(d: Path) -> list[str]:
    """The 6-seed rows of try 7 against the teacher's 6-seed DDPM-500 (``try7_6seeds.json``), if measured."""
    f = d / "try7_6seeds.json"
    if not f.is_file():
        return []
    return ["At 6 seeds, against the teacher's 6-seed DDPM-500 row (`teacher_6seeds.json`; `try7_6seeds.json`):", "",
            *bar_table(json.loads(f.read_text()), lambda r: f"{r['label']}, step {r['step']}, 6 seeds"), ""]


def _se(v) -> float:
    import statistics
    return statistics.stdev(v) / len(v) ** 0.5 if len(v) > 1 else float("nan")


def fresh_lines(d: Path) -> list[str]:
    """Session 13: tries 11-16 and the fresh-seed check (``tries11_13_6seeds.json``, ``fresh18.json``,
    ``teacher_seeds6_23.json``), if measured."""
    f = d / "fresh18.json"
    if not f.is_file():
        return []
    teacher = json.loads((d / "teacher_seeds6_23.json").read_text())
    per = {k: sum((t["per_seed"][k] for t in teacher), []) for k in ("sra", "coupling_r")}
    mean = {k: sum(v) / len(v) for k, v in per.items()}
    fresh = json.loads(f.read_text())
    six = json.loads((d / "tries11_13_6seeds.json").read_text())
    label = lambda r: f"{r['label']}, step {r['step']}" if r.get("step") else r["label"]  # noqa: E731
    r4 = next(r for r in fresh if r["label"].startswith("round_4"))
    again = [r for r in fresh if r["label"].startswith("14, again")]  # try 14's replicate (train.seed 1)
    first = {r["step"]: r for r in fresh if r["label"].startswith("14: ")}
    seed_note = ""
    if again:
        seed_note = ("  The same try 14 again with another training seed (train.seed 1) gives, at the same steps, "
                     + "; ".join(f"step {r['step']}: r {r['bar']['coupling_r'][0]:.2f}x against "
                                 f"{first[r['step']]['bar']['coupling_r'][0]:.2f}x, SRA {r['bar']['sra'][0]:+.1f} against "
                                 f"{first[r['step']]['bar']['sra'][0]:+.1f}" for r in again if r["step"] in first)
                     + ": the spread between runs is part of every comparison above, and the run that follows the "
                       "speech more keeps the person less (as μ 1-4 did in try 11).")
    posture = []
    pf = d / "posture_spread.json"
    if pf.is_file():
        ps = json.loads(pf.read_text())
        t = ps.pop("teacher ddpm-500")
        ctl = ps.get("control: teacher ddpm-500, next seeds")
        posture = ["`posture_spread.json` (`scripts/distill_posture.py`, 3 seeds from seed 6): per person, the mean arm",
                   "pose and the arm s.d. of each model's motion, against the teacher's DDPM-500 (between-person posture",
                   f"spread {t['spread']:.3f}, the mean distance of a person's mean pose from the people's mean); the",
                   "control is the teacher's DDPM-500 again at the next 3 seeds (sampling noise alone):", "",
                   "| student | between-person spread | posture error to the teacher | slope on the teacher | amplitude corr. |",
                   "|---|---|---|---|---|"]
        posture += [f"| `{'/'.join(k.split('/')[-3:])}` | {v['spread']:.3f} | {v['err_to_teacher']:.3f} | "
                    f"{v['posture_slope']:.2f} | {v['amp_corr']:.2f} |" for k, v in ps.items()]
        studs = {k: v for k, v in ps.items() if not k.startswith("control")}
        worst = max(v["err_to_teacher"] for v in studs.values())
        best = min(v["err_to_teacher"] for v in studs.values())
        posture += ["", "The students keep the spread of the postures between people (no collapse to one pose)."]
        if ctl is not None:
            posture[-1] += (f"  Each person's posture lands {best:.2f}-{worst:.2f} from the teacher's, against "
                            f"{ctl['err_to_teacher']:.2f} for the teacher itself at other seeds: "
                            + ("an excess that is a likely part of the SRA they lose (the robot judge of #18 lost 20-31 "
                               "points to posture)." if best > 1.3 * ctl["err_to_teacher"] else
                               "little more than sampling noise, so posture is not what costs the SRA."))
        posture.append("")
    se = lambda r, k: _se(r["per_seed"][k])  # noqa: E731
    return [
        "## Session 13: speed, style and posture scores, and 18 fresh seeds",
        "",
        "Three optional terms of the match stage (off by default; the third, `distill.match_posture`, after the",
        "posture check below), all energy scores beside the bones' one:",
        "`distill.match_speed` μ on each window's per-frame arm speed (33 values, the speed whose 1-s means the",
        "speech-motion coupling correlates with the speech energy), and `distill.match_style` ν on each",
        "stream's style (the mean over its windows of the frozen E_φ's μ, as enrollment averages it).  All",
        "start from `round_4` with try 7's settings (rollout, ρ 0.88, lr 1e-4, 300 steps) unless stated.",
        "",
        "At seeds 0-5 against the 6-seed teacher row (`tries11_13_6seeds.json`):",
        "",
        *bar_table(six, label),
        "",
        "Try 13 (ν 0.1) at step 200 passes every line there.  Picking it would pick noise, so every",
        "candidate was scored again at 18 *fresh* seeds (6-23), against the teacher's DDPM-500 at the same",
        f"seeds (`teacher_seeds6_23.json`: SRA {100 * mean['sra']:.1f} ± {100 * _se(per['sra']):.1f}, "
        f"speech r {mean['coupling_r']:.3f} ± {_se(per['coupling_r']):.3f}; `fresh18.json`):",
        "",
        *bar_table(fresh, label),
        "",
        f"Standard errors over the 18 seeds: SRA {100 * min(se(r, 'sra') for r in fresh):.1f}-"
        f"{100 * max(se(r, 'sra') for r in fresh):.1f} points; speech r {min(se(r, 'coupling_r') for r in fresh):.3f}-"
        f"{max(se(r, 'coupling_r') for r in fresh):.3f}.",
        "",
        "What the fresh seeds show:",
        "",
        "* Try 13's passing snapshot fails three lines at fresh seeds (amplitude, r, SRA): at 6 seeds the",
        "  teacher's and a student's r each carry a standard error of about 0.04-0.07, more than the ±10 %",
        "  bar (±0.026).  The bar needs many more seeds than 6 to decide r; 18 seeds make it about 0.02.",
        "* With raw weights the SRA of every try swings 5-27 points between snapshots 50 steps apart, far",
        "  beyond its 1-1.7-point standard error: the stage itself is noisy, not only its measurement.",
        "* An EMA (0.99) of the student's weights (try 14) smooths the trajectory and shows the trend: the",
        "  speed score lifts speech r from `round_4`'s 0.45x to about 0.8x by step 250-300, amplitude, speed,",
        "  FGD and jitter stay inside the bar, and the SRA stays about where `round_4` left it (−6 to −7",
        "  points) before both fall off after step 300.  A smaller learning rate (5e-5) is worse on SRA.",
        f"* The SRA and the coupling are lost in the progressive rounds (`round_4`: r {r4['bar']['coupling_r'][0]:.2f}x, "
        f"SRA {r4['bar']['sra'][0]:+.1f} at",
        "  fresh seeds) and the match stage only partly gives them back.",
        "* Neither a style score with the EMA (try 16), nor starting from the guidance student without",
        "  rounds (try 15), nor twice the batch (try 17), nor a posture score (try 18: the energy score of",
        "  each stream's mean arm pose, `distill.match_posture`, both training seeds) gets the SRA back; try 17",
        "  keeps less of the coupling than try 14 and try 18 loses more SRA." + (seed_note if seed_note else ""),
        "* int8 (`--precision int8`) leaves the bar where fp32 has it: try 14 at step 250 in int8 against",
        "  fp32 on the same seeds.",
        "",
        *posture,
    ]


def main() -> int:
    d = Path(sys.argv[1] if len(sys.argv) > 1 else "docs/shipped/distill/match")
    teacher = json.loads((d / "teacher_samplers.json").read_text())
    tries = [r for f in ("try1_try2_realseed_pool.json", "try3_streamed_pool.json", "try4_streamed_pool_lr3e-5.json",
                                                                 "try5_streamed_pool1024.json")
             for r in json.loads((d / f).read_text())]
    chains = json.loads((d / "val_chains.json").read_text())
    names = ["round_4 (ODE student)", "try 3, step 100", "try 3, step 300", "try 4, step 300", "try 5, step 100",
             "try 5, step 300"]
    lines = [
        "# The distributional stage of the distillation (issue #20, sessions 11-13)",
        "",
        "Generated by `scripts/distill_match_report.py` from the JSON files here; do not edit by hand.  All",
        "numbers: the validation people (split val, mocap, 7 people, 12 s each, 2 seeds, no temporal smoothing),",
        "the shipped `model` as teacher, measured against its DDPM-500 row of `../heads/bar.json` (same code;",
        "its DPM-Solver++ SDE-15 row reproduces here to the last digit).  Never the test split.",
        "",
        "## Why: the teacher's own ODE misses the bar",
        "",
        "`teacher_samplers.json` (`snapshot_row` of the undistilled teacher; `distilled-N` = deterministic DDIM",
        "on the nested grid, the ODE that progressive distillation aims at):",
        "",
        *bar_table(teacher, lambda r: r["name"]),
        "",
        "Even 64 exact ODE steps move 1.22x the DDPM-500 amplitude and reach 0.74x its FGD: a perfect",
        "progressive (or consistency) student of this teacher would miss the two-sided bar by as much.  No",
        "few-step stochastic sampler of the teacher meets it either.  So the student must learn the DDPM-500",
        "*distribution*, not the ODE map: `cospeech.training.recipes.distill_match` (module doc) trains the",
        "n-step student on a pool of the teacher's DDPM-500 samples with the energy score, a strictly proper",
        "scoring rule (`distill.match_steps` > 0; off by default).",
        "",
        "## Five tries (val bar, 4 steps)",
        "",
        "Pools of 512 DDPM-500 samples of training windows (half at g_a 3.5 / g_s 5); batch 16 windows x",
        "m = 4 student samples, backpropagated through the whole 4-step chain; lr 1e-4 unless stated.",
        "Tries 1-2 (the real seed frames of the data) started from `round_8`, 1b-5 from `round_4`; tries 3-5",
        "use a pool that streams as generation does (chains of 4 windows, window 0 from the mean pose,",
        "window j + 1 seeded with the teacher's own last frames); try 5 a pool of 1024.  `round_4` and",
        "`round_8` are the ODE students of `../heads` trained again on this machine (the same bar digits).",
        "",
        *bar_table(tries, lambda r: f"{r['label']}, step {r['step']}"),
        "",
        "Every try turns the ODE student's deficit into an excess within 25-50 steps: arm amplitude 0.74x ->",
        "1.25-1.67x, speed 0.76x -> 1.15-1.50x, and the SRA mostly falls, by up to 23 points (+2.4 at one",
        "snapshot; but one 2-seed SRA has a standard error of 0.5-13 points here: `per_seed`).  FGD and",
        "jitter pass in some snapshots, speech r in the real-seed tries.",
        "",
        "## Where the amplitude goes: window by window",
        "",
        "`val_chains.json` (`scripts/distill_match_diag.py`): 32 streamed chains of the validation people, the",
        "teacher's DDPM-500 and each student from the same seed frames, audio and style; mean per-window",
        "temporal s.d. of the arm coordinates.",
        "",
        "| window | real | teacher DDPM-500 | " + " | ".join(names) + " |",
        "|---" * (3 + len(names)) + "|",
    ]
    for p in chains["positions"]:
        lines.append(f"| {p['window']} | {p['real']:.3f} | {p['teacher_ddpm500']:.3f} | "
                     + " | ".join(f"{v:.3f}" for v in p["students"]) + " |")
    lines += [
        "",
        "* The ODE student's deficit is mostly **window 0**, the move away from the mean pose that seeds",
        "  generation: the teacher's DDPM-500 moves 0.19 there and the ODE student 0.08; on later windows it",
        "  is 0.8-0.95x the teacher.",
        "* The match stage learns window 0 (0.14-0.17) and moves 1.0-1.35x the teacher on the later windows",
        "  of these unseen people when each window is seeded with the TEACHER's frames (try 5, the pool of",
        "  1024: 1.0-1.18x).  Yet on the bar, where the student streams from its OWN seeds over ~6 windows,",
        "  try 5 moves 1.58x.  This points to exposure to its own seeds (windows it never met in training)",
        "  rather than the fit to the pool: doubling the pool did not lower the bar's amplitude (1.25x ->",
        "  1.58x at step 300).",
        "* The reference is itself noisy: the teacher's DDPM-500 at 6 seeds (`teacher_6seeds.json`) has SRA",
        "  72.2 ± 2.0 % (2 seeds: 69.5 %) and speech r 0.259 (2 seeds: 0.326): the ±3-point SRA side is",
        "  about 1.5 standard errors of one 6-seed row, and r has a 6-seed standard error of 14 % (0.037),",
        "  more than the ±10 % of its side.",
        "",
        "## Session 12: training on the student's own streams",
        "",
        "Try 6 (`distill.match_rollout`): the same pool, but a batch is 4 whole chains and each student",
        "sample's window j + 1 is seeded with its OWN window j (no gradient through the seed), so it trains",
        "on what it meets when it streams.  Try 7 adds `distill.match_repel` ρ = 0.88, the weight of the",
        "energy score's spread term (a 1-D Gaussian's minimising s.d. is then 0.79σ: a counterweight to the",
        "over-dispersion of tries 3-6, chosen from that formula, not by a sweep).  Both from `round_4`, 300",
        "steps, lr 1e-4, about 7 min on one thread.",
        "",
        *bar_table([r for f in ("try6_rollout.json", "try7_rollout_rho088.json", "try8_rollout_rho092.json")
                    for r in json.loads((d / f).read_text())], lambda r: f"{r['label']}, step {r['step']}"),
        "",
        "Try 8 (ρ = 0.92) was run afterwards to see how sharp the knob is: at 0.92 the excess amplitude is",
        "back (1.16-1.27x).  At 2 seeds the SRA swings by up to 19 points between neighbouring snapshots.",
        "",
        *six_seed_lines(d),
        "`try6_drift.json` (`scripts/distill_drift.py`, the bar's streams): the arm s.d. split into the",
        "movement within each 30-frame hop and the drift of the hops' mean poses.",
        "",
        "| student | total | within hops | between hops | hop 0 off the mean |",
        "|---|---|---|---|---|",
        *[f"| {r['label']} | {r['total']:.3f} | {r['within']:.3f} | {r['between']:.3f} | {r['first_off']:.3f} |"
          for r in json.loads((d / "try6_drift.json").read_text())["rows"]],
        "",
        "Streaming on its own seeds removes the excess DRIFT (between hops: try 6 1.04x the teacher, try 5",
        "1.42x) but not the excess movement within each window (1.26x); the spread weight of try 7 takes",
        "that down to the teacher's amplitude and speed.",
        "",
        "## Three steps (6 seeds)",
        "",
        "At paper size 3 distilled steps are 9.7x (2 threads) / 10.4x (1 thread) faster than DDIM-15, 4 steps",
        "7.3x / 7.9x (session 10): only 3 steps meet the issue's 8x.  Try 9 is try 7's stage to a 3-step chain",
        "(the match stage may end below its parent's steps); try 10 adds an EMA (decay 0.99) of the student's",
        "weights, against the swings between snapshots.  Each row at 6 seeds against the teacher's 6-seed",
        "DDPM-500 (`try9_3steps_6seeds.json`, `try10_3steps_ema_6seeds.json`):",
        "",
        *bar_table([r for f in ("try9_3steps_6seeds.json", "try10_3steps_ema_6seeds.json")
                    for r in json.loads((d / f).read_text())], lambda r: f"{r['label']}, step {r['step']}"),
        "",
        passes([r for f in ("try9_3steps_6seeds.json", "try10_3steps_ema_6seeds.json")
                for r in json.loads((d / f).read_text())]) + "  Speech r and SRA do not hold from one",
        "snapshot to the next (r 0.67-1.00x, SRA -8.6 to +4.3 points): step 200 of try 9 misses only FGD",
        "(0.85x) and step 300 only r (0.899x), but picking the snapshot that passes would pick noise, and",
        "the EMA did not steady r.  None is shipped.",
        "",
        "## Where the speech coupling goes (6 seeds)",
        "",
        "`stages_6seeds.json`: the bar's rows at 6 seeds against the teacher's 6-seed DDPM-500, for the",
        "stages before the match stage.",
        "",
        *bar_table(json.loads((d / "stages_6seeds.json").read_text()), lambda r: r["label"]),
        "",
        "The teacher's own 16-step ODE keeps the speech coupling (r " + ratio(d, 0) + "); the guidance-distilled",
        "student at the same 16 steps has " + ratio(d, 1) + " and the 4-step ODE student " + ratio(d, 2) + ",",
        "about what try 7 keeps: the coupling is lost in the guidance stage and the rounds, not in the",
        "match stage.  These runs used 500 guidance steps (the recipe's default is 1,600), so the audio-",
        "guidance head may simply be under-trained: the next run (`distill.guidance_steps=1600`, then try 7's",
        "stage) tests that.",
        "",
        *g1600_lines(d),
        *fresh_lines(d),
        "## Next",
        "",
        "* Judge every candidate at 18 or more fresh seeds (`bench/distill_bar.py` now defaults to 18 and takes",
        "  `--first-seed`): at 6 seeds the speech r's standard error exceeds the ±10 % bar.",
        "* Train the match stage with an EMA of the weights and compare runs by replicates (another",
        "  `train.seed`), not single runs: raw snapshots swing by up to 27 SRA points, and two runs of one",
        "  setting differ by more than the bar.",
        "* The SRA and the coupling are lost in the progressive rounds, and no match-stage term tried here",
        "  (bones, speed, style) gives the SRA back.  Next: rounds that keep the distribution (e.g. each",
        "  round trained with the match stage's score against the previous student's own samples, not a",
        "  regression on its two DDIM steps), or a consistency-style stage straight from the teacher.",
        "* At the paper size the latency line holds with `--precision int8` (`../latency/README.md`); the",
        "  quality line is the open one.",
    ]
    (d / "README.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
