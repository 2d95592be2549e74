"""Write docs/MODEL_CARD.md from the JSON that produced its numbers (nothing in it is typed by hand).

    .venv/bin/python scripts/model_card.py [--docs docs]

Reads: src/cospeech/assets/models/models.json (the shipped models), docs/shipped/world.json (the
training world's summary), docs/shipped/curves.json (bench/learning_curves.py on the validation
people), docs/shipped/smoothing.json (scripts/choose_smoothing.py: σ of the temporal smoothing on the
validation people), docs/shipped/quality.json (cospeech bench --model ... --json: the samplers on the validation
people), docs/shipped/eval_seed<N>/metrics.json (cospeech demo --seed N: the shipped models on the
unseen test people of world N).  Missing inputs are left out with a note.
"""
import argparse
import json
import sys
from pathlib import Path

import numpy as np

from cospeech import pretrained


def mean(x):
    return None if not x else float(np.mean(x))


def sd(x):
    return None if not x or len(x) < 2 else float(np.std(x, ddof=1))


def pct(x, s=None):
    if x is None:
        return "—"
    return f"{100 * x:.1f}" + (f" ± {100 * s:.1f}" if s is not None else "")


def num(x, fmt=".3g"):
    return "—" if x is None else format(x, fmt)


def table(header, rows):
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return out


def models_section(man):
    rows = []
    for name in pretrained.NAMES:
        e = man["models"].get(name)
        if not e:
            continue
        t = e.get("training") or {}
        size = (pretrained.root() / e["file"]).stat().st_size / 1e6
        rows.append([f"`{name}`", e["kind"], f"{e['parameters']:,}", f"{size:.1f}", num(t.get("steps"), "d")
                     if t.get("steps") is not None else "—", num(t.get("wall_hours"), ".2f"), e["description"]])
    own = sum(man["models"][n]["parameters"] for n in man["models"] if n != "model")
    own += man["models"]["model"]["parameters"] - man["models"]["prior"]["parameters"]
    return ["## The models", "",
            *table(["name", "kind", "parameters", "MB", "optimizer steps", "wall hours", "what"], rows), "",
            f"{own:,} distinct parameters in all (`model` holds the prior). Recipe: `{man.get('recipe')}`; "
            f"training world: preset `{man['world']['preset']}`, seed {man['world']['seed']}, world version "
            f"{man['world']['version']}, population version {man.get('population')}. Wall hours are on the "
            "2-core CPU that trained them (threads per run: scripts/train_shipped.sh and the run's log, docs/shipped/manifest.log).", ""]


def world_section(w):
    rows = [[k, v["speakers"], v["clips"], f"{60 * v['hours']:.1f}"] for k, v in w["splits"].items()]
    return ["## Training data", "", "The synthetic co-speech world (`cospeech world make --preset demo --seed 0`); "
            "the models never saw the `val` or `test` people, and only the final evaluation reads `test`.", "",
            *table(["split", "people", "clips", "minutes"], rows), ""]


def smoothing_note(rows) -> str:
    """The temporal smoothing the rows were generated with (rows from before it existed had none)."""
    sig = sorted({r.get("smooth", 0.0) for r in rows}, key=str)
    return ("no temporal smoothing (measured before it existed)" if sig == [0.0] else
            "temporal smoothing " + ", ".join(f"σ {x:g} frames" if isinstance(x, (int, float)) else
                                              "matched to each person's enrolled jitter" for x in sig))


def curves_section(c):
    rows_all = [r for rows in c["curves"].values() for r in rows]
    seeds = sorted({len(r.get("seeds") or [0]) for r in rows_all})
    weights = {name: sorted({r.get("weights") or "run" for r in rows}) for name, rows in c["curves"].items()}
    out = ["## Learning curves (validation people)", "", "![learning curves](shipped/curves.png)", "",
           "Each snapshot scored on the 7 `val` mocap people (12 s of speech each, the default sampler, "
           f"{'/'.join(map(str, seeds))} seed(s)); "
           f"their real motion: arm amplitude {c['real']['arm_amplitude']:.4f}, speed {c['real']['speed']:.3f}, "
           f"jitter {pct(c['real']['jitter'])} %, speech–speed r {c['real']['coupling_r']:.2f}. Priors are scored "
           f"alone (audio guidance), refinement snapshots as ours (enrolled style), every row at g_a "
           f"{_row_g(c, 'g_a')} and refinement rows at g_s {_row_g(c, 'g_s', styled=True)}. Weights per run: "
           + "; ".join(f"{n}: {', '.join(w)}" for n, w in weights.items())
           + " (an EMA run saves its averaged weights as its snapshots and keeps the raw ones beside them; "
           "the shipped prior is a raw snapshot, the shipped refinement its EMA weights). Generated with "
           + smoothing_note(rows_all) + ".", ""]
    for name, rows in c["curves"].items():
        out += [f"**{name}**", "", *table(
            ["step", "weights", "hours", "val loss", "arm amp. / real", "speed / real", "jitter %", "speech r / real",
             "FGD", "SRA %"],
            [[r["step"], r.get("weights") or "—", num(r.get("hours"), ".2f"), num(r.get("val_loss"), ".4f"), num(r["arm_amplitude_ratio"], ".2f"),
              num(r["speed_ratio"], ".2f"), pct(r["jitter"]), num(r.get("coupling_r_ratio"), ".2f"), num(r.get("fgd")),
              pct(r.get("sra"))] for r in rows]), ""]
    return out


def _row_g(c, key, styled=False):
    vals = sorted({r.get(key) for rows in c["curves"].values() for r in rows
                   if r.get(key) is not None and (not styled or r.get("kind") == "personalized")})
    return "/".join(f"{v:g}" for v in vals) or "—"


def _op_table(op, curves, real):
    rows = []
    for a in sorted(curves):
        c = curves[a]
        for g, r in [("0 (prior)", c["prior"])] + sorted(c["points"].items(), key=lambda kv: float(kv[0])):
            chosen = a == op.get("g_a", a) and g == f"{op['g_s']:g}"
            amp = num(mean(r["arm_amplitude"]) / real["arm_amplitude"], ".2f") if real and "arm_amplitude" in r else "—"
            spd = num(mean(r["speed"]) / real["speed"], ".2f") if real and "speed" in r else "—"
            cpl = num(mean(r["speech_r"]) / real["speech_r"], ".2f") if "speech_r" in real and "speech_r" in r else "—"
            rows.append([f"{a:g}", g, pct(mean(r["sra"])), pct(mean(r.get("robot_sra"))), num(mean(r["fgd"])),
                         amp, spd, cpl, "**chosen**" if chosen else ""])
    return table(["g_a", "g_s", "SRA %", "robot SRA %", "FGD", "arm amp. / real", "speed / real", "speech r / real",
                  ""], rows)


def operating_point_section(op):
    """The (g_a, g_s) search of `cospeech tune-guidance` on the validation people (the shipped model's record)."""
    curves = {op.get("g_a", op["settings"].get("g_a")): op["curve"]}
    curves.update({float(a): c for a, c in (op.get("other_curves") or {}).items()})
    worlds = op.get("worlds") or {}
    st = op["settings"]
    rule = ("the highest mean of human and robot SRA among the points whose FGD is at most their prior's"
            + (f" and whose arm amplitude and speed are within ±{100 * st['scale_tolerance']:.0f} % of the real "
               "motion's" if st.get("scale_tolerance") else "")
            + (f" and whose speech-motion r is at least {st['coupling_floor']:g} x the real motion's"
               if st.get("coupling_floor") else "")
            + (" -- in every world (a bound no point meets everywhere: in the most worlds), the SRA being "
               "the mean over the worlds" if worlds else "") + ".")
    who = f"the {len(op['speakers'])} `val` mocap people"
    if worlds:
        who += " of the training world and " + ", ".join(
            f"the {len(w['speakers'])} of `{Path(name).name}`" for name, w in worlds.items())
    span = f", {st['max_eval_seconds']:g} s of speech each" if st.get("max_eval_seconds") else ""
    out = ["## Operating point (validation people)", "",
           f"`cospeech tune-guidance` on {who} ({st['seeds']} seeds, {st['sampler']}-{st['steps']}{span}): "
           f"g_a = {op.get('g_a', st.get('g_a')):g} (was {op.get('previous_g_a', st.get('g_a')):g}), "
           f"g_s = {op['g_s']:g} (was {op['previous_g_s']:g}). Rule: " + rule, ""]
    if worlds:
        out += ["Training world (`val` people):", ""]
    out += [*_op_table(op, curves, op["curve"].get("real") or {}), ""]
    for name, w in worlds.items():
        wc = {float(a): c for a, c in w["curves"].items()}
        out += [f"World `{Path(name).name}` (`val` people):", "",
                *_op_table(op, wc, next(iter(wc.values())).get("real") or {}), ""]
    return out


