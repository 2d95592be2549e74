"""One record of the low-pass guidance trial (validation people only), for docs/MODEL_CARD.md.

    .venv/bin/python scripts/guidance_lowpass_report.py OUT.json --commands CMDS.json --compare CMP.json
        --tuning RUN=GUIDANCE.json [RUN=GUIDANCE.json ...]

GUIDANCE.json: the ``guidance.json`` of ``cospeech tune-guidance`` (the shipped options, and
``--guidance-lowpass σ``) for the tuned run RUN, summarised by ``scripts/operating_point_worlds.py``.
CMP.json: ``scripts/compare_refinements.py ... --point own`` on those tuned runs (each at its own
g_a, g_s and σ; the ``val`` people of each world, the shipped instruments, with jitter).  CMDS.json:
``{what: command line}`` as run.  The rule the trial was judged by was set before the tuning ran:
adopt σ only if its chosen point scores at most 1 point below the shipped one's and its largest
jitter ratio over the worlds is at least 0.3 lower.
"""
import json
import sys
from pathlib import Path

from operating_point_worlds import chosen_record, report_args, write_record

from cospeech import checkpoint as ckpt

#: the adoption rule, fixed before the trial: score within this many points of the shipped one's ...
SCORE_SLACK = 1.0
#: ... and the largest jitter ratio over the worlds lower by at least this much
JITTER_GAIN = 0.3


def main() -> int:
    parsed = report_args(__doc__, "compare")
    if parsed is None:
        return 2
    a, pairs = parsed
    cmp = json.loads(a.compare.read_text())
    if cmp.get("g_a") is not None:
        print("error: --compare must be measured with --point own (each run at its own point)", file=sys.stderr)
        return 2
    runs = {}
    for run, path in pairs:
        if run not in cmp["metrics"]:
            print(f"error: {run} is not among the compared runs ({', '.join(cmp['metrics'])})", file=sys.stderr)
            return 2
        c = chosen_record(json.loads(path.read_text()))
        sigma = ckpt.read_info(run).config.diffusion.guidance_lowpass
        m = {Path(w).name: v for w, v in cmp["metrics"][run].items()}
        runs[run] = {"sigma": sigma, **{k: v for k, v in c.items() if k != "source"},
                     "metrics": m, "max_jitter_x": max(v["jitter_x"][0] for v in m.values())}
    base = next((r for r in runs.values() if r["sigma"] == 0), None)
    if base is None:
        print("error: one --tuning run must be the plain guidance (σ 0), the reference", file=sys.stderr)
        return 2
    for r in runs.values():
        r["adopt"] = bool(r["sigma"] > 0 and r["at_chosen"]["score"] >= base["at_chosen"]["score"] - SCORE_SLACK / 100
                          and r["max_jitter_x"] <= base["max_jitter_x"] - JITTER_GAIN)
    out = {"split": cmp["split"], "domain": cmp["domain"], "seeds": cmp["seeds"], "instruments": cmp["instruments"],
           "rule": {"score_slack_points": SCORE_SLACK, "jitter_gain": JITTER_GAIN}, "runs": runs,
           "commands": json.loads(a.commands.read_text())}
    return write_record(a.out, out)


if __name__ == "__main__":
    sys.exit(main())
