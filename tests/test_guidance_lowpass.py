"""Low-pass guidance (``diffusion.guidance_lowpass``): the combination, its exact identities, the loader,
the CLI flag, the refusals, and its effect on a model's jitter."""

import argparse
import json

import numpy as np
import pytest
import torch

from cospeech.config import build_config, check_lowpass
from cospeech.diffusion import composite_guidance
from cospeech.diffusion.guidance import temporal_lowpass
from cospeech.errors import UserError
from cospeech.eval.metrics import jitter_share
from cospeech.eval.protocol import EvalConfig
from cospeech.generation import MODEL, load_generator
from cospeech.io import load_motion
from test_load_generator import FAST, N, _run, cpu_without_bf16_units, speech  # noqa: F401  (fixture)
from test_style import cli

B, T, D = 2, 34, 6


def _fixed(e: torch.Tensor):
    """A branch function returning the stacked branches ``e: (K, B, T, D)`` whatever x_t."""
    return lambda xs, ts: e.reshape(-1, *e.shape[2:]).clone()


def _x():
    return torch.zeros(B, T, D, dtype=torch.float64)


def test_lowpass_filter_keeps_constants_and_damps_alternation():
    c = torch.full((1, T, 2), 0.7, dtype=torch.float64)
    assert torch.allclose(temporal_lowpass(c, 1.5), c, atol=1e-15, rtol=0)
    alt = torch.tensor([(-1.0) ** i for i in range(T)], dtype=torch.float64).reshape(1, T, 1)
    assert temporal_lowpass(alt, 1.0)[:, 4:-4].abs().max() < 0.02  # the Nyquist frequency: all but gone
    assert temporal_lowpass(alt, 0.0) is alt
    ramp = torch.arange(T, dtype=torch.float64).reshape(1, T, 1)
    assert torch.allclose(temporal_lowpass(ramp, 1.0)[:, 3:-3], ramp[:, 3:-3], atol=1e-12)  # a line passes inside
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="sigma"):
            temporal_lowpass(c, bad)


def test_lowpass_guidance_is_the_combination_with_filtered_extrapolations():
    g = torch.Generator().manual_seed(0)
    e = torch.randn(3, B, T, D, generator=g, dtype=torch.float64)
    t = torch.tensor([5, 300])
    ga, gs, sig = 3.0, 4.0, 1.5
    out = composite_guidance(_fixed(e), ga, gs, lowpass=sig)(_x(), t)
    want = e[2] + (ga - 1) * temporal_lowpass(e[1] - e[0], sig) + (gs - 1) * temporal_lowpass(e[2] - e[1], sig)
    assert torch.allclose(out, want, atol=1e-13, rtol=0)
    plain = composite_guidance(_fixed(e), ga, gs)(_x(), t)
    assert not torch.allclose(out, plain, atol=1e-3)
    # differences constant in time pass the filter: the plain combination, up to rounding
    k = e[:, :, :1].expand(-1, -1, T, -1).clone()
    k[2] = k[1] + 0.3
    k[0] = k[1] - 0.2
    k = k + torch.randn(1, B, T, D, generator=g, dtype=torch.float64)  # shared detail, identical in every branch
    assert torch.allclose(composite_guidance(_fixed(k), ga, gs, lowpass=sig)(_x(), t),
                          composite_guidance(_fixed(k), ga, gs)(_x(), t), atol=1e-12, rtol=0)
    # two branches (no style): eps1 + (g_a - 1) LP(eps1 - eps0)
    two = composite_guidance(_fixed(e[:2]), ga, None, lowpass=sig)(_x(), t)
    assert torch.allclose(two, e[1] + (ga - 1) * temporal_lowpass(e[1] - e[0], sig), atol=1e-13, rtol=0)


def test_lowpass_guidance_keeps_the_exact_identities():
    g = torch.Generator().manual_seed(1)
    e = torch.randn(3, B, T, D, generator=g, dtype=torch.float64)
    t = torch.tensor([5, 300])
    same = e.clone()
    same[2] = same[1]  # a zero-initialised adapter: the style term is exactly zero, for any g_s
    two = composite_guidance(_fixed(same[:2]), 3.0, None, lowpass=1.0)(_x(), t)
    for gs in (0.0, 3.0, -2.0):
        assert torch.equal(composite_guidance(_fixed(same), 3.0, gs, lowpass=1.0)(_x(), t), two)
    # g_a = g_s = 1: no extrapolation at all, the style-conditional branch itself
    assert torch.equal(composite_guidance(_fixed(e), 1.0, 1.0, lowpass=2.0)(_x(), t), e[2])
    # the guidance interval: above g_s_max_t the style weight is 1 (no style extrapolation)
    out = composite_guidance(_fixed(e), 3.0, 4.0, g_s_max_t=100, lowpass=1.0)(_x(), t)
    full = composite_guidance(_fixed(e), 3.0, 4.0, lowpass=1.0)(_x(), t)
    audio_only = e[2] + 2.0 * temporal_lowpass(e[1] - e[0], 1.0)
    assert torch.equal(out[0], full[0]) and torch.allclose(out[1], audio_only[1], atol=1e-13, rtol=0)
    for bad in (-0.5, float("nan")):
        with pytest.raises(ValueError, match="lowpass"):
            composite_guidance(_fixed(e), 3.0, 4.0, lowpass=bad)


