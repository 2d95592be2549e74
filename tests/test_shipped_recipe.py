"""`cospeech demo --retrain` runs the recipe of the shipped models: the manifest script's numbers."""

import re
from pathlib import Path

from cospeech.pipeline.settings import RETRAIN, SHIPPED_RECIPE, SHIPPED_REFINE_OVERRIDES, SHIPPED_TUNING

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "train_shipped.sh"


def _defaults() -> dict[str, str]:
    return dict(re.findall(r"^(\w+)=\$\{\1:-([^}]*)\}$", SCRIPT.read_text(), flags=re.M))


def test_retrain_matches_the_manifest_script():
    d = _defaults()
    # the shipped prior is the run's raw weights (the EMA copy kept aside): a run without EMA
    assert SHIPPED_RECIPE["prior"] == {"max_steps": int(d["PRIOR_STEPS"])}
    assert "raw weights" in SCRIPT.read_text()
    # ... and the refinement freezes those raw weights, not the EMA copy the prior run's model.safetensors holds
    text = SCRIPT.read_text()
    assert "--set train.ema=" in text.split("train prior", 1)[1].split("\n\n", 1)[0]
    assert 'PRIOR_RAW="$RUNS/prior/snapshots/raw/step_$(printf %07d "$PRIOR_STEPS").safetensors"' in text
    assert 'train refine --prior "$PRIOR_RAW"' in text
    assert SHIPPED_RECIPE["refine"] == {"max_steps": int(d["REFINE_STEPS"])}
    refine = text.split("train refine", 1)[1].split("\n\n", 1)[0].split("\nrun ", 1)[0]
    assert re.findall(r"--set (\S+)", refine) == list(SHIPPED_REFINE_OVERRIDES) == list(RETRAIN.refine_overrides)
    for name, key in (("encoder", "ENCODER_EPOCHS"), ("fgd", "FGD_EPOCHS"), ("judge", "JUDGE_EPOCHS"),
                      ("judge_robot", "JUDGE_EPOCHS")):
        assert RETRAIN.epochs[name] == int(d[key]), name
    assert RETRAIN.world == "demo" and "--preset demo" in SCRIPT.read_text()
    assert RETRAIN.train_args == SHIPPED_RECIPE and not RETRAIN.shipped
    # the operating point is chosen as the manifest chose it
    tune = re.search(r"tune-guidance (.*?) --quiet", SCRIPT.read_text().replace("\\\n", " "), flags=re.S).group(1)
    opts = dict(re.findall(r"--([\w-]+) (\S+)", tune))
    nums = lambda v: tuple(float(x) for x in v.split(","))  # noqa: E731
    assert {"tune_grid": nums(opts["grid"]), "tune_g_a_grid": nums(opts["g-a-grid"]),
            "tune_scale_tolerance": float(opts["scale-tolerance"]), "tune_seeds": int(opts["seeds"]),
            "tune_coupling_floor": float(opts["coupling-floor"]), "tune_jitter_ceiling": float(opts["jitter-ceiling"]),
            "tune_max_eval_seconds": float(opts["max-eval-seconds"]),
            "tune_worlds": tuple(int(k) - int(d["WORLD_SEED"]) for k in d["TUNE_WORLDS"].split())} == SHIPPED_TUNING
    assert '"${ALSO[@]}"' in tune and "--also-data" in text
    assert {k: getattr(RETRAIN, k) for k in SHIPPED_TUNING} == SHIPPED_TUNING


def test_the_torch_requirement_is_a_range():
    """An exact pin would make `pip install .` replace a user's own torch (scripts/check_install.sh checks a
    real install); the requirement must admit every torch 2.x from 2.1 on."""
    import tomllib
    from packaging.requirements import Requirement
    deps = tomllib.loads((SCRIPT.parents[1] / "pyproject.toml").read_text())["project"]["dependencies"]
    torch = [Requirement(d) for d in deps if Requirement(d).name == "torch"]
    assert len(torch) == 1 and not any(s.operator in ("==", "===", "~=") for s in torch[0].specifier)
    assert all(torch[0].specifier.contains(v) for v in ("2.1.0", "2.5.1", "2.13.0")) and not torch[0].specifier.contains("3.0.0")
