"""The benchmark report: ``cospeech bench --report DIR`` (:func:`write_bench_report`).

::

    DIR/bench.json              every number (as ``--json``)
    DIR/bench.md                the tables (markdown) with the figures linked
    DIR/figures/latency.png     ms per window vs sampler steps, per size / sampler / precision;
                                dashed: real time (2.0 s per window)
    DIR/figures/quality.png     FGD, SRA, mean speed, amplitude, jitter and FGD to DDPM-500 vs steps (with
                                --model/--data); dashed: DDPM-500, dotted: real motion
    DIR/figures/denoiser.png    relative x0 error and speed ratio of one-forward denoising vs t, prior
                                and ours (with --model/--data)
    DIR/figures/traces.png      the right forearm's direction over 6 s of one test speaker's speech:
                                real, DDPM-500 and DDIM with each η at the default steps (with --model/--data)

Written atomically: everything is assembled in a temporary directory next
to DIR and renamed into place (an existing DIR keeps its other files).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from ..errors import UserError
from ..eval.report import jsonable
from ..io import atomic_dir

#: What :func:`write_bench_report` puts in DIR (bench.json last: its presence marks a complete report).
ARTEFACTS = ("figures", "bench.md", "bench.json")


_DEFAULTS = {"precision": "fp32", "backend": "eager", "eta": 0.0}


def _pyplot():
    """matplotlib.pyplot on the file-only Agg backend (no display needed)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path: Path) -> None:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _series(rows: list[dict], keys: tuple[str, ...]) -> dict[tuple, list[dict]]:
    out: dict[tuple, list[dict]] = {}
    for r in rows:
        if r["sampler"] != "ddpm":
            out.setdefault(tuple(r.get(k, _DEFAULTS.get(k)) for k in keys), []).append(r)
    return {k: sorted(v, key=lambda r: r["steps"]) for k, v in out.items()}


def _step_axis(ax, steps: list[int]) -> None:
    """Log x axis labelled at the measured step counts (plain numbers)."""
    ax.set_xscale("log")
    ticks = sorted(set(steps))
    ax.set_xticks(ticks, [str(t) for t in ticks])
    ax.minorticks_off()


def latency_figure(result: dict, path: Path) -> bool:
    """ms per window vs steps (log-log); DDPM-500 as a marker at 500; False if nothing was measured."""
    plt = _pyplot()

    gen = result.get("generate") or []
    if not gen:
        return False
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for (size, sampler, prec, backend), rows in _series(gen, ("size", "sampler", "precision", "backend")).items():
        ax.plot([r["steps"] for r in rows], [1000 * r["median_s"] for r in rows], marker="o" if backend == "eager"
                else "^", ls="-" if prec == "fp32" else "--", label=f"{size} {sampler} {prec} {backend}")
    for r in gen:
        if r["sampler"] == "ddpm":
            ax.plot([r["steps"]], [1000 * r["median_s"]], marker="s", ls="none", color="k")
            ax.annotate(f"{r['size']} DDPM", (r["steps"], 1000 * r["median_s"]), fontsize=7,
                        textcoords="offset points", xytext=(-60, 4))
    real_time = 1000 * result.get("window_advance_s", 2.0)
    ax.axhline(real_time, color="k", ls=":", lw=1)
    ax.text(min(r["steps"] for r in gen), real_time * 1.1, "real time (2.0 s of motion per window)", fontsize=7)
    ax.set_yscale("log")
    _step_axis(ax, [r["steps"] for r in gen])
    ax.set_xlabel("denoising steps per window")
    ax.set_ylabel("ms per window (median)")
    m = result.get("machine") or {}
    ax.set_title(f"Latency, {m.get('cores', '?')} cores, {m.get('threads', '?')} thread(s)", fontsize=9)
    ax.legend(fontsize=6, ncol=2, frameon=False)
    _save(fig, path)
    return True


def quality_figure(result: dict, path: Path) -> bool:
    """FGD / SRA / speed / amplitude / jitter / FGD-to-DDPM vs steps; False without a quality section."""
    plt = _pyplot()

    rows = result.get("quality") or []
    if not rows:
        return False
    ref = next((r for r in rows if r["sampler"] == "ddpm"), None)
    real = result.get("quality_real") or {}
    panels = [("fgd", "FGD (lower is better)", 1.0), ("sra", "SRA (%)", 100.0), ("speed", "mean speed", 1.0),
              ("amplitude", "amplitude", 1.0), ("jitter", "power above 2 Hz (%)", 100.0),
              ("fgd_to_ddpm", "FGD to DDPM-500", 1.0)]
    fig, axes = plt.subplots(1, 6, figsize=(19.0, 3.4))
    series = _series(rows, ("sampler", "precision", "eta"))
    for ax, (key, label, scale) in zip(axes, panels):
        for (sampler, prec, eta), rs in series.items():
            pts = [(r["steps"], scale * r[key]) for r in rs if r.get(key) is not None]
            if pts:
                ax.plot(*zip(*pts), marker="o", ls="-" if prec == "fp32" else "--",
                        label=f"{sampler} {prec}" + (f" η={eta:g}" if eta else ""))
        if ref is not None and ref.get(key) is not None:
            ax.axhline(scale * ref[key], color="k", ls="--", lw=1, label="DDPM-500")
        if key in ("sra", "speed", "amplitude", "jitter") and real.get(key) is not None:
            ax.axhline(scale * real[key], color="g", ls=":", lw=1, label="real motion")
        _step_axis(ax, [r["steps"] for r in rows if r["sampler"] != "ddpm"])
        ax.set_xlabel("steps")
        ax.set_title(label, fontsize=9)
    axes[0].legend(fontsize=6, frameon=False)
    _save(fig, path)
    return True


