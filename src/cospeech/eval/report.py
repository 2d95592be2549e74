"""The evaluation report: ``metrics.json``, ``report.md``, ``report.html`` and ``figures/*.png``.

:func:`write_report(metrics, out_dir)` renders the dict of
:func:`~cospeech.eval.runner.run_evaluation` (nothing else is read)::

    OUT/metrics.json    the metrics, per-seed lists, SRA as fractions in [0, 1]
    OUT/report.md       tables (mean ± sample s.d. over seeds, SRA in %) + figure links
    OUT/report.html     the same, figures embedded as base64 PNG (one self-contained file)
    OUT/figures/        main_sra.png, sweep.png (SRA vs FGD, prior FGD dashed), robot_sra.png

Tables follow the paper: personalization (Table I, with owner rates),
guidance sweep (Fig. 4), robot space (Table II), encoder selection
(Table III), adaptation ablations (Table IV), motion statistics, and the
configuration.  Written atomically: the report is assembled in a temp
directory next to OUT, which is renamed to OUT when OUT does not exist;
into an existing OUT (e.g. a demo directory) each artefact is swapped in
by rename, ``metrics.json`` last, and other files there are left alone.
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
from pathlib import Path

import numpy as np

from ..errors import UserError
from ..io import atomic_dir
from .sra import mean_sd

ARTEFACTS = ("figures", "report.md", "report.html", "metrics.json")
_ABL = {"frozen_ce": "Frozen CE encoder", "vae_scratch": "Joint VAE, scratch", "det_scratch": "Joint det., scratch",
        "ours": "Joint det., CE init. (ours)", "lora": "Per-user LoRA"}


def jsonable(x):
    """JSON-safe copy: numpy scalars/arrays to Python, NaN/inf to None."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    return x


def _ms(v, pct: bool, digits: int | None = None) -> str:
    """'mean ± s.d.' of a per-seed list (or one number); '—' when absent.

    ``pct``: fractions shown in % with one decimal; otherwise ``digits``
    decimals, by default three significant digits of the mean (34.2, 0.00123).
    """
    if v is None:
        return "—"
    vals = [v] if isinstance(v, (int, float)) else list(v)
    m, s = mean_sd([x for x in vals if x is not None])
    if not math.isfinite(m):
        return "—"
    f = 100.0 if pct else 1.0
    if digits is None:
        digits = 1 if pct else (2 if m == 0 else min(8, max(0, 2 - math.floor(math.log10(abs(m))))))
    return f"{m * f:.{digits}f}" + (f" ± {s * f:.{digits}f}" if math.isfinite(s) else "")


def _mean(v):
    m, _ = mean_sd([x for x in (v or []) if x is not None])
    return m


def _get(d, *keys):
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d


# ------------------------------------------------------------------ figures

