"""One record of the refinement-identities trial (validation people only), for docs/MODEL_CARD.md.

    .venv/bin/python scripts/refine_domain_report.py OUT.json --commands CMDS.json --refine CMP.json
        --tuning LABEL=GUIDANCE.json [LABEL=GUIDANCE.json ...]

CMP.json: what ``scripts/compare_refinements.py`` writes (personalized models at one (g_a, g_s), the
``val`` people of each world, the shipped instruments).  GUIDANCE.json: the ``guidance.json`` of
``cospeech tune-guidance`` on those people, summarised by ``scripts/operating_point_worlds.py``.
CMDS.json: ``{what: command line}`` as run.  Each model is labelled from its own header: the capture
domain its refinement read (``cospeech train refine --domain``; every domain when it has none), the
number of identities and windows, and its step.
"""
import json
import sys
from pathlib import Path

from operating_point_worlds import chosen_record, report_args, write_record

from cospeech import checkpoint as ckpt


def label(path: str) -> str:
    info = ckpt.read_info(path)
    return f"{info.extra.get('domain') or 'every'} domain, step {info.state['step']}"


def identities(path: str) -> dict:
    """How many identities and windows the refinement of ``path`` learned from (from its corpus)."""
    from cospeech.data.corpus import Corpus

    extra = ckpt.read_info(path).extra
    clips = [c for c in Corpus(extra["corpus"]).clips() if c.split in extra["split"]
             and (extra.get("domain") is None or c.domain == extra["domain"])]
    return {"identities": len({c.speaker for c in clips}) - len(extra.get("val_speakers") or []),
            "windows": extra["windows"]}


def main() -> int:
    parsed = report_args(__doc__, "refine")
    if parsed is None:
        return 2
    a, pairs = parsed
    rec = json.loads(a.refine.read_text())
    metrics = {label(m): {Path(w).name: v for w, v in per.items()} for m, per in rec["metrics"].items()}
    data = {label(m): identities(m) for m in rec["metrics"]}
    tuning = {}
    for name, path in pairs:
        c = chosen_record(json.loads(path.read_text()))
        tuning[name] = {"model": label(c.pop("source")), **c}
    out = {"split": rec["split"], "domain": rec["domain"], "seeds": rec["seeds"], "g_a": rec["g_a"], "g_s": rec["g_s"],
           "instruments": rec["instruments"], "metrics": metrics, "data": data, "tuning": tuning,
           "commands": json.loads(a.commands.read_text())}
    return write_record(a.out, out)


if __name__ == "__main__":
    sys.exit(main())