def trace_rows(result: dict) -> list[tuple[str, dict]]:
    """``(label, row)`` of the quality rows drawn in ``traces.png``: DDPM-500, then the fp32 DDIM rows at the
    default steps (:data:`cospeech.config.DEFAULT_STEPS`, else the fewest measured), one per η."""
    from ..config import DEFAULT_STEPS
    from .quality import setting_name

    rows = [r for r in result.get("quality") or [] if r.get("trace")]
    ddim = [r for r in rows if r["sampler"] == "ddim" and r.get("precision", "fp32") == "fp32"]
    steps = {r["steps"] for r in ddim}
    n = DEFAULT_STEPS["ddim"] if DEFAULT_STEPS["ddim"] in steps else min(steps, default=None)
    picked = [r for r in rows if r["sampler"] == "ddpm"] + [r for r in ddim if r["steps"] == n]
    return [(setting_name(r), r) for r in picked]


def trace_figure(result: dict, path: Path) -> bool:
    """x, y, z of the right forearm's direction vs time (real and :func:`trace_rows`); False without traces."""
    plt = _pyplot()
    import numpy as np

    real = (result.get("quality_real") or {}).get("trace")
    rows = trace_rows(result)
    if not real or not rows:
        return False
    fig, axes = plt.subplots(3, 1, figsize=(9.0, 6.0), sharex=True)
    series = [("real motion", real, dict(color="k", lw=2.0))] + [
        (label, r["trace"], dict(lw=1.2, ls="--" if r["sampler"] == "ddpm" else "-")) for label, r in rows]
    for label, tr, style in series:
        tr = np.asarray(tr, dtype=float)
        t = np.arange(len(tr)) / 15.0
        for k, ax in enumerate(axes):
            ax.plot(t, tr[:, k], label=label if k == 0 else None, **style)
    for k, ax in enumerate(axes):
        ax.set_ylabel(f"forearm {'xyz'[k]}")
    axes[-1].set_xlabel("time (s)")
    axes[0].set_title(f"right forearm direction, {(result.get('quality_real') or {}).get('trace_speaker', '')}"
                      " (seed 0)", fontsize=9)
    axes[0].legend(fontsize=7, frameon=False, ncol=len(series))
    _save(fig, path)
    return True


def denoiser_figure(result: dict, path: Path) -> bool:
    """Relative x0 error and speed ratio vs t for the prior and ours; False without the section."""
    plt = _pyplot()

    rows = result.get("denoiser") or []
    if not rows:
        return False
    fig, axes = plt.subplots(1, 2, figsize=(9.0, 3.4))
    for ax, (key, label) in zip(axes, (("x0_rel_mse", "x0 error / spread (0 = perfect)"),
                                       ("speed_ratio", "speed of x̂0 / real (1 = real)"))):
        for model in dict.fromkeys(r["model"] for r in rows):
            pts = sorted((r["t"], r[key]) for r in rows if r["model"] == model)
            ax.plot(*zip(*pts), marker="o", label=model)
        ax.axhline(0.0 if key == "x0_rel_mse" else 1.0, color="g", ls=":", lw=1, label="ideal")
        ax.axvline(49, color="k", ls="--", lw=0.8, label="DDIM-10's last step")
        ax.set_xlabel("t (0 = clean end; DDPM-500 ends on t = 0)")
        ax.set_title(label, fontsize=9)
    axes[0].legend(fontsize=7, frameon=False)
    _save(fig, path)
    return True


def _md_table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header), *("| " + " | ".join(r) + " |" for r in rows)]


