"""How the (g_a, g_s) choice depends on the validation people: one row per `tune-guidance` record.

    .venv/bin/python scripts/operating_point_worlds.py OUT.json LABEL=GUIDANCE.json [LABEL=GUIDANCE.json ...]

GUIDANCE.json: the ``guidance.json`` that ``cospeech tune-guidance`` writes beside a model (its curves on
the ``val`` people of ``--data`` and of every ``--also-data`` world).  For each record and each (g_a, g_s)
of its grid: in how many worlds the point keeps the FGD at or below the prior's, is at human scale,
follows the speech and (a record tuned with a jitter ceiling) stays under it (the bounds of
``cospeech.eval.operating_point``), its mean score over the worlds, its arm amplitude, speed and speech r
(and jitter share, where the curves record it) per world as ratios to the real motion's, and the point the package's
rule chooses from those curves.  Only validation people are read.
"""
import json
import sys
from pathlib import Path

import numpy as np

from cospeech.eval.operating_point import bounds, choose_across, score_of


def worlds_of(rec: dict) -> tuple[list[str], list[dict]]:
    """The record's worlds (training world first) as ``{g_a: curve}`` each, with their names."""
    main = {float(rec["curve"]["g_a"]): rec["curve"]}
    main.update({float(a): c for a, c in (rec.get("other_curves") or {}).items()})
    names, curves = [rec["settings"].get("data") or "training world"], [main]
    for name, w in (rec.get("worlds") or {}).items():
        names.append(Path(name).name)
        curves.append({float(a): c for a, c in w["curves"].items()})
    return names, curves


def summary(rec: dict) -> dict:
    st = rec["settings"]
    names, worlds = worlds_of(rec)
    tables = [{(a, float(g)): (row, c) for a, c in cv.items() for g, row in c["points"].items()} for cv in worlds]
    tests = bounds(scale_tolerance=st["scale_tolerance"], coupling_floor=st["coupling_floor"],
                   jitter_ceiling=st.get("jitter_ceiling"))
    keys = ("arm_amplitude", "speed", "speech_r") + (("jitter",) if "jitter" in worlds[0][min(worlds[0])]["real"] else ())

    def ratios(a: float, g: float) -> dict:  # per world: the point's motion as ratios to the real motion's
        return {k: [float(np.mean(tb[(a, g)][0][k]) / tb[(a, g)][1]["real"][k]) for tb in tables] for k in keys}

    points = [{"g_a": a, "g_s": g, **{k: int(sum(bool(t(*tb[(a, g)])) for tb in tables)) for k, t in tests.items()},
               "score": float(np.mean([score_of(tb[(a, g)][0]) for tb in tables])), "ratios": ratios(a, g)}
              for a, g in sorted(tables[0])]
    g_a, g_s = choose_across(worlds, scale_tolerance=st["scale_tolerance"], coupling_floor=st["coupling_floor"],
                             jitter_ceiling=st.get("jitter_ceiling"))
    return {"worlds": names, "people": len(names) * len(rec["speakers"]), "seeds": st["seeds"],
            "chosen": {"g_a": g_a, "g_s": g_s}, "recorded": {"g_a": rec["g_a"], "g_s": rec["g_s"]},
            "source": rec.get("source"), "points": points}


def chosen_record(rec: dict) -> dict:
    """The chosen point of one ``guidance.json`` with its per-world bounds and score (a :func:`summary` row),
    the number of worlds, the model it tuned and the grid points that meet every bound in every world."""
    s = summary(rec)
    n, ch = len(s["worlds"]), s["chosen"]
    return {"source": s["source"], "worlds": n, "chosen": ch,
            "at_chosen": next(q for q in s["points"] if (q["g_a"], q["g_s"]) == (ch["g_a"], ch["g_s"])),
            "points_passing_everywhere": [[q["g_a"], q["g_s"]] for q in s["points"]
                                          if all(q[k] == n for k in ("fgd", "scale", "coupling", "jitter") if k in q)]}


def report_args(doc: str, record: str):
    """A trial report's command line: ``OUT.json --commands CMDS.json --<record> FILE --tuning LABEL=GUIDANCE.json
    ...``; returns ``(args, [(label, path), ...])``, or None after a one-line error (the caller exits 2)."""
    import argparse

    p = argparse.ArgumentParser(description=doc.splitlines()[0])
    p.add_argument("out", type=Path)
    p.add_argument("--commands", type=Path, required=True)
    p.add_argument(f"--{record}", type=Path, required=True)
    p.add_argument("--tuning", nargs="+", required=True)
    a = p.parse_args()
    pairs = tuning_inputs(a.tuning, (a.commands, getattr(a, record)))
    return None if pairs is None else (a, pairs)


def write_record(path: Path, record: dict) -> int:
    """Write a trial's JSON record (its folder made) and say so on stderr; returns the exit status 0."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=1))
    print(f"wrote {path}", file=sys.stderr)
    return 0


def tuning_inputs(tuning: list[str], files) -> list[tuple[str, Path]] | None:
    """The ``LABEL=GUIDANCE.json`` pairs of a report's ``--tuning``, after checking that they and ``files``
    exist; None after a one-line error on stderr (the caller exits 2)."""
    if any("=" not in t for t in tuning):
        print("error: --tuning takes LABEL=GUIDANCE.json", file=sys.stderr)
        return None
    pairs = [(t.split("=", 1)[0], Path(t.split("=", 1)[1])) for t in tuning]
    for f in (*files, *(q for _, q in pairs)):
        if not Path(f).is_file():
            print(f"error: no such file: {f}", file=sys.stderr)
            return None
    return pairs


def main() -> int:
    if len(sys.argv) < 3 or any("=" not in a for a in sys.argv[2:]):
        print("usage: operating_point_worlds.py OUT.json LABEL=GUIDANCE.json [...]", file=sys.stderr)
        return 2
    out = {}
    for arg in sys.argv[2:]:
        label, path = arg.split("=", 1)
        if not Path(path).is_file():
            print(f"error: no such file: {path}", file=sys.stderr)
            return 2
        out[label] = summary(json.loads(Path(path).read_text()))
        c = out[label]["chosen"]
        print(f"{label}: {len(out[label]['worlds'])} worlds -> g_a {c['g_a']:g}, g_s {c['g_s']:g}", file=sys.stderr)
    Path(sys.argv[1]).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