def smoothing_section(sm):
    """The choice of the temporal smoothing σ on the validation people (scripts/choose_smoothing.py).

    ``sm``: the script's record, one cell per world per σ (a record of one world, from before
    session 18, has its cells at the top of each row)."""
    rows = []
    for r in sm["rows"]:
        cells = r.get("worlds") or {sm.get("world", "world"): r}
        for i, (name, c) in enumerate(cells.items()):
            o, p = c["ours"], c["prior"]
            rows.append([f"{r['smooth']:g}" if i == 0 else "", f"`{Path(name).name}`",
                         num(o["arm_amplitude_ratio"], ".3f"), num(o["speed_ratio"], ".3f"),
                         num(o["jitter_ratio"], ".2f"), num(o["coupling_r_ratio"], ".3f"), num(o["fgd"]),
                         pct(o["sra"]), num(p["jitter_ratio"], ".2f"), num(p["fgd"]), f"{c['margin']:+.3f}",
                         ("**chosen**" if r["smooth"] == sm["chosen"] else "") if i == 0 else ""])
    bars = ", ".join(f"{k.removesuffix('_ratio').replace('_', ' ')} {'≥' if how == 'min' else '≤'} {b:g} × real"
                     for k, b, how in sm["bars"])
    n = len(sm.get("worlds") or [sm.get("world")])
    return ["## Temporal smoothing (validation people)", "",
            f"A sampled window is smoothed in time with a Gaussian of σ frames before the cross-fade; the fixed σ "
            f"(`cospeech.config.DEFAULT_SMOOTH`, `--smooth SIGMA`) is the default where nothing is known of the "
            f"person's own jitter (the prior, a raw embedding; a person's style: the matched smoothing below). "
            f"`scripts/choose_smoothing.py` on the "
            f"`{sm['split']}` {sm['domain']} people of {n} world(s) ({sm['seeds']} seeds, the shipped model at "
            f"its g_a and g_s, and the shipped prior): ratios to their real motion. Rule: the largest smallest "
            f"relative margin to the bars on ours ({bars}), over every bar and every world.", "",
            *table(["σ", "world", "arm amp. ×", "speed ×", "jitter ×", "speech r ×", "FGD", "SRA %",
                    "prior jitter ×", "prior FGD", "margin", ""], rows), ""]


def matched_smoothing_section(rec):
    """The choice of c of the matched smoothing on the validation people (scripts/choose_matched_smoothing.py)."""
    def rows_of(r, seeds, mark="", who=""):
        label = who + (f"c {r['jitter_factor']:g}" if r["jitter_factor"] else f"fixed σ {r['smooth']:g}")
        return [[f"{label}" if i == 0 else "", str(seeds) if i == 0 else "", f"`{Path(name).name}`",
                 num(c["arm_amplitude_ratio"], ".3f"), num(c["speed_ratio"], ".3f"), num(c["jitter_ratio"], ".2f"),
                 num(c["coupling_r_ratio"], ".3f"), num(c["fgd"]), pct(c["sra"]), f"{c['margin']:+.3f}",
                 mark if i == 0 else ""] for i, (name, c) in enumerate(r["worlds"].items())]

    rows = rows_of(rec["fixed"], rec["seeds"])
    for r in rec["rows"]:
        rows += rows_of(r, rec["seeds"], "**chosen**" if r["jitter_factor"] == rec["chosen"] else "")
    conf, st = rec.get("confirm"), rec.get("student")
    if conf:
        rows += rows_of(conf["fixed"], conf["seeds"]) + rows_of(conf["chosen"], conf["seeds"], "confirmed"
                                                                if conf["holds"] else "not confirmed")
    if st:
        rows += rows_of(st["fixed"], st["seeds"], who="student, ") + rows_of(st["chosen"], st["seeds"], who="student, ")
    grid = ", ".join(f"{g:g}" for g in rec["grid"])
    chosen = (f"c = {rec['chosen']:g} (`cospeech.config.JITTER_MATCH_FACTOR`): smallest margin "
              f"{next(r for r in rec['rows'] if r['jitter_factor'] == rec['chosen'])['margin']:+.3f} against the "
              f"fixed σ's {rec['fixed']['margin']:+.3f}" + (f"; at {conf['seeds']} seeds {conf['chosen']['margin']:+.3f} "
                                                             f"against {conf['fixed']['margin']:+.3f}" if conf else "")
              if rec["chosen"] is not None else "no c beats the fixed σ: the fixed σ stays")
    return ["## Matched smoothing (validation people)", "",
            "The default smoothing of a person's generated windows (`--smooth match`): each window gets the "
            f"smallest σ of ({grid}) frames whose jitter share (Hann-tapered window) is at most c × the jitter "
            "share of the person's enrollment motion (the style file's `jitter`; `cospeech.generation.smoothing`). "
            f"Without it (the prior, a raw embedding) the fixed σ {rec['fixed_smooth']:g} above. "
            f"`scripts/choose_matched_smoothing.py` on the `{rec['split']}` {rec['domain']} people of "
            f"{len(rec['worlds'])} worlds (the shipped model at its g_a and g_s): ratios to their real motion. "
            f"Rule, written down before this grid ran (the window estimate and the σ grid had been picked on a first "
            f"scratch look at the same validation people): {rec['rule']}. Chosen: {chosen}."
            + (f" The shipped `student` (the default generator; 4 distilled steps) smooths alike; measured at the "
               f"fixed σ and at the chosen c (not chosen from): smallest margin {st['fixed']['margin']:+.3f} and "
               f"{st['chosen']['margin']:+.3f}." if st else ""), "",
            *table(["smoothing", "seeds", "world", "arm amp. ×", "speed ×", "jitter ×", "speech r ×", "FGD", "SRA %",
                    "margin", ""], rows), ""]


#: issue #18's bar on the test people, per world: (label, test(row) -> bool)
def bar_rows(metrics_by_seed):
    rows = []
    for seed, m in metrics_by_seed:
        mc, st, rb, tts = m["main"]["mocap"], m["stats"], m.get("robot", {}), m["main"].get("tts", {})
        real, ours, chance = st["real"], st["ours"], mc["chance"]
        checks = [
            ("arm amp. ≥ 0.75 × real", ours["arm_amplitude"] / real["arm_amplitude"] >= 0.75),
            ("speed within ±25 %", abs(ours["speed"] / real["speed"] - 1) <= 0.25),
            ("jitter ≤ 2 × real", ours["jitter"] <= 2 * real["jitter"]),
            ("FGD ours ≤ prior", mean(mc["ours"]["fgd"]) <= mean(mc["prior"]["fgd"])),
            ("speech r ≥ 0.7 × real", ours.get("speech_r", 0) >= 0.7 * real.get("speech_r", 0)),
            ("ours − prior ≥ 30", mean(mc["ours"]["sra"]) - mean(mc["prior"]["sra"]) >= 0.30),
            ("wrong ≤ chance + 5", mean(mc["wrong"]["sra"]) <= chance + 0.05),
            ("owner ≥ 60 %", mean(mc["wrong"]["owner"]) >= 0.60),
            ("TTS ≥ chance + 30", tts and mean(tts["ours"]["sra"]) >= chance + 0.30),
            ("robot ours − prior ≥ 20", rb and mean(rb["ours"]["sra"]) - mean(rb["prior"]["sra"]) >= 0.20),
            ("ceiling > ours", mean(mc["ceiling"]["sra"]) > mean(mc["ours"]["sra"])),
        ]
        if "demo" in m:  # (an `evaluate` run has no demo time)
            checks.append(("demo ≤ 6 min", m["demo"]["seconds"] <= 360 if clean_timing(m["demo"].get("timing"))
                           else None))
        rows.append((seed, checks))
    return rows


