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
import argparse
import json
import sys
from pathlib import Path

from operating_point_worlds import chosen_record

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
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", type=Path)
    p.add_argument("--commands", type=Path, required=True)
    p.add_argument("--refine", type=Path, required=True)
    p.add_argument("--tuning", nargs="+", required=True)
    a = p.parse_args()
    if any("=" not in t for t in a.tuning):
        print("error: --tuning takes LABEL=GUIDANCE.json", file=sys.stderr)
        return 2
    for f in (a.commands, a.refine, *(t.split("=", 1)[1] for t in a.tuning)):
        if not Path(f).is_file():
            print(f"error: no such file: {f}", file=sys.stderr)
            return 2
    rec = json.loads(a.refine.read_text())
    metrics = {label(m): {Path(w).name: v for w, v in per.items()} for m, per in rec["metrics"].items()}
    data = {label(m): identities(m) for m in rec["metrics"]}
    tuning = {}
    for t in a.tuning:
        name, path = t.split("=", 1)
        c = chosen_record(json.loads(Path(path).read_text()))
        tuning[name] = {"model": label(c.pop("source")), **c}
    out = {"split": rec["split"], "domain": rec["domain"], "seeds": rec["seeds"], "g_a": rec["g_a"], "g_s": rec["g_s"],
           "instruments": rec["instruments"], "metrics": metrics, "data": data, "tuning": tuning,
           "commands": json.loads(a.commands.read_text())}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(out, indent=1))
    print(f"wrote {a.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
