import json

import pytest

from cospeech.config import build_config, config_from_dict, parse_override, preset
from cospeech.errors import UserError


def test_presets():
    assert preset("paper").denoiser.width == 512 and preset("paper").denoiser.depth == 8
    assert preset("paper").denoiser.heads == 8
    assert preset("tiny").denoiser.width < 512
    assert preset("tiny").diffusion.steps == 500 and preset("tiny").diffusion.g_a == 1.15
    with pytest.raises(UserError, match="unknown preset"):
        preset("huge")


def test_frozen():
    cfg = preset("tiny")
    with pytest.raises(Exception):
        cfg.denoiser.width = 3


def test_overrides():
    cfg = build_config(overrides=["denoiser.width=256", "train.betas=0.9,0.99", "style.variational=true",
                                  "diffusion.g_s=4.5"])
    assert cfg.denoiser.width == 256 and cfg.train.betas == (0.9, 0.99)
    assert cfg.style.variational is True and cfg.diffusion.g_s == 4.5
    assert parse_override("a.b=c") == {"a": {"b": "c"}}


@pytest.mark.parametrize("bad,msg", [
    ("denoiser.widht=3", "unknown config key"),
    ("nosuch.x=1", "unknown config key"),
    ("denoiser.width=abc", "integer"),
    ("denoiser.width=2.5", "integer"),
    ("denoiser=3", "mapping"),
    ("width", "section.key=value"),
    ("style.variational=maybe", "true/false"),
    ("train.betas=1", "2 values"),
])
def test_override_errors(bad, msg):
    with pytest.raises(UserError, match=msg):
        build_config(overrides=[bad])


def test_file_and_round_trip(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("preset: paper\ntrain: {epochs: 3}\n")
    cfg = build_config(file=f, overrides=["train.epochs=4"])
    assert cfg.preset == "paper" and cfg.train.epochs == 4 and cfg.denoiser.width == 512
    again = config_from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert again == cfg
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"denoiser": {"depth": 2, "colour": "red"}}))
    with pytest.raises(UserError, match="colour"):
        build_config(file=bad)
    with pytest.raises(UserError, match="no such config"):
        build_config(file=tmp_path / "missing.yaml")


def test_cli_config_accepts_a_preset_name(tmp_path):
    import argparse
    from cospeech.cli.common import add_config_args, config_from_args
    p = argparse.ArgumentParser()
    add_config_args(p)
    assert config_from_args(p.parse_args(["--config", "paper"])).denoiser.width == 512
    f = tmp_path / "c.json"
    f.write_text('{"preset": "paper", "denoiser": {"depth": 2}}')
    cfg = config_from_args(p.parse_args(["--config", str(f), "--set", "denoiser.width=64"]))
    assert (cfg.denoiser.depth, cfg.denoiser.width) == (2, 64)
    with pytest.raises(UserError, match="disagree"):
        config_from_args(p.parse_args(["--config", "paper", "--preset", "tiny"]))


def test_ddim_eta_options_and_its_errors():
    from cospeech.config import ddim_eta_options
    from cospeech.eval.protocol import EvalConfig
    assert ddim_eta_options(0.0, "ddpm") is None and ddim_eta_options(0, "ddim") is None
    assert ddim_eta_options(1, "ddim") == {"eta": 1.0}
    for eta, sampler in ((-0.5, "ddim"), (float("nan"), "ddim"), (float("inf"), "ddim"), (1.0, "dpm_solver_pp"), (1.0, "dpm_solver_pp_sde"),
                         (0.3, "ddpm")):
        with pytest.raises(UserError, match="--eta must be a number >= 0 and goes with the ddim sampler"):
            ddim_eta_options(eta, sampler)
    assert EvalConfig(sampler="ddim", eta=1.0).eta == 1.0
    with pytest.raises(UserError, match="^eta must be"):
        EvalConfig(sampler="ddpm", steps=None, eta=1.0)


def test_sampling_choice_fills_in_each_samplers_defaults():
    from cospeech.config import DEFAULT_SAMPLER, sampling_choice
    assert DEFAULT_SAMPLER == "dpm_solver_pp_sde"
    assert sampling_choice(DEFAULT_SAMPLER) == (15, 0.0)
    assert sampling_choice("ddim") == (15, 1.0)
    assert sampling_choice("ddim", 10, 0) == (10, 0.0)
    assert sampling_choice("ddpm") == (None, 0.0)
    assert sampling_choice("dpm_solver_pp") == (10, 0.0)
    assert sampling_choice("dpm_solver_pp", 4) == (4, 0.0)


@pytest.mark.parametrize("args, needle", [(("euler",), "unknown sampler"), (("ddim", 0), "--steps must be >= 1"),
                                          (("ddim", None, -0.5), ">= 0"), (("ddpm", None, 1.0), "ddim sampler"),
                                          (("ddim", None, float("nan")), ">= 0")])
def test_sampling_choice_errors(args, needle):
    from cospeech.config import sampling_choice
    with pytest.raises(UserError, match=needle):
        sampling_choice(*args)


def test_eval_config_records_the_samplers_defaults():
    from cospeech.eval.protocol import EvalConfig
    c = EvalConfig()
    assert (c.sampler, c.steps, c.eta) == ("dpm_solver_pp_sde", 15, 0.0)
    assert (EvalConfig(sampler="ddim").steps, EvalConfig(sampler="ddim").eta) == (15, 1.0)
    assert (EvalConfig(sampler="ddpm").steps, EvalConfig(sampler="ddpm").eta) == (None, 0.0)
    assert EvalConfig(steps=10, eta=0.0).eta == 0.0