def bar_section(metrics_by_seed):
    rows = bar_rows(metrics_by_seed)
    labels = [c[0] for c in rows[0][1]]
    return ["## The bar of issue #18 (test people)", "",
            "Each line of the issue's bar on each world's unseen mocap people (the numbers are in the table above; "
            "the demo time is that run's, under the conditions stated there).", "",
            *table(["check", *[f"world {seed}" for seed, _ in rows]],
                   [[lab, *[MARK[dict(ch)[lab]] for _, ch in rows]] for lab in labels]),
            "", "— : not a fresh-machine timing (other jobs shared the CPUs, or the conditions were not recorded).", ""]


def bar_change_section(pairs):
    """The bar of issue #18 before (the fixed σ, ``docs/shipped/fixed_smoothing/``) and after matched smoothing:
    ``pairs``: [(label, old metrics by seed, new metrics by seed)], the same worlds."""
    out = ["## The bar with the fixed smoothing, and with matched smoothing (test people)", "",
           "The same shipped models, people, speech and seeds, measured before matched smoothing existed (every "
           "window at the fixed σ; the records in `docs/shipped/fixed_smoothing/`) and with it (the tables above). "
           "A mark is fixed σ → matched; only the lines that changed are listed. The choice of matched smoothing "
           "and of its c was made on validation people before this run (section \"Matched smoothing\").", ""]
    for label, old, new in pairs:
        o, n = dict(bar_rows(old)), dict(bar_rows(new))
        worlds = [seed for seed, _ in bar_rows(new)]
        labels = [c[0] for c in bar_rows(new)[0][1] if c[0] != "demo ≤ 6 min"]
        rows = [[lab, *[f"{MARK[dict(o[w])[lab]]} → {MARK[dict(n[w])[lab]]}" for w in worlds]] for lab in labels
                if any(dict(o[w])[lab] != dict(n[w])[lab] for w in worlds)]
        jit = [f"world {seed} {100 * mo['stats']['ours']['jitter']:.1f} → {100 * mn['stats']['ours']['jitter']:.1f} % "
               f"(real {100 * mn['stats']['real']['jitter']:.1f})" for (seed, mo), (_, mn) in zip(old, new)]
        out += [f"{label}: jitter share of ours " + "; ".join(jit) + ".", ""]
        out += [*table(["check", *[f"world {w}" for w in worlds]], rows), ""] if rows else ["No line changed.", ""]
    return out


#: a check's mark: passed, failed, not measurable from that run
MARK = {True: "✓", False: "✗", None: "—"}


def quality_section(q):
    rows = []
    for r in q["quality"]:
        b = r.get("bar") or {}
        rows.append([f"{r['sampler']}-{r['steps']}" + (f" η={r['eta']:g}" if r.get("eta") else "")
                     + (f" {r['precision']}" if r.get("precision", "fp32") != "fp32" else ""),
                     num(r["fgd"]), pct(r["sra"]), num(r["speed"], ".3f"), num(r["arm_amplitude"], ".4f"),
                     pct(r["jitter"]), num(r["s_per_window"] * 1000, ".0f"),
                     "reference" if r.get("reference") else ("meets" if b.get("passes") else "misses")])
    real = q.get("quality_real") or {}
    return ["## Samplers (validation people)", "",
            "`cospeech bench --model RUNS --data WORLD` on the `val` mocap people: every setting generates the same "
            "speech with the same seeds. The bar is two-sided against DDPM-500: FGD, speed and arm amplitude "
            "within 10 %, SRA within 3 points. Generated with " + smoothing_note(q["quality"]) + ".", "",
            *table(["setting", "FGD", "SRA %", "speed", "arm amp.", "jitter %", "ms / window", "bar"], rows), "",
            f"Real motion of the same people: speed {num(real.get('speed'), '.3f')}, arm amplitude "
            f"{num(real.get('arm_amplitude'), '.4f')}, jitter {pct(real.get('jitter'))} %, SRA ceiling "
            f"{pct(real.get('sra'))} %.", ""]


def eval_rows(metrics_by_seed):
    rows = []
    for seed, m in metrics_by_seed:
        mc, st, rb = m["main"]["mocap"], m["stats"], m.get("robot", {})
        tts = m["main"].get("tts", {})
        real = st["real"]
        rows.append([seed, pct(mc["chance"]), pct(mean(mc["ceiling"]["sra"])),
                     pct(mean(mc["prior"]["sra"]), sd(mc["prior"]["sra"])), pct(mean(mc["ours"]["sra"]), sd(mc["ours"]["sra"])),
                     pct(mean(mc["wrong"]["sra"])), pct(mean(mc["wrong"]["owner"])),
                     f"{num(mean(mc['ours']['fgd']))} / {num(mean(mc['prior']['fgd']))}",
                     pct(mean(tts.get("ours", {}).get("sra"))),
                     f"{pct(mean(rb.get('ours', {}).get('sra')))} / {pct(mean(rb.get('prior', {}).get('sra')))}",
                     num(st["ours"]["arm_amplitude"] / real["arm_amplitude"], ".2f"),
                     num(st["ours"]["speed"] / real["speed"], ".2f"),
                     f"{pct(st['ours']['jitter'])} / {pct(real['jitter'])}",
                     f"{num(st['ours'].get('speech_r'), '.2f')}{r_interval(st['ours'])} / "
                     f"{num(real.get('speech_r'), '.2f')}{r_interval(real)}"])
    return rows


def r_interval(stats) -> str:
    """`` [lo, hi]``: the 95 % interval of a condition's speech r, where the evaluation recorded it."""
    ci = stats.get("speech_r_ci95")
    return f" [{ci[0]:.2f}, {ci[1]:.2f}]" if ci and all(c == c for c in ci) else ""


def clean_timing(t) -> bool:
    """Whether a demo's wall time was taken with the CPUs to itself (its timing conditions say so)."""
    loads = [x for x in ((t or {}).get("load_at_start"), (t or {}).get("load_at_end")) if x is not None]
    return bool(t) and bool(loads) and max(loads) <= t["torch_threads"] + 0.5


def timing_note(t):
    """The conditions of a demo's wall time, from its metrics (older runs did not record them)."""
    if not t:
        return "conditions not recorded"
    loads = [x for x in (t.get("load_at_start"), t.get("load_at_end")) if x is not None]
    load = f", 1-min load up to {max(loads):g}" if loads else ""
    return (f"{t['torch_threads']} torch thread(s) on {t['cpus']} CPUs{load}"
            + ("" if clean_timing(t) else ": other jobs shared the CPUs, so this is not the fresh-machine figure"))


def eval_smoothing(metrics_by_seed) -> str:
    """How the evaluated windows were smoothed (from the metrics' config)."""
    cfgs = {(m["config"].get("smooth", 0.0), m["config"].get("jitter_factor")) for _, m in metrics_by_seed}
    if len(cfgs) != 1:
        return "smoothing differing between the worlds"
    smooth, c = cfgs.pop()
    if smooth == "match":
        return (f"each person's windows smoothed to their enrolled jitter (matched smoothing, c {c:g}), the prior's "
                "with the fixed σ")
    return f"every window smoothed with a fixed σ {smooth:g}" if smooth else "no temporal smoothing"


def eval_section(metrics_by_seed):
    return ["## Test metrics (unseen people, shipped models, not retrained)", "",
            "`cospeech demo --seed N`: the 7 unseen mocap people of world N (12 s of speech each, 5 seeds, the "
            f"default sampler, the model's tuned g_a and g_s; {eval_smoothing(metrics_by_seed)}). SRA in %, mean ± "
            "s.d. over seeds; FGD ours / prior; robot: NAO-space SRA ours / prior; motion ratios to the same "
            "people's real motion; speech r with its 95 % interval in brackets (a bootstrap that resamples whole "
            "sequences: 7 people with 12 one-second windows each leave r uncertain by about ±0.2).", "",
            *table(EVAL_HEADER, eval_rows(metrics_by_seed)), "",
            "Wall time of each `cospeech demo --seed N` (world, enrollment, videos, 5-seed evaluation): "
            + "; ".join(f"world {seed} {m['demo']['seconds']:.0f} s ({timing_note(m['demo'].get('timing'))})"
                        for seed, m in metrics_by_seed) + ".", ""]