def bench_markdown(result: dict, figures: list[tuple[str, str]]) -> str:
    """The report text: machine, latency table, other timings, quality table, figures, notes."""
    from .report import DENOISER_HEADER, QUALITY_HEADER, _num, bar_line, denoiser_cells, quality_cells

    m = result["machine"]
    out = ["# cospeech bench", "", f"{m['cpu']}, {m['cores']} cores, {m['threads']} torch thread(s), torch "
           f"{m['torch']}, Python {m['python']}, load {m.get('load_avg')}", ""]
    gen = result.get("generate") or []
    if gen:
        out += ["## Generation latency per window", "",
                f"34 frames, advancing {result.get('window_advance_s', 2.0):.1f} s; 3 guidance branches in one "
                "batched forward per step; RTF = advance / median time.", ""]
        out += _md_table(["size", "sampler", "steps", "precision", "backend", "ms/window", "RTF"],
                         [[g["size"], g["sampler"], str(g["steps"]), g.get("precision", "fp32"),
                           g.get("backend", "eager"), f"{1000 * g['median_s']:.1f}", f"{g['rtf']:.2f}"] for g in gen])
        out.append("")
    if result.get("retarget_ms") is not None:
        out.append(f"Retargeting one window to NAO's 8 arm joints: **{result['retarget_ms']:.2f} ms**.  ")
    if result.get("enroll_ms_by_size"):
        out.append("Enrollment (144 frames): " + ", ".join(f"{k} **{v:.2f} ms**"
                                                           for k, v in result["enroll_ms_by_size"].items()) + ".")
    out.append("")
    train = result.get("train") or []
    if train:
        out += ["## Training throughput", ""]
        out += _md_table(["recipe", "batch", "windows/s", "ms/step"],
                         [[t["recipe"], str(t["batch"]), f"{t['windows_per_s']:.1f}", f"{1000 * t['step_s']:.0f}"]
                          for t in train])
        out.append("")
    quality = result.get("quality") or []
    if quality:
        real = result.get("quality_real") or {}
        out += ["## Quality vs sampler steps", "",
                "Ours on the mocap validation people, same speech and seeds for every setting; DDPM-500 (fp32) is "
                f"the reference.  Real motion: SRA {_num(real.get('sra'), '.1%')} (the judge's ceiling), speed "
                f"{_num(real.get('speed'), '.4f')}; chance SRA {_num(real.get('chance'), '.1%')}.", ""]
        out += _md_table(QUALITY_HEADER, [quality_cells(q) for q in quality])
        out += ["", f"Real motion: amplitude {_num(real.get('amplitude'), '.4f')} (arms "
                f"{_num(real.get('arm_amplitude'), '.4f')}), jitter {_num(real.get('jitter'), '.1%')} of the power "
                f"above 2 Hz.  {bar_line(result.get('quality_bar'))}.", ""]
    den = result.get("denoiser") or []
    if den:
        out += ["## Denoiser fidelity", "",
                "Real test windows noised to step t and denoised in one forward, unguided (prior; ours = the "
                "personalized branch with the speaker's own embedding).  x0 error: ‖x̂0 − x0‖² over the windows' "
                "spread (0 = perfect, 1 = the mean pose); speed ratio: mean speed of x̂0 over the real windows'.  "
                "DDPM-500 ends on the t = 0 estimate, DDIM-10 on the t = 49 one.", ""]
        out += _md_table(DENOISER_HEADER, denoiser_cells(den))
        out.append("")
    for name, caption in figures:
        out += [f"![{caption}](figures/{name})", "", f"*{caption}*", ""]
    for note in result.get("notes") or []:
        out.append(f"- {note}")
    return "\n".join(out).rstrip() + "\n"


def write_bench_report(result: dict, out_dir: str | os.PathLike) -> Path:
    """Write bench.json, bench.md and figures/ into ``out_dir`` atomically (see the module doc)."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise UserError(f"--report {out} exists and is not a directory")
    if not out.parent.is_dir():
        raise UserError(f"--report: output directory does not exist: {out.parent}")
    clean = jsonable(result)
    with atomic_dir(out, existing="merge", order=ARTEFACTS) as tmp:
        (tmp / "figures").mkdir()
        figs = []
        if latency_figure(clean, tmp / "figures" / "latency.png"):
            figs.append(("latency.png", "Milliseconds per window vs sampler steps (dotted: real time)."))
        if quality_figure(clean, tmp / "figures" / "quality.png"):
            figs.append(("quality.png", "Quality vs steps: FGD, SRA, mean speed, amplitude, jitter and FGD to DDPM-500 "
                                        "(dashed: DDPM-500; dotted: real motion)."))
        if denoiser_figure(clean, tmp / "figures" / "denoiser.png"):
            figs.append(("denoiser.png", "One-forward denoising of real test windows vs t: relative x0 error and "
                                         "speed of x̂0 over the real speed (dotted: ideal)."))
        if trace_figure(clean, tmp / "figures" / "traces.png"):
            figs.append(("traces.png", "The right forearm's direction over the first 6 s of one unseen speaker's "
                                       "speech: real motion, DDPM-500 and DDIM with each η (seed 0)."))
        (tmp / "bench.md").write_text(bench_markdown(clean, figs), encoding="utf-8")
        (tmp / "bench.json").write_text(json.dumps(clean, indent=2) + "\n", encoding="utf-8")
    return out
