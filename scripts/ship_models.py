"""Copy the final runs of scripts/train_shipped.sh into the package and write its manifest.

    .venv/bin/python scripts/ship_models.py RUNS_DIR [--keep fgd,judge,judge_robot]

RUNS/{model,fgd,judge,judge_robot}/model.safetensors -> src/cospeech/assets/models/<name>.safetensors
(bit for bit), and as prior.safetensors the very checkpoint the refinement froze (the refined run
records its path and fingerprint: for an EMA prior run, a raw snapshot, RUN/snapshots/raw/step_N) and src/cospeech/assets/models/models.json (cospeech.pretrained: SHA-256, kind,
parameters, fingerprint, what each is, how it was trained: steps and wall time from the run).
``--keep``: models that were not retrained keep their shipped file and training record (RUNS needs no
run for them); the evaluators are kept this way when only the generators are retrained.
"""
import argparse
import json
import shutil
import sys
from pathlib import Path

from cospeech import checkpoint, pretrained
from cospeech.data.world.build import WORLD_VERSION
from cospeech.data.world.population import POPULATION_VERSION

DESCRIPTIONS = {
    "model": "personalized: frozen prior + style encoder E_phi + zero-initialised adapters, with its tuned g_a and g_s",
    "prior": "audio-conditioned diffusion prior (x0-prediction, 500-step schedule)",
    "fgd": "motion autoencoder for the Frechet gesture distance",
    "judge": "SRA judge, human space (speaker classifier, independent of E_phi)",
    "judge_robot": "SRA judge, NAO robot space (8 arm joints)",
}
SOURCE = {"model": "model", "prior": "prior", "fgd": "fgd", "judge": "judge", "judge_robot": "judge_robot"}


def training_record(run: Path, weights: Path | None = None) -> dict:
    """Steps, epochs, recipe and wall hours of the checkpoint ``weights`` (default: the run's own) of ``run``."""
    info = checkpoint.read_info(weights or run)
    rec = {"steps": info.state.get("step"), "epochs": info.state.get("epoch"), "recipe": info.extra.get("recipe")}
    scal = run / "scalars.jsonl"
    if scal.is_file():  # the wall time at the shipped checkpoint's step (a run may have gone on past it)
        rows = [json.loads(line) for line in scal.read_text().splitlines() if line.strip()]
        upto = [r for r in rows if rec["steps"] is None or r["step"] <= rec["steps"]] or rows
        rec["wall_hours"] = round(upto[-1]["time"] / 3600, 3)
    cfg = run / "config.json"
    if cfg.is_file():
        rec["world_size"] = json.loads(cfg.read_text()).get("world_size")
    return rec


def frozen_prior(model: Path, prior_run: Path) -> Path:
    """The prior checkpoint the personalized ``model`` froze; it must lie in ``prior_run`` and match the
    fingerprint the refinement recorded."""
    extra = checkpoint.read_info(model).extra
    path = Path(extra["prior"]).resolve()
    if prior_run.resolve() not in path.parents:
        sys.exit(f"ship_models: {model} froze {path}, which is not in {prior_run}")
    if checkpoint.read_info(path).fingerprint != extra["prior_fingerprint"]:
        sys.exit(f"ship_models: {path} no longer has the fingerprint {model} recorded")
    return path


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", type=Path)
    p.add_argument("--keep", default="", help="comma-separated names whose shipped file and record stay")
    a = p.parse_args()
    runs, keep = a.runs, [k for k in a.keep.split(",") if k]
    dest = pretrained.ROOT
    dest.mkdir(parents=True, exist_ok=True)
    old = json.loads((dest / pretrained.MANIFEST).read_text())["models"] if keep else {}
    if set(keep) - set(old):
        sys.exit(f"ship_models: --keep {','.join(sorted(set(keep) - set(old)))}: not shipped now")
    entries = {k: {f: old[k][f] for f in ("file", "description", "training")} for k in keep}
    for name, src in SOURCE.items():
        if name in keep:
            continue
        f = checkpoint.read_info(runs / src).path
        if name == "prior":
            f = frozen_prior(runs / "model", runs / src)
        shutil.copyfile(f, dest / f"{name}.safetensors")
        # the tuned run is a copy of the refined one (of its final model or of a snapshot): its training is
        # the refinement's up to the step of the copied weights
        trained = runs / ("refined" if name == "model" else src)
        entries[name] = {"file": f"{name}.safetensors", "description": DESCRIPTIONS[name],
                         "training": training_record(trained, f if name in ("prior", "model") else None)}
    entries = {n: entries[n] for n in SOURCE}  # the manifest's order
    world = json.loads((runs / "world" / "corpus.json").read_text()).get("meta", {}).get("world", {})
    pretrained.write_manifest(dest, entries, world={"preset": world.get("preset", {}).get("name", "demo"),
                                                    "seed": world.get("seed", 0), "version": WORLD_VERSION},
                              population=POPULATION_VERSION, recipe="scripts/train_shipped.sh")
    size = sum((dest / e["file"]).stat().st_size for e in entries.values())
    print(f"shipped {len(entries)} models, {size / 1e6:.1f} MB -> {dest}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