EVAL_HEADER = ["world", "chance", "ceiling", "prior", "ours", "wrong", "owner", "FGD", "TTS ours", "robot",
               "arm amp. ×", "speed ×", "jitter % ours / real", "speech r ours / real"]


def student_eval_section(metrics_by_seed):
    """The shipped student (the default generator) on the test people: a final evaluation, reported only."""
    rows = bar_rows(metrics_by_seed)
    labels = [c[0] for c in rows[0][1]]
    secs = "; ".join(f"world {seed} {m['elapsed_s']:.0f} s" for seed, m in metrics_by_seed if "elapsed_s" in m)
    return ["## Test metrics of the default generator, the shipped `student` (unseen people)", "",
            "`cospeech evaluate --model student --seeds 5 --max-eval-seconds 12 --only main,tts,sweep,robot` on the "
            "same people, speech and seeds as the tables above. Ours, wrong and TTS come from the student (4 steps, "
            "one forward each); the prior condition is the student with the null style (its distilled audio-only "
            "guidance), everything with the `distilled` sampler. This is a final evaluation only: the student was "
            "chosen on validation people before it ran, nothing was chosen from it, and the tables above (the "
            "teacher at the evaluation sampler) stay the record of issue #18.", "",
            *table(EVAL_HEADER, eval_rows(metrics_by_seed)), "",
            *table(["check", *[f"world {seed}" for seed, _ in rows]],
                   [[lab, *[MARK[dict(ch)[lab]] for _, ch in rows]] for lab in labels]), "",
            *([f"Evaluation wall time (2 torch threads): {secs}.", ""] if secs else [])]


RETRAIN_LABELS = {"arm_amplitude_x": "arm amplitude × real", "speed_x": "speed × real", "jitter_x": "jitter × real",
                  "coupling_r_x": "speech r × real", "fgd": "FGD", "sra": "SRA %", "robot_sra": "robot SRA %"}


def _points_of(rt) -> str:
    """" Operating points: shipped (g_a, g_s), retrained (g_a, g_s)." from the per-seed rows (or "")."""
    runs = rt.get("runs") or {}
    pts = {n: (r[0]["g_a"], r[0]["g_s"]) for n, r in runs.items() if r and "g_a" in r[0]}
    return (" Operating points (each chosen by its own tune-guidance, with its own evaluators): "
            + ", ".join(f"{n} g_a {a:g}, g_s {g:g}" for n, (a, g) in pts.items()) + ".") if pts else ""


def _before_ceiling(rt) -> list[str]:
    """The session-18 reproduction, whose tune-guidance had no jitter ceiling (docs/shipped/
    retrain_without_jitter_ceiling.json), where it differs from ``rt``'s: what it chose and missed."""
    path = Path(DOCS, "shipped", "retrain_without_jitter_ceiling.json")
    if not path.is_file():
        return []
    old = json.loads(path.read_text())
    pt = old["runs"]["retrained"][0]
    missed = [RETRAIN_LABELS[k] + f" {v['retrained'][0]:.3f} against {v['shipped'][0]:.3f} ± {v['shipped'][1]:.3f}"
              for k, v in old["metrics"].items() if not v["reproduced"]]
    return [f"Without the jitter ceiling (the tuning options of sessions 18–23, `{path.name}`), the retrained "
            f"models' `tune-guidance` chose g_a {pt['g_a']:g}, g_s {pt['g_s']:g}, and at that point "
            + ("; ".join(missed) + " was not reproduced" if missed else "every metric was reproduced")
            + ". The retrained runs are the same; only the choice of their operating point changed.", ""]


def retrain_section(rt):
    """`demo --retrain` against the shipped models on the validation people (scripts/compare_retrain.py)."""
    def cell(k, m):
        f = (lambda v: f"{100 * v:.1f}") if k in ("sra", "robot_sra") else (lambda v: f"{v:.3f}")
        return f"{f(m[0])} ± {f(m[1])}"

    at = (rt.get("at_shipped_point") or {}).get("metrics") or {}
    own = (rt.get("runs") or {}).get("retrained") or [{}]
    same_point = bool(at) and (own[0].get("g_a"), own[0].get("g_s")) == (rt["at_shipped_point"]["g_a"],
                                                                         rt["at_shipped_point"]["g_s"])
    if same_point:  # its own point is the shipped one: the extra columns would repeat the first
        at = {}
    mark = lambda v: "✓" if v["reproduced"] else "✗"  # noqa: E731
    rows = [[RETRAIN_LABELS[k], cell(k, v["shipped"]), cell(k, v["retrained"]), mark(v)]
            + ([cell(k, at[k]["retrained"]), mark(at[k])] if at else []) for k, v in rt["metrics"].items()]
    c = rt["ceilings"]
    rows += [["judge ceiling (human / robot) %", f"{100 * c['shipped']['human']:.1f} / {100 * c['shipped']['robot']:.1f}",
              f"{100 * c['retrained']['human']:.1f} / {100 * c['retrained']['robot']:.1f}", ""] + (["", ""] if at else [])]
    head = ["metric", "shipped", "retrained", "reproduced"]
    if at:
        p = rt["at_shipped_point"]
        head += [f"retrained at the shipped g_a {p['g_a']:g}, g_s {p['g_s']:g}", "reproduced"]
    t = rt.get("training_time") or {}
    wall = sum(v["wall_s"] for v in t.values() if v) / 3600
    est = sum(v["median_rate_s"] for v in t.values() if v) / 3600
    runs = ", ".join(f"{n} {v['steps']} steps {v['median_rate_s'] / 60:.0f} min" for n, v in t.items() if v)
    return ["## Reproduction: `cospeech demo --retrain` (validation people)", "",
            f"The shipped recipe trained again from scratch on the default world, then both model sets generate for "
            f"the {rt['domain']} people of split `{rt['split']}` ({rt['seeds']} seeds, each set at its own g_a and "
            f"g_s; {smoothing_note([r for rows in rt['runs'].values() for r in rows])}), measured with the shipped "
            f"FGD autoencoder and judges. Mean ± s.d. over seeds; {rt['rule']}." + _points_of(rt), "",
            *table(head, rows), "",
            *(["The last two columns: the retrained model at the shipped operating point, i.e. the training alone, "
               "without the operating point its own evaluators chose.", ""] if at else []),
            *(["The retrained models' own `tune-guidance` chose the shipped operating point, so the retrained "
               "column is both the whole recipe and the training alone.", ""] if same_point else []),
            *_before_ceiling(rt),
            f"Training time of the retrained runs ({rt.get('conditions') or 'conditions not recorded'}): {est:.2f} h at their median step rate ({runs}); "
            f"{wall:.2f} h of wall time, which includes pauses and other jobs on the same cores. The guidance "
            "choice (tune-guidance) comes on top" + (f": {rt['tune_guidance_s'] / 60:.0f} min." if rt.get("tune_guidance_s")
                                                     else "."), ""]


def span(values, unit, fmt=".2f") -> str:
    """``lo–hi unit`` of a list of numbers (one number: itself)."""
    lo, hi = min(values), max(values)
    return f"{lo:{fmt}}{unit}" if f"{lo:{fmt}}" == f"{hi:{fmt}}" else f"{lo:{fmt}}–{hi:{fmt}}{unit}"


def _vs(r, k):
    """Ours' per-person correlation with the real motion, and the enrollment clip's where recorded."""
    own = num(r["ours"][f"{k}_corr"], ".2f")
    return own if "enrollment" not in r else f"{own} (enrollment clip {num(r['enrollment'][f'{k}_corr'], '.2f')})"


def _pooled_line(p):
    o, e = p["ours"], p["enrollment"]
    return [f"Over all {p['people']} people: ours' per-person amplitude, speed and jitter correlate with the real "
            f"ones at {o['amp_corr']:.2f}, {o['speed_corr']:.2f} and {o['jitter_corr']:.2f}; the enrollment clip's "
            f"own at {e['amp_corr']:.2f}, {e['speed_corr']:.2f} and {e['jitter_corr']:.2f}. "
            + ("The enrollment clip tells how lively a person is; the generated motion keeps "
               + ("little" if o["speed_corr"] < 0.5 * e["speed_corr"] else "most") + " of it (speed)."), ""]