def _figures(m: dict, fig_dir: Path) -> list[tuple[str, str]]:
    """Draw the figures that the metrics support; returns [(file name, caption)]."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = []
    g_s = _get(m, "config", "g_s")
    main = m.get("main") or {}
    sets = [d for d in main if d != "tts"]
    if sets or "tts" in main:
        groups = sets + (["tts"] if "tts" in main else [])
        conds = [("ceiling", "real-motion ceiling"), ("prior", "frozen prior"), ("wrong", "wrong style"),
                 ("ours", "ours")]
        fig, ax = plt.subplots(figsize=(2.2 + 2.0 * len(groups), 3.6))
        w = 0.8 / len(conds)
        for j, (c, label) in enumerate(conds):
            xs, ys, es = [], [], []
            for i, g in enumerate(groups):
                v = _get(main, g, c, "sra")
                if v:
                    mu, sd = mean_sd(v)
                    xs.append(i + (j - 1.5) * w)
                    ys.append(100 * mu)
                    es.append(100 * sd if math.isfinite(sd) else 0)
            if xs:
                ax.bar(xs, ys, w, yerr=es, label=label, capsize=2)
        for i, g in enumerate(groups):
            ax.hlines(100 * main[g]["chance"], i - 0.45, i + 0.45, colors="k", linestyles="dashed", lw=1)
        ax.set_xticks(range(len(groups)), [("TTS" if g == "tts" else g) for g in groups])
        ax.set_ylabel("SRA (%)")
        ax.set_ylim(0, 118)
        ax.set_yticks(range(0, 101, 20))
        ax.set_title("Style recognition accuracy (dashed: chance)")
        ax.legend(fontsize=7, ncol=4, loc="upper center", frameon=False)
        fig.tight_layout()
        fig.savefig(fig_dir / "main_sra.png", dpi=110)
        plt.close(fig)
        out.append(("main_sra.png", "SRA per condition and test set (mean ± s.d. over seeds; dashed: chance)."))
    sweep = m.get("sweep") or {}
    if sweep:
        fig, axes = plt.subplots(1, len(sweep), figsize=(4.2 * len(sweep), 3.6), squeeze=False)
        for ax, (d, pts) in zip(axes[0], sweep.items()):
            gs = sorted(pts, key=float)
            x = [_mean(pts[g]["fgd"]) for g in gs]
            y = [100 * _mean(pts[g]["sra"]) for g in gs]
            ax.plot(x, y, "-", color="C0")
            for g, xi, yi in zip(gs, x, y):
                sel = g_s is not None and float(g) == float(g_s)
                ax.plot([xi], [yi], "o", color="C0", mfc="C0" if sel else "white", ms=7)
                ax.annotate(f"g_s={g}", (xi, yi), textcoords="offset points", xytext=(5, 4), fontsize=8)
            pf = _mean(_get(m, "sweep_prior", d, "fgd"))
            if pf is not None and math.isfinite(pf):
                ax.axvline(pf, color="k", ls="--", lw=1, label="frozen prior FGD")
                ax.legend(fontsize=7)
            ax.set_xlabel("FGD (lower is better)")
            ax.set_ylabel("SRA (%)")
            ax.set_title(f"{d}: personalization vs motion quality")
        fig.tight_layout()
        fig.savefig(fig_dir / "sweep.png", dpi=110)
        plt.close(fig)
        out.append(("sweep.png", "Guidance sweep: SRA vs FGD for each g_s (seed mean; filled: the operating point; "
                                 "dashed: the frozen prior's FGD)."))
    robot = m.get("robot")
    if robot:
        conds = [("ceiling", "retargeted real"), ("prior", "frozen prior"), ("wrong", "wrong style"), ("ours", "ours")]
        fig, ax = plt.subplots(figsize=(4.6, 3.4))
        vals = [(label, mean_sd(robot[c]["sra"])) for c, label in conds if robot.get(c, {}).get("sra")]
        ax.bar(range(len(vals)), [100 * v[1][0] for v in vals], yerr=[100 * (v[1][1] if math.isfinite(v[1][1]) else 0)
                                                                     for v in vals], color="C2", capsize=3)
        ax.axhline(100 * robot["chance"], color="k", ls="--", lw=1)
        ax.set_xticks(range(len(vals)), [v[0] for v in vals], fontsize=8)
        ax.set_ylabel("robot SRA (%)")
        ax.set_ylim(0, 100)
        ax.set_title("NAO joint space (8 joints; dashed: chance)")
        fig.tight_layout()
        fig.savefig(fig_dir / "robot_sra.png", dpi=110)
        plt.close(fig)
        out.append(("robot_sra.png", "Identity after NAO retargeting (robot-space judge)."))
    return out


# ------------------------------------------------------------------ document

def _blocks(m: dict, figs: list[tuple[str, str]]) -> list[tuple]:
    """The report as blocks: ("h", text), ("p", text), ("table", headers, rows), ("fig", file, caption)."""
    c = m.get("config") or {}
    g_s = c.get("g_s", 6)
    eta = f", η = {c['eta']:g}" if c.get("eta") else ""
    B: list[tuple] = [("h", "Co-Speech with You: evaluation report"),
                      ("p", f"cospeech {m.get('version', '?')}; corpus {c.get('corpus', '?')}; seeds "
                            f"{c.get('seeds')}; sampler {c.get('sampler')} ({c.get('steps') or 'default'} steps{eta}); "
                            f"g_a = {c.get('g_a')}, g_s = {g_s}; {c.get('granularity', 'windows')}; "
                            f"{m.get('elapsed_s', 0):.0f} s. Values: mean ± sample s.d. over seeds; SRA in %.")]
    fig = dict(figs)
    main = m.get("main") or {}
    sets = [d for d in main if d != "tts"]
    tts = main.get("tts")
    if sets or tts:
        hdr = ["Condition"] + [h for d in sets for h in (f"{d} SRA (%) ↑", f"{d} FGD ↓")] + (
            ["TTS target SRA (%) ↑"] if tts else [])
        rows = []
        for key, label in (("chance", "Chance"), ("ceiling", "Real-motion ceiling"), ("prior", "Frozen prior"),
                           ("wrong", f"Wrong style embedding (g_s={g_s})"), ("ours", f"Ours (g_s={g_s})")):
            row = [label]
            for d in sets:
                v = main[d].get(key)
                row += ([_ms(v, True), "—"] if key == "chance"
                        else [_ms(_get(v, "sra"), True), _ms(_get(v, "fgd"), False)])
            if tts:
                row.append(_ms(tts.get(key) if key == "chance" else _get(tts, key, "sra"), True))
            rows.append(row)
        B += [("h2", "Personalization (own-voice and TTS speech)"), ("table", hdr, rows)]
        own = [[d, _ms(_get(main, d, "wrong", "owner"), True)] for d in sets]
        if tts:
            own.append(["TTS", _ms(_get(tts, "wrong", "owner"), True)])
        if m.get("robot"):
            own.append(["robot", _ms(_get(m, "robot", "wrong", "owner"), True)])
        B += [("p", "Wrong-embedding control: fraction of windows assigned to the owner of the substituted "
                    "embedding (a fixed derangement of the candidates)."),
              ("table", ["Test set", "Owner rate (%)"], own)]
        if tts:
            B += [("table", ["TTS voice", "Ours SRA (%)", "Wrong SRA (%)", "Owner (%)"],
                   [[v, _ms(x["ours"], True), _ms(x["wrong"], True), _ms(x["owner"], True)]
                    for v, x in tts.get("per_voice", {}).items()])]
        if "main_sra.png" in fig:
            B.append(("fig", "main_sra.png", fig["main_sra.png"]))
        B += _summary(m)
    if m.get("sweep"):
        sw = m["sweep"]
        gs = sorted({g for d in sw for g in sw[d]}, key=float)
        rows = [[f"g_s = {g}"] + [x for d in sw for x in (_ms(_get(sw, d, g, "sra"), True),
                                                            _ms(_get(sw, d, g, "fgd"), False))] for g in gs]
        rows.append(["frozen prior"] + [x for d in sw
                                        for x in ("—", _ms(_get(m, "sweep_prior", d, "fgd"), False))])
        hdr = ["g_s"] + [h for d in sw for h in (f"{d} SRA (%)", f"{d} FGD")]
        B += [("h2", "Guidance sweep"), ("table", hdr, rows)]
        if "sweep.png" in fig:
            B.append(("fig", "sweep.png", fig["sweep.png"]))
    B += _operating_point_blocks(c.get("operating_point"), g_s)
    r = m.get("robot")
    if r:
        rows = [["Chance", _ms(r["chance"], True)], ["Retargeted real motion", _ms(_get(r, "ceiling", "sra"), True)],
                ["Frozen prior", _ms(_get(r, "prior", "sra"), True)],
                [f"Wrong style embedding (g_s={g_s})", _ms(_get(r, "wrong", "sra"), True)],
                [f"Ours (g_s={g_s})", _ms(_get(r, "ours", "sra"), True)]]
        B += [("h2", f"Robot space (NAO, 8 joints; test set {c.get('primary')})"),
              ("table", ["Motion supplied to retargeting", "Robot SRA (%) ↑"], rows)]
        if "robot_sra.png" in fig:
            B.append(("fig", "robot_sra.png", fig["robot_sra.png"]))
    if m.get("encoders_detail"):
        det = m["encoders_detail"]
        ds = [d for d in next(iter(det.values())) if d != "chance"]
        B += [("h2", "Style-encoder selection (real windows of unseen people, nearest prototype)"),
              ("table", ["Encoder"] + [f"{d} (%)" for d in ds],
               [[n] + [_ms(v.get(d), True) for d in ds] for n, v in det.items()]
               + [["chance"] + [_ms(next(iter(det.values()))["chance"].get(d), True) for d in ds]])]
    if m.get("ablation"):
        B += [("h2", f"Encoder and adaptation ablations (test set {c.get('primary')}, g_s={g_s})"),
              ("table", ["Variant", "SRA (%) ↑", "FGD ↓"],
               [[_ABL.get(n, n), _ms(v.get("sra"), True), _ms(v.get("fgd"), False)]
                for n, v in m["ablation"].items()])]
    if m.get("stats"):
        st = m["stats"]
        keys = [("speed", "speed (/frame)"), ("amplitude", "amplitude"), ("arm_amplitude", "arm amplitude"),
                ("jitter", "power > 2 Hz"), ("jerk", "jerk"), ("beat", "beat consistency"), ("diversity", "L1 div."),
                ("speech_r", "speech–speed r"), ("speech_r_within", "r within person"),
                ("pause_ratio", "pause / speech speed"),
                ("latency_s_per_window", "s / window")]
        B += [("h2", f"Motion statistics (test set {st.get('test_set')})"),
              ("table", ["Motion"] + [k[1] for k in keys],
               [[n] + [_stat(st[n], k) for k, _ in keys] for n in ("real", "prior", "ours") if n in st])]
    B += _config_blocks(m)
    return B


def _summary(m: dict) -> list[tuple]:
    """Differences the paper's claims rest on (percentage points / ratios), from seed means."""
    P = (m.get("config") or {}).get("primary", "mocap")
    rows = []

    def mu(*keys):  # seed mean (a single number stays as it is)
        v = _get(m, *keys)
        return v if isinstance(v, (int, float)) else _mean(v)

    def pts(a, b):
        return 100.0 * (a - b)

    ratio = mu("main", P, "ours", "fgd") / mu("main", P, "prior", "fgd") if mu("main", P, "prior", "fgd") else None
    for label, val, unit in (
            ("ours − prior SRA", pts(mu("main", P, "ours", "sra"), mu("main", P, "prior", "sra")), "points"),
            ("wrong SRA − chance", pts(mu("main", P, "wrong", "sra"), mu("main", P, "chance")), "points"),
            ("owner rate", pts(mu("main", P, "wrong", "owner"), 0.0), "%"),
            ("ours FGD / prior FGD", ratio, "×"),
            ("TTS ours − chance", pts(mu("main", "tts", "ours", "sra"), mu("main", "tts", "chance")), "points"),
            ("robot ours − prior", pts(mu("robot", "ours", "sra"), mu("robot", "prior", "sra")), "points"),
            ("ceiling − ours", pts(mu("main", P, "ceiling", "sra"), mu("main", P, "ours", "sra")), "points")):
        if val is not None and math.isfinite(val):
            rows.append([label, f"{val:.2f} {unit}"])
    return [("p", f"Key differences on {P} (seed means):"), ("table", ["Quantity", "Value"], rows)] if rows else []


