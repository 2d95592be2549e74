"""The one loader (cospeech.generation.load_generator) and the style-guidance interval g_s_max_t end to end:
checkpoint config -> loader -> generation, overrides, validation, CLI flags, GesturePipeline."""

import argparse
import json

import numpy as np
import pytest
import torch

from cospeech import checkpoint
from cospeech.config import DEFAULT_SMOOTH, JITTER_MATCH_FACTOR, DiffusionConfig, build_config
from cospeech.diffusion import schedule_of
from cospeech.enrollment import enroll_style
from cospeech.errors import UserError
from cospeech.generation import MODEL, generate, load_generator
from cospeech.io import load_motion, save_motion
from cospeech.models import build_personalized
from cospeech.style import load_style, save_style
from conftest import smooth_dirvec
from test_style import SMALL, cli


@pytest.fixture(autouse=True)
def cpu_without_bf16_units(monkeypatch):
    """``--precision auto`` (the CLI's default) picks bf16 on a CPU with bf16 units; these tests compare
    the CLI bit for bit with fp32 API calls, so they run as on a CPU without them, whatever this one has."""
    import cospeech.generation.window as W
    monkeypatch.setattr(W, "cpu_flags", lambda path="/proc/cpuinfo": set())


N = 40_000  # 37 frames, 2 windows
FAST = dict(sampler="ddim", steps=4)  # t = 499, 374, 249, 124


def speech(n, seed=0):
    return (0.1 * np.random.default_rng(seed).normal(size=n)).astype(np.float32)


def _run(path, overrides=(), seed=0):
    cfg = build_config(overrides=[*SMALL, *overrides])
    torch.manual_seed(seed)
    m = build_personalized(cfg)
    with torch.no_grad():
        g = torch.Generator().manual_seed(1)
        for p in m.denoiser.adapter.parameters():
            p.add_(0.2 * torch.randn(p.shape, generator=g))
    path.mkdir(parents=True, exist_ok=True)
    checkpoint.save(path / "model.safetensors", m, kind="personalized", cfg=cfg)
    return m, cfg


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    root = tmp_path_factory.mktemp("loader")
    _run(root / "plain")
    _run(root / "interval", ["diffusion.g_s_max_t=300", "diffusion.g_s=4.0"], seed=1)
    checkpoint.save(root / "prior.safetensors", _run(root / "tmp")[0].prior, kind="prior",
                    cfg=build_config(overrides=SMALL))
    save_motion(root / "alice.npz", smooth_dirvec(160, seed=1))
    for run in ("plain", "interval"):
        save_style(root / f"{run}.style.npz", enroll_style(root / run, root / "alice.npz"))
    return root


def test_defaults_come_from_the_checkpoint_config(env):
    plain = load_generator(env / "plain", env / "plain.style.npz")
    d = DiffusionConfig()
    assert (plain.g_a, plain.g_s, plain.g_s_max_t) == (d.g_a, d.g_s, None)
    tuned = load_generator(env / "interval", env / "interval.style.npz")
    assert (tuned.g_a, tuned.g_s, tuned.g_s_max_t) == (d.g_a, 4.0, 300)
    assert torch.equal(tuned.options["schedule"].betas, schedule_of(tuned.info.config).betas)
    assert tuned.style is not None and tuned.source.path == env / "interval.style.npz"
    # overrides: a value, None (every step) and MODEL (the checkpoint's) for the interval
    assert load_generator(env / "interval", g_s_max_t=None).g_s_max_t is None
    assert load_generator(env / "interval", g_s_max_t=MODEL).g_s_max_t == 300
    o = load_generator(env / "plain", g_s_max_t=12, g_s=2.0, g_a=1.0).options
    assert (o["g_s_max_t"], o["g_s"], o["g_a"]) == (12, 2.0, 1.0)
    with pytest.raises(TypeError, match="unexpected options"):
        load_generator(env / "plain", g_z=1)