def diagnostics_section(dg):
    """Speech coupling within person and the robot judge's posture share (scripts/val_diagnostics.py)."""
    rows = []
    for r in dg["rows"]:
        o, pr, re_ = r["ours"], r["prior"], r["real"]
        rows.append([Path(r["world"]).name, str(r["people"]),
                     f"{num(re_['r'], '.2f')} / {num(o['r'], '.2f')} / {num(pr['r'], '.2f')}",
                     f"{num(re_['r_within'], '.2f')} / {num(o['r_within'], '.2f')} / {num(pr['r_within'], '.2f')}",
                     f"{num(re_['pause_ratio'], '.2f')} / {num(o['pause_ratio'], '.2f')} / {num(pr['pause_ratio'], '.2f')}",
                     pct(r["robot_ceiling"]), pct(o["robot_sra"]), pct(o["robot_sra_real_pose"]),
                     " / ".join(pct(r[k]) for k in sorted(k for k in r if k.startswith("robot_real_x")))])
    return ["## Diagnostics (validation people)", "",
            f"`scripts/val_diagnostics.py` on the `{dg['domain']}` people of split `{dg['split']}` of each world "
            f"({dg['seeds']} seeds, {dg['sampler']}; the shipped models, not retrained). Speech coupling "
            "(real / ours / prior): the pooled r of 1-s arm speed against speech RMS, the same r within person "
            "(each sequence standardised on its own: does a person move more when they speak more?), and the "
            "pause / speech speed ratio. Robot space: the NAO-judge SRA of the real motion (ceiling), of ours, "
            "of ours with each person's generated mean pose replaced by their real mean pose, and of the real "
            "motion with its movement scaled ×0.6 / ×0.8 about its mean pose.", "",
            *table(["world", "people", "pooled r", "r within person", "pause ratio", "robot ceiling",
                    "robot ours", "ours, real pose", "real ×0.6 / ×0.8"], rows), "",
            "Per-person tracking of ours (across each world's people; seed means; in brackets the same "
            "correlation for each person's enrollment clip, which is all the method sees of them): does a person "
            "with more / faster / smoother real motion get more / faster / smoother generated motion, and does their arm "
            "posture carry over (slope 1: fully, 0: everyone the same; error against the spread of the real "
            "postures)?", "",
            *table(["world", "amplitude corr", "speed corr", "jitter corr", "posture slope", "posture error / spread"],
                   [[Path(r["world"]).name, *(_vs(r, k) for k in ("amp", "speed", "jitter")),
                     num(r["ours"]["pose_slope"], ".2f"),
                     f"{num(r['ours']['pose_error'], '.2f')} / {num(r['ours']['pose_spread'], '.2f')}"]
                    for r in dg["rows"]]), "",
            *(_pooled_line(dg["pooled"]) if dg.get("pooled") else []),
            "Reading: within a person, ours' r is " + span([r["ours"]["r_within"] / r["real"]["r_within"]
                                                               for r in dg["rows"]], "×") + " the real motion's "
            "(pooled: " + span([r["ours"]["r"] / r["real"]["r"] for r in dg["rows"]], "×") + "); the real pose "
            "lifts ours' robot SRA by " + span([100 * (r["ours"]["robot_sra_real_pose"] - r["ours"]["robot_sra"])
                                                for r in dg["rows"]], " points", ".0f") + ", while the real "
            "movement at ×0.8 keeps " + span([r["robot_real_x0.8"] / r["robot_ceiling"] for r in dg["rows"]], "×",
                                              ".2f") + " of the ceiling; ours' posture error is " + span([r["ours"]["pose_error"] / r["ours"]["pose_spread"]
                                                          for r in dg["rows"]], "×") + " the spread of the real postures "
            "(above 1: it is wrong by more than the people differ), and a person's real jitter share correlates "
            "with ours' at " + span([r["ours"]["jitter_corr"] for r in dg["rows"]], "") + ".", ""]


def worlds_section(opw):
    """How the (g_a, g_s) choice moves with the validation population (scripts/operating_point_worlds.py)."""
    def point(r, g_a, g_s):
        return next(p for p in r["points"] if (p["g_a"], p["g_s"]) == (g_a, g_s))

    def spread(p, k):
        return f"{min(p['ratios'][k]):.2f}–{max(p['ratios'][k]):.2f}"

    rows = []
    for label, r in opw.items():
        n = len(r["worlds"])
        bounds = ("fgd", "scale", "coupling", "jitter")
        everywhere = [p for p in r["points"] if all(p[k] == n for k in bounds if k in p)]
        ch = point(r, r["chosen"]["g_a"], r["chosen"]["g_s"])
        rows.append([label.replace("_", ", ") + " worlds", str(r["people"]), str(r["seeds"]),
                     f"g_a {ch['g_a']:g}, g_s {ch['g_s']:g}",
                     f"{ch['scale']} / {ch['coupling']}" + (f" / {ch['jitter']}" if "jitter" in ch else " / –") + f" of {n}",
                     pct(ch["score"]), spread(ch, "arm_amplitude"), spread(ch, "speed"), spread(ch, "speech_r"),
                     str(len(everywhere)), f"{max(p['scale'] for p in r['points'])} of {n}"])
    out = ["## How the operating point depends on the validation people", "",
           "`cospeech tune-guidance` with the shipped grid and bounds on the `val` people of the 3 tuning worlds "
           "(seeds 0, 1, 2: the shipped record) and of 5 (seeds 0-4), for the shipped models and for the "
           "`demo --retrain` models (each with its own evaluators). Per record: the chosen point; in how many "
           "worlds it is at human scale / follows the speech / stays under the jitter ceiling (a record tuned "
           "with one); its mean score (human and robot SRA); the range "
           "over the worlds of its arm amplitude, speed and speech r as ratios to the real motion's; how many "
           "points of the grid meet every bound in every world; and the most worlds any point is at human "
           "scale in.", "",
           *table(["models, worlds", "people", "seeds", "chosen", "scale / coupling / jitter", "score", "arm amp ×",
                   "speed ×", "speech r ×", "points passing everywhere", "best scale count"], rows), ""]
    ship = {int(k.split("_")[1]): v for k, v in opw.items() if k.startswith("shipped_")}
    if len(ship) >= 2:
        few, many = ship[min(ship)], ship[max(ship)]
        kept = point(many, few["chosen"]["g_a"], few["chosen"]["g_s"])
        moved = point(many, many["chosen"]["g_a"], many["chosen"]["g_s"])
        out += [f"With {max(ship)} worlds, the shipped models' recorded point (g_a {few['chosen']['g_a']:g}, "
                f"g_s {few['chosen']['g_s']:g}) is at human scale in {kept['scale']} of {len(many['worlds'])} worlds "
                f"(arm amplitude {spread(kept, 'arm_amplitude')}×, speed {spread(kept, 'speed')}×); the rule's "
                f"choice there, (g_a {many['chosen']['g_a']:g}, g_s {many['chosen']['g_s']:g}), is in "
                f"{moved['scale']} (arm amplitude {spread(moved, 'arm_amplitude')}×, speed "
                f"{spread(moved, 'speed')}×). The "
                "shipped point was not re-chosen: which one wins depends on how a bound missed in some world "
                "is counted, and that was not going to be decided after the test numbers had been read.", ""]
    matched = next((v for k, v in opw.items() if k.startswith("shipped-matched-smoothing_")), None)
    ceiling = next((v for k, v in opw.items() if k.startswith("shipped-jitter-ceiling_")), None)
    if matched and "shipped_3" in opw:
        rec = opw["shipped_3"]["chosen"]
        was, now = point(matched, rec["g_a"], rec["g_s"]), point(matched, matched["chosen"]["g_a"], matched["chosen"]["g_s"])
        out += [f"Under matched smoothing (the package default since session 23; row \"shipped-matched-smoothing\"), "
                f"the same `tune-guidance` on the same {len(matched['worlds'])} worlds chooses (g_a "
                f"{matched['chosen']['g_a']:g}, g_s {matched['chosen']['g_s']:g}): score {pct(now['score'])} against "
                f"{pct(was['score'])} for the shipped (g_a {rec['g_a']:g}, g_s {rec['g_s']:g}), both meeting every "
                f"bound in every world (speech r {spread(now, 'speech_r')}× against {spread(was, 'speech_r')}×). The "
                "shipped point was not moved: it is written in the shipped weights' header, and the student was "
                "distilled and checked at it, so moving it means a new weight release"
                + (". The jitter ceiling below settles it." if ceiling else " (open in issue #18)."), ""]
    if ceiling and matched:
        ch, n = ceiling["chosen"], len(ceiling["worlds"])
        m = matched["chosen"]
        over = point(ceiling, m["g_a"], m["g_s"])
        worst = max(range(n), key=lambda i: over["ratios"]["jitter"][i])
        kept = point(ceiling, ch["g_a"], ch["g_s"])
        out += [f"The rule's bounds had no jitter bar, and issue #18's has one. Since session 24 `tune-guidance` "
                f"takes `--jitter-ceiling ν` (a point's mean jitter share at most ν × the real motion's), and the "
                f"shipped options use ν = 2, the issue's own bar. The same run with it (row "
                f"\"shipped-jitter-ceiling\", matched smoothing, the same {n} worlds, seeds and grid) chooses (g_a "
                f"{ch['g_a']:g}, g_s {ch['g_s']:g}), score {pct(kept['score'])}, under the ceiling in "
                f"{kept['jitter']} of {n} worlds (jitter {spread(kept, 'jitter')}× real): the shipped point. (g_a "
                f"{m['g_a']:g}, g_s {m['g_s']:g}) is over it in "
                f"{'the training world' if worst == 0 else '`' + ceiling['worlds'][worst] + '`'} "
                f"({over['ratios']['jitter'][worst]:.2f}×).", ""]
    return out