def _operating_point_blocks(op: dict | None, g_s) -> list[tuple]:
    """How the model's g_s was chosen (``cospeech tune-guidance``), when it was."""
    if not op or not op.get("curve"):
        return []
    cur = op["curve"]
    robot = "robot_sra" in (cur.get("prior") or {})
    hdr = ["g_s", "human SRA (%)"] + (["robot SRA (%)"] if robot else []) + ["FGD"]

    def row(label, r):
        return [label, _ms(r.get("sra"), True)] + ([_ms(r.get("robot_sra"), True)] if robot else []) + [
            _ms(r.get("fgd"), False)]
    rows = [row("frozen prior", cur["prior"])]
    rows += [row(f"{g} (chosen)" if float(g) == op.get("g_s") else g, r)
             for g, r in sorted(cur["points"].items(), key=lambda kv: float(kv[0]))]
    note = "" if op.get("g_s") == g_s else f" This evaluation overrode it with g_s = {g_s}."
    return [("h2", "Operating point"),
            ("p", f"The model's g_s = {op.get('g_s'):g} was chosen before any test speaker was seen, on "
                  f"{len(op.get('speakers', []))} held-in identities that refinement left out (the paper's rule: "
                  f"highest SRA, here the mean of human and robot space, with FGD at or below the frozen prior's; "
                  f"chance {100 * cur.get('chance', 0):.1f} %).{note}"),
            ("table", hdr, rows)]