def test_the_checkpoint_interval_reaches_the_sampler(env):
    """A run whose config has diffusion.g_s_max_t generates exactly what generate() does with that
    interval, and not what it does without one."""
    audio = speech(N)
    gen = load_generator(env / "interval", env / "interval.style.npz", seed=3, smooth=DEFAULT_SMOOTH, **FAST)
    net, info = checkpoint.load(env / "interval")
    s = load_style(env / "interval.style.npz").embedding
    kw = dict(style=s, g_s=4.0, seed=3, schedule=schedule_of(info.config), smooth=DEFAULT_SMOOTH, **FAST)
    out = gen.generate(audio)
    assert np.array_equal(out, generate(net.denoiser, audio, g_s_max_t=300, **kw))
    assert not np.allclose(out, generate(net.denoiser, audio, **kw), atol=1e-4)
    assert np.array_equal(load_generator(env / "interval", env / "interval.style.npz", seed=3, g_s_max_t=None,
                                         smooth=DEFAULT_SMOOTH, **FAST).generate(audio),
                          generate(net.denoiser, audio, **kw))
    motion, ginfo = gen.generate(audio, return_info=True)
    assert ginfo["g_s_max_t"] == 300 and np.array_equal(motion, out)
    # the stream of the same generator gives the same frames
    st = gen.stream()
    assert np.array_equal(np.concatenate([st.push(audio), st.flush()]), out)


def test_the_loader_smooths_by_default_and_takes_an_override(env):
    """Generation from a run smooths each window: matched to the style's enrolled jitter (its cap
    JITTER_MATCH_FACTOR x the style's jitter) where the style carries one, else with DEFAULT_SMOOTH (both chosen
    on the validation people); smooth=0 is the raw sampler, a number fixes σ, and the CLI's --smooth reaches the
    generator; a bad value is one line."""
    audio = speech(N)
    net, info = checkpoint.load(env / "plain")
    style = load_style(env / "plain.style.npz")
    s = style.embedding
    kw = dict(style=s, seed=2, schedule=schedule_of(info.config), **FAST)
    assert DEFAULT_SMOOTH > 0 and 0 < style.jitter < 1
    gen = load_generator(env / "plain", env / "plain.style.npz", seed=2, **FAST)
    cap = JITTER_MATCH_FACTOR * style.jitter
    assert gen.options["smooth"] == 0.0 and gen.options["jitter_cap"] == pytest.approx(cap, rel=1e-12)
    assert np.array_equal(gen.generate(audio), generate(net.denoiser, audio, jitter_cap=cap, **kw))
    fixed = load_generator(env / "plain", s, seed=2, **FAST)  # a raw embedding: nothing known of the person
    assert fixed.options["smooth"] == DEFAULT_SMOOTH and fixed.options["jitter_cap"] is None
    assert np.array_equal(fixed.generate(audio), generate(net.denoiser, audio, smooth=DEFAULT_SMOOTH, **kw))
    assert load_generator(env / "plain", s, reference_jitter=style.jitter, **FAST).options["jitter_cap"] == \
        pytest.approx(cap, rel=1e-12)
    assert load_generator(env / "plain", style, smooth=1.5, **FAST).options["jitter_cap"] is None
    assert load_generator(env / "plain", style, jitter_factor=1.0, **FAST).options["jitter_cap"] == \
        pytest.approx(style.jitter, rel=1e-12)
    raw = load_generator(env / "plain", env / "plain.style.npz", seed=2, smooth=0, **FAST).generate(audio)
    assert np.array_equal(raw, generate(net.denoiser, audio, **kw))
    assert not np.allclose(raw, fixed.generate(audio), atol=1e-4)
    with pytest.raises(UserError, match="smooth must be 'match' or a σ in frames between 0 and 5") as e:
        load_generator(env / "plain", smooth=-1)
    assert "\n" not in str(e.value)
    from cospeech.cli import build_parser
    from cospeech.cli.robot import _source_factory
    args = argparse.Namespace(model=str(env / "plain"), style=str(env / "plain.style.npz"), sampler="ddim",
                              steps=2, precision="fp32", compile=False, eta=0.0, g_a=None, g_s=None, seed=0,
                              device="cpu", g_s_max_t=None, smooth=None)
    g = _source_factory(args)().generator
    assert g.smooth == 0.0 and g.jitter_cap == pytest.approx(cap, rel=1e-12)
    args.smooth = "1.5"
    g = _source_factory(args)().generator
    assert g.smooth == 1.5 and g.jitter_cap is None
    ev = build_parser().parse_args(["evaluate", "--data", "d", "--out", "o", "--smooth", "0"])
    assert ev.smooth == "0"