def refine_velocity_section(rv):
    """The refinement with an x̂0 velocity term against the shipped one (scripts/compare_refinements.py)."""
    rows = []
    for run, per in rv["metrics"].items():
        for w, m in per.items():
            rows.append([Path(run).name, w] + [f"{100 * m[k][0]:.1f}" if k in ("sra", "robot_sra") else f"{m[k][0]:.3f}"
                                               for k in ("arm_amplitude_x", "speed_x", "jitter_x", "coupling_r_x",
                                                         "fgd", "sra", "robot_sra")])
    (old, base), (_, new) = list(rv["metrics"].items())[:2]
    ratios = ("arm_amplitude_x", "speed_x", "jitter_x", "coupling_r_x")
    dj = max(abs(new[w]["jitter_x"][0] - base[w]["jitter_x"][0]) for w in base)
    dmax = max(abs(new[w][k][0] - base[w][k][0]) for w in base for k in ratios)
    lo_old, lo_new = (min(m[w]["coupling_r_x"][0] for w in m) for m in (base, new))
    return ["## Tried: a velocity term in the refinement (validation people)", "",
            f"`refine.velocity_weight` adds λ_v ‖Δx̂0 − Δx0‖² to the refinement's loss (MDM's velocity term). "
            f"One refinement at λ_v 4 (otherwise the shipped recipe, same prior and encoder) against the shipped "
            f"one (λ_v 0), both at g_a {rv['g_a']:g}, g_s {rv['g_s']:g}, on the `{rv['split']}` people of each "
            f"world, {rv['seeds']} seeds, the shipped instruments. Ratios to the real motion.", "",
            *table(["run", "world", "arm amp ×", "speed ×", "jitter ×", "speech r ×", "FGD", "SRA %", "robot SRA %"],
                   rows), "",
            f"Jitter moves by at most {dj:.2f}× of the real motion's in any world (the largest change of any "
            f"ratio: {dmax:.2f}×), so the jitter of ours does not come from the frame-to-frame errors of x̂0 "
            f"that this term penalises; the lowest speech r is {lo_new:.2f}× with it against {lo_old:.2f}× "
            "without. Not adopted.", ""]


def guidance_lowpass_section(gl):
    """Low-pass guidance against the plain composite guidance, each at its own operating point
    (scripts/guidance_lowpass_report.py; validation people only)."""
    runs = sorted(gl["runs"].values(), key=lambda r: r["sigma"])
    base = next(r for r in runs if r["sigma"] == 0)
    ch = lambda r: f"g_a {r['chosen']['g_a']:g}, g_s {r['chosen']['g_s']:g}"  # noqa: E731
    trow = [[f"{r['sigma']:g}", ch(r), f"{r['at_chosen']['scale']} / {r['at_chosen']['coupling']} / "
             f"{r['at_chosen']['fgd']} of {r['worlds']}", pct(r["at_chosen"]["score"]), f"{r['max_jitter_x']:.2f}",
             "yes" if r["adopt"] else ("reference" if r is base else "no")] for r in runs]
    rows = [[f"{r['sigma']:g}", w] + [f"{m[k][0]:.2f}" for k in ("arm_amplitude_x", "speed_x", "jitter_x",
                                                              "coupling_r_x")]
            + [f"{m['fgd'][0]:.1f}", pct(m["sra"][0]), pct(m["robot_sra"][0])]
            for r in runs for w, m in r["metrics"].items()]
    trade = "; ".join(f"σ {r['sigma']:g}: {100 * (r['at_chosen']['score'] - base['at_chosen']['score']):+.1f} points, "
                      f"largest jitter {r['max_jitter_x']:.2f}×" for r in runs if r["sigma"] > 0)
    verdict = (f"Against the plain guidance ({base['max_jitter_x']:.2f}×): {trade}. "
               + ("Adopted." if any(r["adopt"] for r in runs) else
                  "The filter buys lower jitter with rule score; no σ meets the rule, so it is not adopted "
                  "(the option stays, default 0)."))
    rule = gl["rule"]
    return ["## Tried: low-pass guidance (validation people)", "",
            "`diffusion.guidance_lowpass` σ (`--guidance-lowpass`) filters the guidance's extrapolation terms in "
            "time with a Gaussian of σ frames: ε̂ = ε2 + (g_a − 1) LP_σ(ε1 − ε0) + (g_s − 1) LP_σ(ε2 − ε1). The "
            "scales multiply the branches' differences at every frequency, and at the last, low-noise steps those "
            "differences are mostly frame-to-frame detail. For each σ, `cospeech tune-guidance --guidance-lowpass σ` "
            "chose (g_a, g_s) with the shipped rule and bounds on the validation people of the three tuning worlds "
            "(g_a grid 2.5–4 for σ > 0: the filter lowers the amplitude); then each tuned run generated at its own "
            f"point for the `{gl['split']}` people, {gl['seeds']} seeds, the {gl['instruments']}. Adoption rule, set "
            f"before the tuning ran: a score at most {rule['score_slack_points']:g} point below the plain guidance's "
            f"and the largest jitter ratio over the worlds at least {rule['jitter_gain']:g}× lower.", "",
            *table(["σ (frames)", "chosen", "scale / coupling / FGD", "score %", "largest jitter ×", "adopted"], trow),
            "",
            *table(["σ", "world", "arm amp ×", "speed ×", "jitter ×", "speech r ×", "FGD", "SRA %", "robot SRA %"],
                   rows), "",
            verdict, ""]