def _stat(stats: dict, key: str) -> str:
    """One motion statistic; speech r with its 95 % interval over sequences (its first seed) when recorded."""
    v = stats.get(key)
    if v is None:
        return "—"
    ci = stats.get("speech_r_ci95") if key == "speech_r" else None
    return f"{v:.4g}" + (f" [{ci[0]:.2f}, {ci[1]:.2f}]" if ci and all(c == c for c in ci) else "")


def _config_blocks(m: dict) -> list[tuple]:
    c = m.get("config") or {}
    rows = [[k, json.dumps(jsonable(c.get(k)))] for k in
            ("sections", "seeds", "sampler", "steps", "g_a", "g_s", "sweep", "split", "domains", "primary", "stride",
             "max_eval_seconds", "tts_voices", "tts_text", "derangement_seed", "prior") if k in c]
    models = c.get("models") or {}
    mrows = [[k, json.dumps(jsonable(v))] for k, v in models.items() if v]
    sets = m.get("test_sets") or {}
    srows = [[d, str(len(v)), str(sum(p["prototype_windows"] for p in v.values())),
              str(sum(p["evaluation_windows"] for p in v.values()))] for d, v in sets.items()]
    out = [("h2", "Configuration"),
           ("p", "Each test speaker's clips are split into disjoint parts: enrollment = frames [0, 144) of the "
                 "first clip; evaluation (own-voice speech and its real motion) = the last ⌊n/3⌋ clips (≥ 1); "
                 "prototypes = the rest. Chance = 1/|C|. The real-motion ceiling has no generation noise, so it "
                 "repeats per seed."),
           ("table", ["Setting", "Value"], rows),
           ("table", ["Test set", "people", "prototype windows", "evaluation windows"], srows),
           ("table", ["Model", "Source"], mrows)]
    if m.get("skipped"):
        out.append(("p", "Skipped test sets: " + "; ".join(f"{k}: {v}" for k, v in m["skipped"].items())))
    return out


