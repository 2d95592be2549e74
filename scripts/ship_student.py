"""Ship a distilled run of the shipped ``model`` as the package's ``student`` and rewrite the manifest.

    .venv/bin/python scripts/ship_student.py DISTILL_RUN

DISTILL_RUN/model.safetensors (``cospeech train distill --model model``) -> src/cospeech/assets/models/
student.safetensors: the same weights (the fingerprint does not change), with the header's machine paths
replaced by what a user can act on (the teacher: the shipped name ``model``).  Its training record: the
optimizer steps and wall time of every stage, from each stage's scalars.  The other entries of
models.json stay as they are.
"""
import argparse
import json
import sys
from pathlib import Path

from cospeech import checkpoint, pretrained

DESCRIPTION = ("distilled 4-step student of 'model': its composite guidance in ONE forward per step (g_a, g_s "
               "and the style stay inputs), then progressive rounds 16 -> 8 -> 4 and the match stage against "
               "the teacher's DDPM-500")


def stage_record(run: Path, stage: dict) -> dict:
    rows = [json.loads(line) for line in (run / stage["stage"] / "scalars.jsonl").read_text().splitlines() if line]
    return {**stage, "wall_hours": round(rows[-1]["time"] / 3600, 3)}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path)
    a = p.parse_args()
    sd, info = checkpoint.load_state(a.run)
    teacher = checkpoint.read_info(pretrained.path("model"))
    if info.kind != "distilled" or info.extra.get("teacher_fingerprint") != teacher.fingerprint:
        sys.exit(f"ship_student: {info.path} is not a student of the shipped model ({teacher.fingerprint})")
    stages = [stage_record(a.run, s) for s in info.extra["stages"]]
    extra = {**info.extra, "teacher": "model", "stages": stages}
    dest = pretrained.ROOT / "student.safetensors"
    checkpoint.save(dest, sd, kind="distilled", cfg=info.config, state=info.state, extra=extra)
    if checkpoint.read_info(dest).fingerprint != info.fingerprint:
        sys.exit("ship_student: the weights changed on the way")
    old = pretrained.manifest()
    entries = {k: {f: v for f, v in e.items() if f in ("file", "description", "training")}
               for k, e in old["models"].items() if k != "student"}
    entries["student"] = {"file": dest.name, "description": DESCRIPTION,
                          "training": {"steps": sum(s["optimizer_steps"] for s in stages), "recipe": "distill",
                                       "wall_hours": round(sum(s["wall_hours"] for s in stages), 3),
                                       "stages": stages, "world_size": 1}}
    header = {k: v for k, v in old.items() if k not in ("format", "version", "models")}
    pretrained.write_manifest(pretrained.ROOT, {n: entries[n] for n in pretrained.NAMES if n in entries}, **header)
    size = sum((pretrained.ROOT / e["file"]).stat().st_size for e in entries.values())
    print(f"shipped student ({info.fingerprint}); {len(entries)} models, {size / 1e6:.1f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