def prior_cooldown_section(pc):
    """The prior trained on into a learning-rate cooldown, and the models built on it
    (scripts/prior_cooldown_report.py; validation people only)."""
    prow = []
    for label, per in pc["prior"].items():
        for w, m in per.items():
            prow.append([label, w, f"{m['val_loss']:.4f}"] + [f"{m[k]:.2f}" for k in (
                "arm_amplitude_ratio", "speed_ratio", "jitter_ratio", "coupling_r_ratio", "coupling_r_within_ratio")]
                + [f"{m['fgd']:.1f}"])
    one = next(iter(next(iter(pc["prior"].values())).values()))
    rf = pc["refine"]
    rrow = [[label, w] + [f"{m[k][0]:.2f}" for k in ("arm_amplitude_x", "speed_x", "jitter_x", "coupling_r_x")]
            + [f"{m['fgd'][0]:.1f}", pct(m["sra"][0]), pct(m["robot_sra"][0])]
            for label, per in rf["metrics"].items() for w, m in per.items()]
    trow = []
    for label, t in pc["tuning"].items():
        at, n = t["at_chosen"], t["worlds"]
        rng = {k: f"{min(v):.2f}–{max(v):.2f}" for k, v in at["ratios"].items()}
        trow.append([label, f"g_a {t['chosen']['g_a']:g}, g_s {t['chosen']['g_s']:g}",
                     f"{at['scale']} / {at['coupling']} / {at['fgd']} of {n}", pct(at["score"]),
                     rng["arm_amplitude"], rng["speed"], rng["speech_r"], str(len(t["points_passing_everywhere"]))])
    base_prior, *cooled_priors = pc["prior"].values()
    up = [w for w in base_prior if all(p[w]["coupling_r_ratio"] > base_prior[w]["coupling_r_ratio"]
                                      for p in cooled_priors)]
    (base_label, base), *others = rf["metrics"].items()
    last_label, last = others[-1]

    def count(key, better):
        return sum(better(last[w][key][0], base[w][key][0]) for w in base)

    shipped = next(t for t in pc["tuning"].values() if t["model"].startswith("constant-rate"))
    cooled = [t for t in pc["tuning"].values() if t is not shipped]
    bar = shipped["at_chosen"]["score"]
    good = [t for t in cooled if t["at_chosen"]["score"] >= bar and
            t["at_chosen"]["scale"] == t["at_chosen"]["coupling"] == t["at_chosen"]["fgd"] == t["worlds"]]
    scores = " and ".join(f"{pct(t['at_chosen']['score'])} % (g_a {t['chosen']['g_a']:g}, g_s {t['chosen']['g_s']:g})"
                          for t in cooled)
    verdict = ("Adopted." if good else
               f"Not adopted: at their own operating points the cooled models score {scores}, against the "
               f"shipped model's {pct(bar)} %: every point of theirs with a higher score misses a bound of the "
               "rule (scale, speech coupling or FGD) in some world.")
    return ["## Tried: a learning-rate cooldown of the prior (validation people)", "",
            "The shipped prior trains at a constant learning rate and ships its raw weights, whose speech-motion r "
            "swings from one snapshot to the next (learning curves above). `train.cooldown_steps` makes the rate "
            "fall linearly to 0 over a run's last steps. The shipped prior's run was resumed at its step 9,000 "
            "into a 3,000-step cooldown, the shipped refinement recipe trained on the cooled prior's raw weights "
            "(1,000 steps, then on to 2,000), and `tune-guidance` chose each refinement's (g_a, g_s) with the "
            f"shipped options. Everything on the `{pc['split']}` people of the three tuning worlds, measured "
            f"with the {pc['instruments']}. Ratios to the real motion.", "",
            f"The priors alone (g_a {one['g_a']:g}, {one['seeds']} seeds; r within: the speech-motion r "
            "within each person):", "",
            *table(["prior", "world", "val loss", "arm amp ×", "speed ×", "jitter ×", "speech r ×", "r within ×",
                    "FGD"], prow), "",
            f"The refinements at g_a {rf['g_a']:g}, g_s {rf['g_s']:g} ({rf['seeds']} seeds):", "",
            *table(["model", "world", "arm amp ×", "speed ×", "jitter ×", "speech r ×", "FGD", "SRA %",
                    "robot SRA %"], rrow), "",
            "At each model's own operating point (`tune-guidance`, 2 seeds): the chosen point, in how many worlds "
            "it is at human scale / follows the speech / keeps the FGD at most the prior's, its score (the mean "
            "of human and robot SRA over the worlds), the range of its ratios over the worlds, and how many "
            "points of the grid meet every bound in every world:", "",
            *table(["model", "chosen", "scale / coupling / FGD", "score %", "arm amp ×", "speed ×", "speech r ×",
                    "points passing everywhere"], trow), "",
            f"The cooldown raises the prior's own speech-motion r in {len(up)} of {len(base_prior)} worlds. At g_a "
            f"{rf['g_a']:g}, g_s {rf['g_s']:g}, the {last_label} against the shipped refinement: the SRA is higher in "
            f"{count('sra', lambda a, b: a > b)} of {len(base)} worlds, the speech r in "
            f"{count('coupling_r_x', lambda a, b: a > b)}, the FGD worse in {count('fgd', lambda a, b: a > b)}, "
            f"the jitter worse in {count('jitter_x', lambda a, b: a > b)}. " + verdict, ""]


def refine_domain_section(rd):
    """Refinement on the clean mocap identities alone (the paper's recipe) against every identity
    (scripts/refine_domain_report.py; validation people only)."""
    rows = [[m, w] + [f"{v[k][0]:.2f}" for k in ("arm_amplitude_x", "speed_x", "jitter_x", "coupling_r_x")]
            + [f"{v['fgd'][0]:.1f}", pct(v["sra"][0]), pct(v["robot_sra"][0])]
            for m, per in rd["metrics"].items() for w, v in per.items()]
    trow = [[name, f"g_a {t['chosen']['g_a']:g}, g_s {t['chosen']['g_s']:g}",
             f"{t['at_chosen']['scale']} / {t['at_chosen']['coupling']} / {t['at_chosen']['fgd']} of {t['worlds']}",
             pct(t["at_chosen"]["score"])] for name, t in rd["tuning"].items()]
    data = "; ".join(f"{m}: {d['identities']} identities, {d['windows']:,} windows" for m, d in rd["data"].items()
                     if m.endswith("step 1000"))
    (every, base), *rest = rd["metrics"].items()
    last_label, last = rest[-1]
    sra = [100 * (last[w]["sra"][0] - base[w]["sra"][0]) for w in base]
    jit = [last[w]["jitter_x"][0] for w in base]
    return ["## Tried: refinement on the clean mocap identities alone (validation people)", "",
            "The paper refines E_φ and the adapters on clean motion capture. The shipped refinement reads every "
            "identity of the `prior` and `encoder` splits, most of them `video`-domain people (the world's "
            "monocular 3-D reconstruction, with strong frame-wise jitter). `cospeech train refine --domain mocap` "
            "keeps the mocap clips alone (targets and references; otherwise the shipped recipe, prior and "
            f"encoder): {data}. Both at g_a {rd['g_a']:g}, g_s {rd['g_s']:g}, {rd['seeds']} seeds, on the "
            f"`{rd['split']}` people of each world, the {rd['instruments']}. Ratios to the real motion.", "",
            *table(["model", "world", "arm amp ×", "speed ×", "jitter ×", "speech r ×", "FGD", "SRA %",
                    "robot SRA %"], rows), "",
            "At each model's own operating point (`tune-guidance` with the shipped options, 2 seeds; scale / "
            "coupling / FGD: in how many worlds the point meets each bound; score: the mean of human and robot "
            "SRA over the worlds):", "",
            *table(["model", "chosen", "scale / coupling / FGD", "score %"], trow), "",
            f"On the mocap identities alone ({last_label}) the jitter falls to {min(jit):.2f}–{max(jit):.2f}× the "
            f"real motion's, but the SRA changes by {min(sra):+.0f} to {max(sra):+.0f} points: "
            f"{rd['data'][last_label]['identities']} identities do not teach the adapters to place a new person. "
            "The shipped recipe keeps every identity.", ""]


def student_section(bar, man, repro=None):
    """The shipped student against the teacher's DDPM-500 at the fresh seeds (the bar of issue #20)."""
    from cospeech.benchmark.quality import distill_bar_check

    ref = bar[0]
    e = man["models"]["student"]
    shipped = [r for r in bar if r["name"].endswith("step500 distilled-4")]
    keys = [("arm_amplitude", "arm amp."), ("speed", "speed"), ("fgd", "FGD"), ("sra", "SRA"),
            ("jitter", "jitter"), ("coupling_r", "speech r")]
    rows = [["teacher ddpm-500 (reference)", *[pct(ref[k]) + " %" if k == "sra" else num(ref[k], ".3g")
                                               for k, _ in keys]]]
    for r in bar[1:]:
        chk = distill_bar_check(r, ref)
        name = ("**shipped `student`**, distilled-4" if r in shipped else
                "shipped `student`, distilled-4 " + r["name"].rsplit(" ", 1)[1]
                if r["name"].startswith("student shipped distilled-4 ") else r["name"])
        rows.append([name, *[(f"{chk[k][0]:+.1f} pts" if k == "sra" else f"{chk[k][0]:.2f}x")
                             + (" ✓" if chk[k][1] else " ✗") for k, _ in keys]])
    t = e["training"]
    stages = ", ".join(f"{s['stage']} {s['optimizer_steps']} steps" for s in t["stages"])
    return ["## The distilled sampler (validation people)", "",
            "`student` is `model` distilled (`cospeech train distill`, the package's defaults): its composite "
            "guidance in one forward per step, 4 steps. Without `--sampler`, `generate`, `robot play`, the "
            "studio and `GesturePipeline` generate with it; any other `--sampler` runs `model` itself, and "
            "`evaluate`, `tune-guidance` and the demo's evaluation run `model` at the default sampler "
            "(`cospeech evaluate --model student` evaluates the student). "
            f"Stages: {stages}; {num(t['wall_hours'], '.2f')} h on 2 cores, plus the pool of 1,024 teacher "
            "DDPM-500 windows built once before the match stage.", "",
            f"Scored by `bench/distill_bar.py` on the `val` mocap people at noise seeds {ref['seeds'][0]}-"
            f"{ref['seeds'][-1]} (seeds that chose nothing: the candidate was declared at seeds 0-5 before these "
            "ran; docs/shipped/distill/shipped_teacher/), 12 s of speech each, without temporal smoothing on "
            "either side (generation smooths both alike). The bf16 row is what `--precision auto` "
            "gives on a CPU with BF16 units (this one); int8: `--precision int8`. The bar of issue #20: arm amplitude, speed, FGD and "
            "speech r within ±10 % of the teacher's DDPM-500, SRA within ±3 points, jitter at most 1.5x.", "",
            *table(["row", *[h for _, h in keys]], rows), "", *(repro_lines(repro, e) if repro else []),
            *speed_lines()]