def test_g_s_zero_drops_the_style_and_kinds_are_checked(env):
    audio = speech(N)
    zero = load_generator(env / "plain", env / "plain.style.npz", g_s=0.0, **FAST)
    assert zero.style is None and zero.g_s == 0.0
    assert zero.options["jitter_cap"] is None  # the style's jitter goes with it: the prior's smoothing
    assert np.array_equal(zero.generate(audio), load_generator(env / "plain", **FAST).generate(audio))
    with pytest.raises(UserError, match="a style needs a personalized model"):
        load_generator(env / "prior.safetensors", env / "plain.style.npz")
    with pytest.raises(UserError, match="belongs to another model"):
        load_generator(env / "interval", env / "plain.style.npz")
    with pytest.raises(UserError, match="this needs a personalized model"):
        load_generator(env / "prior.safetensors", kinds=("personalized",))


@pytest.mark.parametrize("bad", [500, -3, 1.5, True])
def test_bad_interval_is_a_one_line_user_error(env, bad):
    with pytest.raises(UserError, match="g_s_max_t must be a timestep index between 0 and 499") as e:
        load_generator(env / "plain", g_s_max_t=bad)
    assert "\n" not in str(e.value)
    with pytest.raises(UserError, match="diffusion.g_s_max_t"):  # in a config (--set, a file, a checkpoint)
        build_config(overrides=[f"diffusion.g_s_max_t={500 if bad is True else bad}"])


def test_generate_cli_g_s_max_t(env, tmp_path, capsys):
    base = ["generate", "--audio", str(tmp_path / "a.wav"), "--style", str(env / "interval.style.npz"),
            "--model", str(env / "interval"), "--sampler", "ddim", "--steps", "4", "--eta", "0", "--quiet"]
    from cospeech.audio import save_wav
    save_wav(tmp_path / "a.wav", speech(N))
    for flag, want in ((None, 300), ("none", None), ("100", 100)):
        out = tmp_path / f"{flag}.npz"
        assert cli([*base, "--out", str(out), *(["--g-s-max-t", flag] if flag else [])]) == 0
        m = load_motion(out)
        assert json.loads(str(m.extra["generation"]))["g_s_max_t"] == want
        api = load_generator(env / "interval", env / "interval.style.npz", g_s_max_t=want, **FAST)
        assert np.array_equal(api.generate(m.extra["audio"]), m.dirvec)
    assert cli([*base, "--out", str(tmp_path / "x.npz"), "--gs-max-t", "100"]) == 0  # the --gs spelling
    capsys.readouterr()
    for bad, needle in (("soon", "--g-s-max-t must be a timestep index (an integer) or 'none'"),
                        ("500", "g_s_max_t must be a timestep index between 0 and 499")):
        assert cli([*base, "--out", str(tmp_path / "bad.npz"), "--g-s-max-t", bad]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("cospeech generate: error:") and needle in err, err
    assert not (tmp_path / "bad.npz").exists()


def test_robot_and_evaluate_take_the_flag(env):
    from cospeech.cli import build_parser
    from cospeech.cli.robot import _source_factory

    args = argparse.Namespace(model=str(env / "interval"), style=str(env / "interval.style.npz"), sampler="ddim",
                              steps=2, precision="fp32", compile=False, eta=0.0, g_a=None, g_s=None, seed=0,
                              device="cpu", g_s_max_t=None, smooth=None)
    assert _source_factory(args)().generator.g_s_max_t == 300  # the checkpoint's
    args.g_s_max_t = "7"
    assert _source_factory(args)().generator.g_s_max_t == 7
    args.g_s_max_t = "none"
    assert _source_factory(args)().generator.g_s_max_t is None
    p = build_parser()
    robot = p.parse_args(["robot", "play", "--url", "tcp://127.0.0.1:9559", "--text", "hi", "--g-s-max-t", "9"])
    ev = p.parse_args(["evaluate", "--data", "d", "--out", "o", "--gs-max-t", "none"])
    assert robot.g_s_max_t == "9" and ev.g_s_max_t == "none"


def test_gesture_pipeline_g_s_max_t(env):
    from cospeech import GesturePipeline

    pipe = GesturePipeline.load(str(env / "interval"), sampler="ddim", steps=4, eta=0.0)
    assert pipe.g_s_max_t == 300 and pipe.g_s == 4.0
    style = pipe.enroll(env / "alice.npz")
    audio = speech(N)
    for kw, want in (({}, 300), ({"g_s_max_t": None}, None), ({"g_s_max_t": 50}, 50)):
        out = pipe.generate(audio, style=style, seed=2, **kw)
        ref = load_generator(env / "interval", style, g_s_max_t=want, seed=2, **FAST).generate(audio)
        assert np.array_equal(out.motion, ref), kw