@pytest.mark.parametrize("bad", [-1, 6, float("nan"), "x", True])
def test_bad_lowpass_is_a_one_line_user_error(bad):
    with pytest.raises(UserError, match="guidance_lowpass") as e:
        check_lowpass(bad)
    assert "\n" not in str(e.value)
    with pytest.raises(UserError, match="guidance_lowpass"):
        EvalConfig(guidance_lowpass=bad)
    if not isinstance(bad, (str, bool)):
        with pytest.raises(UserError, match="diffusion.guidance_lowpass"):
            build_config(overrides=[f"diffusion.guidance_lowpass={bad}"])


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("lowpass")
    _run(root / "plain")
    _run(root / "lp", ["diffusion.guidance_lowpass=1.5"])
    return root


def test_the_checkpoint_lowpass_reaches_the_sampler(runs):
    audio = speech(N)
    lp = load_generator(runs / "lp", **FAST)
    assert lp.options["guidance_lowpass"] == 1.5
    assert load_generator(runs / "plain", **FAST).options["guidance_lowpass"] == 0.0
    assert load_generator(runs / "lp", guidance_lowpass=MODEL).options["guidance_lowpass"] == 1.5
    same = load_generator(runs / "plain", guidance_lowpass=1.5, **FAST)
    # same weights (seed 0 in _run), so the checkpoint's σ and the override give the same motion
    out, info = lp.generate(audio, return_info=True)
    assert info["guidance_lowpass"] == 1.5
    assert np.array_equal(out, same.generate(audio))
    assert not np.allclose(out, load_generator(runs / "plain", **FAST).generate(audio), atol=1e-5)
    assert np.array_equal(load_generator(runs / "lp", guidance_lowpass=0, **FAST).generate(audio),
                          load_generator(runs / "plain", **FAST).generate(audio))
    with pytest.raises(UserError, match="guidance_lowpass"):
        load_generator(runs / "plain", guidance_lowpass=-1)


def test_generate_cli_guidance_lowpass(runs, tmp_path, capsys):
    from cospeech.audio import save_wav
    save_wav(tmp_path / "a.wav", speech(N))
    base = ["generate", "--audio", str(tmp_path / "a.wav"), "--model", str(runs / "lp"), "--prior-only",
            "--sampler", "ddim", "--steps", "4", "--eta", "0", "--quiet"]
    for flag, want in ((None, 1.5), ("0", 0.0), ("0.8", 0.8)):
        out = tmp_path / f"{flag}.npz"
        assert cli([*base, "--out", str(out), *(["--guidance-lowpass", flag] if flag else [])]) == 0
        m = load_motion(out)
        assert json.loads(str(m.extra["generation"]))["guidance_lowpass"] == want
        api = load_generator(runs / "lp", None, guidance_lowpass=want, **FAST)
        assert np.array_equal(api.generate(m.extra["audio"]), m.dirvec)
    capsys.readouterr()
    assert cli([*base, "--out", str(tmp_path / "bad.npz"), "--guidance-lowpass", "-2"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--guidance-lowpass must be a σ in frames" in err, err
    assert not (tmp_path / "bad.npz").exists()
    from cospeech.cli import build_parser
    ev = build_parser().parse_args(["evaluate", "--data", "d", "--out", "o", "--guidance-lowpass", "1"])
    assert ev.guidance_lowpass == 1.0


def test_a_student_and_its_distillation_refuse_it(runs):
    from cospeech.training.recipes.distill import _teacher
    with pytest.raises(UserError, match="guidance_lowpass .* is not distilled"):
        _teacher(runs / "lp")
    _teacher(runs / "plain")  # a plain teacher is fine


def test_lowpass_guidance_lowers_the_shipped_models_jitter():
    """The effect the option is for: on the shipped model at its operating point, the same speech and
    noise with σ 1.5 gives motion with a smaller jitter share (power above 2 Hz) than without."""
    from cospeech.skeleton import ARM_COLUMNS
    audio = speech(16000 * 8, seed=2) * np.sin(np.linspace(0, 20, 16000 * 8)).astype(np.float32)
    style = np.random.default_rng(0).standard_normal(256).astype(np.float32) * 0.5
    kw = dict(sampler="dpm_solver_pp_sde", steps=15, seed=0)
    plain = load_generator("model", style, **kw).generate(audio)
    lp = load_generator("model", style, guidance_lowpass=1.5, **kw).generate(audio)
    jp, jl = (jitter_share(m, ARM_COLUMNS) for m in (plain, lp))
    assert jl < 0.8 * jp, (jl, jp)
    assert np.abs(plain - lp).max() > 1e-3