def speed_lines() -> list[str]:
    """The student's latency at the paper size and its first robot window, from their JSON files."""
    from distill_latency_report import units

    out, lat = [], Path(DOCS, "shipped", "distill", "latency")
    for f in [*lat.glob("paper_2threads.json"), *sorted(lat.glob("*/paper_2threads.json"))]:
        r = json.loads(f.read_text())
        w, ref = r["s_per_window"], r["s_per_window"]["teacher ddim-15 (3 branches)"]
        parts = [f"{q or 'fp32'} {w[k]:.3f} s ({ref / w[k]:.1f}x)"
                 for q, k in (("", "student distilled-4 (1 branch)"), ("bf16", "student distilled-4 (1 branch) bf16"),
                              ("int8", "student distilled-4 (1 branch) int8")) if k in w]
        out += [f"Latency at the paper size ({r['machine']['cpu']} {units(r['machine'].get('simd_flags', []))}, "
                f"{r['threads']} threads, random weights; "
                f"`{f.parent.relative_to(DOCS)}`): the 4-step student per 2.27 s window {', '.join(parts)}, "
                f"against {ref:.3f} s for the teacher's fp32 DDIM-15.", ""]
    rp = Path(DOCS, "shipped", "distill", "robot_play_shipped_student.json")
    if rp.is_file():
        r = json.loads(rp.read_text())
        out += [f"`cospeech robot play --text` with the shipped defaults (the student) sends its first window "
                f"{r['first_send_s']:.3f} s after the speech is ready (window 0 took {r['first_window_s']:.3f} s; "
                f"{r['gaps']} gaps; `{rp.relative_to(DOCS)}`).", ""]
    return out


def repro_lines(r, entry) -> list[str]:
    """The reproduction ``r`` of the shipped student by ``train distill`` with its defaults."""
    same = r["fingerprint"] == entry["fingerprint"]
    stages = "every stage's too" if all(r["stage_fingerprints_equal"].values()) else "not every stage's"
    return [f"Reproduction: `{r['command']}` ({r['threads']} threads, {r['wall_s'] / 60:.0f} min of wall time, "
            f"{r['pool_and_loading_s'] / 60:.0f} of them building the pool; {r['conditions']}) gives "
            + ("**the shipped weights bit for bit**" if same else "other weights")
            + f" (fingerprint `{r['fingerprint'][7:19]}…`; {stages}).", ""]


#: the docs folder being written (``--docs``)
DOCS = Path("docs")
#: the shipped student's bar at fresh seeds, under docs/shipped/
STUDENT_BAR = "distill/shipped_teacher/match_fresh_bar.json"
#: the shipped student in bf16 (``--precision auto`` on a CPU with BF16 units) and int8, against the same
#: reference rows
STUDENT_PRECISIONS = ("distill/shipped_teacher/student_bf16_bar.json", "distill/shipped_teacher/student_int8_bar.json")
#: its reproduction by ``train distill`` with no --set, under docs/shipped/
REPRO = "distill/shipped_teacher/repro.json"

LIMITS = ["## Limits", "",
          "* Trained on the synthetic world only: its people, voices (espeak-ng) and capture domains. They are a "
          "test bed for the method, not a model of human gesture; for real people train the `paper` recipe on "
          "BEAT / TED-Expressive (`cospeech train ... --config paper`, see the README).",
          "* The `tiny` architecture (CPU-sized); latency figures for the paper size are in the benchmarks.",
          "* A person is described by 9.6 s of motion; styles outside the population's range are not represented.",
          "* Matched smoothing reads the jitter of the enrollment motion, and so also its capture noise: a noisy "
          "source (e.g. frame-wise monocular reconstruction) lets the windows keep more jitter (at most the "
          "sampler's own, σ 0); `--smooth 0.6` fixes σ for such a source. A 9.6-s clip is itself a noisy sample "
          "of a person's jitter.",
          ""]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--docs", type=Path, default=Path("docs"))
    a = p.parse_args()
    global DOCS
    DOCS = a.docs
    d = a.docs / "shipped"
    out = ["# Model card: the shipped cospeech models", "",
           "Generated by `scripts/model_card.py` from the JSON files in `docs/shipped/` and the package's "
           "`models.json`; do not edit by hand.", ""]
    man = pretrained.manifest()
    if man["models"]:
        out += models_section(man)
    for name, fn in (("world.json", world_section), ("curves.json", curves_section), ("quality.json", quality_section)):
        f = d / name
        out += fn(json.loads(f.read_text())) if f.is_file() else [f"*({name} not measured yet)*", ""]
    from cospeech import checkpoint
    op = checkpoint.read_info(pretrained.path("model")).extra.get("operating_point") if man["models"] else None
    out += operating_point_section(op) if op else []
    if (d / STUDENT_BAR).is_file() and "student" in man["models"]:
        repro = json.loads((d / REPRO).read_text()) if (d / REPRO).is_file() else None
        bar = json.loads((d / STUDENT_BAR).read_text())
        for f in STUDENT_PRECISIONS:  # the same reference rows: the student's row in that arithmetic joins
            if (d / f).is_file():
                bar += [r for r in json.loads((d / f).read_text()) if r["name"].startswith("student")]
        out += student_section(bar, man, repro)
    # the optional sections, each from its own record, in this order
    for name, section in (("smoothing.json", smoothing_section), ("smoothing_match.json", matched_smoothing_section),
                          ("retrain.json", retrain_section),
                          ("operating_point_worlds.json", worlds_section),
                          ("refine_velocity.json", refine_velocity_section),
                          ("refine_domain.json", refine_domain_section),
                          ("guidance_lowpass.json", guidance_lowpass_section),
                          ("prior_cooldown.json", prior_cooldown_section),
                          ("val_diagnostics.json", diagnostics_section)):
        if (d / name).is_file():
            out += section(json.loads((d / name).read_text()))
    evals = sorted((int(f.parent.name.removeprefix("eval_seed")), json.loads(f.read_text()))
                   for f in d.glob("eval_seed*/metrics.json"))
    out += (eval_section(evals) + bar_section(evals)) if evals else ["*(no test evaluation yet)*", ""]
    students = sorted((int(f.parent.name.removeprefix("eval_student_seed")), json.loads(f.read_text()))
                      for f in d.glob("eval_student_seed*/metrics.json"))
    out += student_eval_section(students) if students else []
    fixed = {kind: sorted((int(f.parent.name.removeprefix(f"{kind}_seed")), json.loads(f.read_text()))
                          for f in (d / "fixed_smoothing").glob(f"{kind}_seed*/metrics.json"))
             for kind in ("eval", "eval_student")}
    pairs = [(lab, fixed[k], new) for lab, k, new in (("The model (teacher)", "eval", evals),
                                                       ("The student", "eval_student", students))
             if fixed[k] and new and [s for s, _ in fixed[k]] == [s for s, _ in new]]
    out += bar_change_section(pairs) if pairs else []
    out += LIMITS
    (a.docs / "MODEL_CARD.md").write_text("\n".join(out))
    print(f"wrote {a.docs / 'MODEL_CARD.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
