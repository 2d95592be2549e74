"""The benchmark's outputs: the readable table (:func:`format_table`) and the JSON file (:func:`write_json`).

JSON (see :func:`cospeech.benchmark.run_benchmark` for every key): floats
at full precision (so ``rtf == 2.0 / median_s`` holds exactly), NaN / inf
as null, written atomically (a temporary file renamed into place: a
failure never leaves a partial file, and an existing file is replaced only
by a complete one).
"""

from __future__ import annotations

import json
from pathlib import Path

from ..eval.report import jsonable
from ..io import atomic_write


def write_json(path: str | Path, result: dict) -> Path:
    """Write ``result`` (made JSON-safe) to ``path`` atomically; returns the path."""
    path = Path(path)
    with atomic_write(path, "w") as f:
        json.dump(jsonable(result), f, indent=2)
        f.write("\n")
    return path


def _num(v, fmt: str) -> str:
    return "—" if v is None else format(v, fmt)


def _table(header: list[str], rows: list[list[str]], right: set[int]) -> list[str]:
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(header)]

    def line(cells):
        return "  ".join(c.rjust(w) if i in right else c.ljust(w) for i, (c, w) in enumerate(zip(cells, widths)))

    return [line(header), line(["-" * w for w in widths]), *(line(r) for r in rows)]


QUALITY_HEADER = ["sampler", "steps", "η", "precision", "FGD", "FGD to DDPM", "SRA", "speed", "amplitude", "jitter",
                  "beat", "bar vs DDPM-500"]
DENOISER_HEADER = ["t", "noise s.d.", "x0 error prior", "x0 error ours", "speed ratio prior", "speed ratio ours"]


def _verdict(bar) -> str:
    if not bar:
        return "reference"
    return (f"{'meets' if bar['passes'] else 'misses'} (FGD ×{_num(bar['fgd_ratio'], '.2f')}, "
            f"SRA {_num(bar['sra_points'], '+.1f')} pts, speed ×{_num(bar['speed_ratio'], '.2f')}, "
            f"arm amp. ×{_num(bar.get('amplitude_ratio'), '.2f')})")


def quality_cells(q: dict) -> list[str]:
    """One quality row as the table's cells (:data:`QUALITY_HEADER`)."""
    return [q["sampler"], str(q["steps"]), f"{q.get('eta') or 0:g}", q.get("precision", "fp32"), _num(q["fgd"], ".3g"),
            _num(q["fgd_to_ddpm"], ".3g"), _num(q["sra"], ".1%"), _num(q["speed"], ".4f"),
            _num(q.get("amplitude"), ".4f"), _num(q.get("jitter"), ".1%"), _num(q["beat"], ".3f"), _verdict(q.get("bar"))]


def bar_line(summary) -> str:
    """One sentence: the bar and the fastest setting that meets it (or that none does)."""
    if not summary:
        return ""
    b = summary["bar"]
    rule = (f"bar against DDPM-500, both ways: FGD within {100 * b['fgd_rel']:.0f} %, SRA within "
            f"{b['sra_points']:g} points, speed within {100 * b['speed_rel']:.0f} %, arm amplitude within "
            f"{100 * b.get('amplitude_rel', 0):.0f} %")
    best = summary.get("fastest_passing")
    if best is None:
        return f"{rule}: no fast setting meets it"
    from .quality import setting_name
    return f"{rule}: fastest that meets it {setting_name(best)}"


def denoiser_cells(rows: list[dict]) -> list[list[str]]:
    """Denoiser-fidelity rows paired by t (:data:`DENOISER_HEADER`)."""
    by_t: dict[int, dict] = {}
    for r in rows:
        by_t.setdefault(r["t"], {})[r["model"]] = r
    out = []
    for t in sorted(by_t):
        p, o = by_t[t].get("prior", {}), by_t[t].get("ours", {})
        ns = (p or o).get("noise_std")
        out.append([str(t), _num(ns, ".3f"), _num(p.get("x0_rel_mse"), ".3f"), _num(o.get("x0_rel_mse"), ".3f"),
                    _num(p.get("speed_ratio"), ".2f"), _num(o.get("speed_ratio"), ".2f")])
    return out


def format_table(result: dict) -> str:
    """The readable report of a :func:`~cospeech.benchmark.run_benchmark` result (plain text)."""
    m = result["machine"]
    out = [f"cospeech bench: {m['cpu']}, {m['cores']} cores, {m['threads']} torch thread(s), torch {m['torch']}, "
           f"Python {m['python']}" + (f", load {m['load_avg']}" if m.get("load_avg") is not None else ""), ""]
    gen = result.get("generate") or []
    if gen:
        adv = result.get("window_advance_s", 2.0)
        out.append(f"Generation, one window (34 frames, advances {adv:.1f} s; {gen[0]['branches']} guidance branches "
                   "in one batched forward per step; RTF = advance / time)")
        rows = [[g["size"], g["sampler"], str(g["steps"]), g.get("precision", "fp32"), g.get("backend", "eager"),
                 f"{1000 * g['median_s']:.1f}", f"{g['rtf']:.2f}", "yes" if g["rtf"] >= 1 else "no",
                 str(g["repeats"])] for g in gen]
        out += _table(["size", "sampler", "steps", "precision", "backend", "ms/window", "RTF", "real time",
                       "windows"], rows, {2, 5, 6, 8})
        out.append("")
    if result.get("retarget_ms") is not None:
        out.append(f"Retargeting one 34-frame window to NAO's 8 arm joints: {result['retarget_ms']:.2f} ms")
    by_size = result.get("enroll_ms_by_size") or {}
    if by_size:
        out.append("Enrollment (144 frames -> 12 windows -> style encoder -> mean): "
                   + ", ".join(f"{k} {v:.2f} ms" for k, v in by_size.items()))
    out.append("")
    train = result.get("train") or []
    if train:
        out.append(f"Training throughput ({train[0]['size']} preset; forward + backward + Adam step, random batches)")
        rows = [[t["recipe"], str(t["batch"]), f"{t['windows_per_s']:.1f}", f"{1000 * t['step_s']:.0f}"] for t in train]
        out += _table(["recipe", "batch", "windows/s", "ms/step"], rows, {1, 2, 3})
        out.append("")
    quality = result.get("quality") or []
    if quality:
        real = result.get("quality_real") or {}
        out.append(f"Quality on the mocap validation people (ours; same speech and seeds; DDPM-500 = reference; "
                   f"chance SRA {_num(real.get('chance'), '.1%')})")
        rows = [quality_cells(q) for q in quality]
        if real:
            rows.append(["real motion", "", "", "", "—", "", _num(real.get("sra"), ".1%"), _num(real.get("speed"), ".4f"),
                         _num(real.get("amplitude"), ".4f"), _num(real.get("jitter"), ".1%"),
                         _num(real.get("beat"), ".3f"), ""])
        out += _table(QUALITY_HEADER, rows, {1, 2, 4, 5, 6, 7, 8, 9, 10})
        out.append(bar_line(result.get("quality_bar")))
        out.append("")
    den = result.get("denoiser") or []
    if den:
        out.append("Denoiser fidelity: real test windows noised to t and denoised in one forward (relative x0 error, "
                   "speed of x̂0 / real; see cospeech.benchmark.fidelity)")
        out += _table(DENOISER_HEADER, denoiser_cells(den), {0, 1, 2, 3, 4, 5})
        out.append("")
    for note in result.get("notes") or []:
        out.append(f"note: {note}")
    return "\n".join(out).rstrip() + "\n"