def _md(blocks) -> str:
    lines = []
    for b in blocks:
        if b[0] == "h":
            lines += [f"# {b[1]}", ""]
        elif b[0] == "h2":
            lines += [f"## {b[1]}", ""]
        elif b[0] == "p":
            lines += [b[1], ""]
        elif b[0] == "table":
            esc = [[str(x).replace("|", "\\|") for x in r] for r in [b[1]] + b[2]]
            lines += ["| " + " | ".join(esc[0]) + " |", "|" + "---|" * len(esc[0])]
            lines += ["| " + " | ".join(r) + " |" for r in esc[1:]] + [""]
        elif b[0] == "fig":
            lines += [f"![{b[2]}](figures/{b[1]})", "", f"*{b[2]}*", ""]
    return "\n".join(lines)


def _html(blocks, fig_dir: Path) -> str:
    e = html.escape
    parts = ["<!DOCTYPE html><html><head><meta charset='utf-8'><title>cospeech evaluation</title><style>"
             "body{font-family:sans-serif;max-width:1000px;margin:2em auto;color:#222}"
             "table{border-collapse:collapse;margin:.6em 0 1.2em}td,th{border:1px solid #bbb;padding:3px 8px;"
             "text-align:right}td:first-child,th:first-child{text-align:left}th{background:#eee}"
             "img{max-width:100%}figcaption{font-size:90%;color:#555}</style></head><body>"]
    for b in blocks:
        if b[0] in ("h", "h2"):
            parts.append(f"<{'h1' if b[0] == 'h' else 'h2'}>{e(b[1])}</{'h1' if b[0] == 'h' else 'h2'}>")
        elif b[0] == "p":
            parts.append(f"<p>{e(b[1])}</p>")
        elif b[0] == "table":
            parts.append("<table><tr>" + "".join(f"<th>{e(str(h))}</th>" for h in b[1]) + "</tr>"
                         + "".join("<tr>" + "".join(f"<td>{e(str(x))}</td>" for x in r) + "</tr>" for r in b[2])
                         + "</table>")
        elif b[0] == "fig":
            data = base64.b64encode((fig_dir / b[1]).read_bytes()).decode("ascii")
            parts.append(f"<figure><img alt='{e(b[1])}' src='data:image/png;base64,{data}'>"
                         f"<figcaption>{e(b[2])}</figcaption></figure>")
    return "\n".join(parts + ["</body></html>\n"])


def write_report(metrics: dict, out_dir: str | os.PathLike) -> Path:
    """Write metrics.json, report.md, report.html and figures/ into ``out_dir`` (atomically); returns it."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise UserError(f"report output {out} exists and is not a directory")
    if not out.parent.is_dir():
        raise UserError(f"output directory does not exist: {out.parent}")
    clean = jsonable(metrics)
    text = json.dumps(clean, indent=2, allow_nan=False)
    # into an existing OUT each artefact is swapped in, metrics.json last: its presence marks a complete report
    with atomic_dir(out, existing="merge", order=ARTEFACTS) as tmp:
        (tmp / "figures").mkdir()
        figs = _figures(clean, tmp / "figures")
        blocks = _blocks(clean, figs)
        (tmp / "report.md").write_text(_md(blocks), encoding="utf-8")
        (tmp / "report.html").write_text(_html(blocks, tmp / "figures"), encoding="utf-8")
        (tmp / "metrics.json").write_text(text + "\n", encoding="utf-8")
    return out
