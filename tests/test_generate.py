"""Window-after-window generation (paper §IV-C): shapes, seeds, blending, guidance, streaming."""

import subprocess
import sys

import numpy as np
import pytest
import torch

from cospeech import skeleton
from cospeech.config import build_config
from cospeech.diffusion import Parameterization, composite_guidance, linear_schedule
from cospeech.errors import UserError
from cospeech.generation import HOP, WindowGenerator, WindowStream, generate, n_frames_for, n_windows_for
from cospeech.models import PersonalizedDenoiser, build_adapter, build_denoiser
from cospeech.timebase import AUDIO_WINDOW, SEED_FRAMES, WINDOW

CFG = build_config(overrides=["denoiser.width=32", "denoiser.depth=1", "denoiser.heads=2", "audio.channels=8",
                              "audio.out_dim=8", "adapter.hidden=16"])
FAST = dict(sampler="ddim", steps=3)
ONE_WINDOW = AUDIO_WINDOW  # 36,267 samples -> exactly 34 frames
TWO_AND_HALF = 85 * 16000 // 15 + 1  # 85 frames = 2.5 windows of 34


def make_prior(seed=0):
    torch.manual_seed(seed)
    return build_denoiser(CFG)


def make_personalized(*, zero_adapter=False, seed=0):
    prior = make_prior(seed)
    adapter = build_adapter(CFG)
    if not zero_adapter:
        with torch.no_grad():
            gen = torch.Generator().manual_seed(seed + 1)
            for p in adapter.parameters():
                p.add_(0.2 * torch.randn(p.shape, generator=gen))
    return PersonalizedDenoiser(prior, adapter)


def speech(n, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 16000
    env = 0.5 + 0.5 * np.sin(2 * np.pi * 3 * t)
    return (0.2 * env * rng.normal(size=n)).astype(np.float32)


STYLE = np.random.default_rng(7).normal(size=256).astype(np.float32)


def unit(m):
    return np.linalg.norm(m.reshape(len(m), 42, 3), axis=-1)


# --- shapes -----------------------------------------------------------------------------------

@pytest.mark.parametrize("n, frames, windows", [(1067, 1, 1), (20000, 18, 1), (ONE_WINDOW, 34, 1),
                                                (ONE_WINDOW + 1100, 35, 2), (TWO_AND_HALF, 85, 3)])
def test_output_length_and_unit_vectors(n, frames, windows):
    model = make_personalized()
    motion, info = generate(model, speech(n), style=STYLE, return_info=True, **FAST)
    assert n_frames_for(n) == frames and n_windows_for(frames) == windows
    assert motion.shape == (frames, 126) and motion.dtype == np.float32
    assert np.isfinite(motion).all()
    np.testing.assert_allclose(unit(motion), 1.0, atol=1e-5)
    assert info["n_windows"] == windows == len(info["window_seconds"])
    assert info["forwards"] == [3] * windows and info["total_forwards"] == 3 * windows
    assert info["branches"] == 3 and info["guidance"] == "composite" and info["frames"] == frames
    assert all(s > 0 for s in info["window_seconds"])


def test_too_short_or_malformed_audio():
    model = make_prior()
    with pytest.raises(UserError, match="shorter than one motion frame"):
        generate(model, speech(1066), **FAST)
    with pytest.raises(UserError, match="mono"):
        generate(model, np.zeros((2, 40000), np.float32), **FAST)
    bad = speech(40000)
    bad[5] = np.nan
    with pytest.raises(UserError, match="NaN"):
        generate(model, bad, **FAST)
    m = generate(model, torch.from_numpy(speech(40000)), **FAST)  # a tensor is accepted
    assert m.shape == (37, 126)


def test_bad_arguments():
    prior, pers, audio = make_prior(), make_personalized(), speech(20000)
    with pytest.raises(UserError, match="PersonalizedDenoiser"):
        generate(prior, audio, style=STYLE, **FAST)
    with pytest.raises(UserError, match="unknown sampler"):
        generate(prior, audio, sampler="euler", steps=3)
    with pytest.raises(UserError, match="needs steps"):
        generate(prior, audio, sampler="ddim")
    with pytest.raises(UserError, match="ddpm runs all"):
        generate(prior, audio, sampler="ddpm", steps=10)
    with pytest.raises(UserError, match="style must be"):
        generate(pers, audio, style=np.zeros(128), **FAST)
    with pytest.raises(UserError, match="prefix"):
        generate(pers, audio, style=STYLE, prefix=np.zeros((3, 126)), **FAST)
    with pytest.raises(UserError, match="seed"):
        generate(prior, audio, seed=-1, **FAST)
    with pytest.raises(UserError):
        generate(torch.nn.Linear(2, 2), audio, **FAST)


# --- determinism and streaming -------------------------------------------------------------------

def test_deterministic_and_seed_dependent():
    model, audio = make_personalized(), speech(TWO_AND_HALF)
    a = generate(model, audio, style=STYLE, seed=3, **FAST)
    b = generate(model, audio, style=STYLE, seed=3, **FAST)
    c = generate(model, audio, style=STYLE, seed=4, **FAST)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c, atol=1e-3)


def test_train_mode_model_is_sampled_without_dropout():
    model, audio = make_personalized(), speech(ONE_WINDOW)
    ref = generate(model, audio, style=STYLE, **FAST)
    model.train()
    assert np.array_equal(generate(model, audio, style=STYLE, **FAST), ref)


@pytest.mark.parametrize("personalized", [False, True])
def test_stream_equals_batch_for_any_chunking(personalized):
    model = make_personalized() if personalized else make_prior()
    style = STYLE if personalized else None
    audio = speech(4 * 16000 + 5 * 16000 // 3)  # 5.67 s -> 85 frames, 3 windows
    ref = generate(model, audio, style=style, seed=1, **FAST)
    rng = np.random.default_rng(0)
    cuts = np.sort(rng.integers(0, len(audio), 12))
    chunks = np.split(audio, cuts) + [audio[:0]]
    stream = WindowStream(model, style=style, seed=1, **FAST)
    parts = [stream.push(c) for c in chunks] + [stream.flush()]
    assert all(p.shape[1:] == (126,) for p in parts)
    assert np.array_equal(np.concatenate(parts), ref)
    assert stream.info["n_windows"] == 3 and stream.frames_out == len(ref)
    with pytest.raises(UserError):
        stream.push(audio[:10])


def test_stream_releases_frames_as_soon_as_a_window_is_heard():
    model, audio = make_prior(), speech(3 * 16000 * 2)
    stream = WindowStream(model, **FAST)
    assert stream.next_window_needs == AUDIO_WINDOW
    assert stream.push(audio[:AUDIO_WINDOW - 1]).shape == (0, 126)
    assert stream.push(audio[AUDIO_WINDOW - 1:AUDIO_WINDOW]).shape == (HOP, 126)  # window 0: frames 0..29
    assert stream.next_window_needs == 32000 + AUDIO_WINDOW
    assert stream.push(audio[AUDIO_WINDOW:32000 + AUDIO_WINDOW]).shape == (HOP, 126)  # window 1: 30..59
    rest = stream.push(audio[32000 + AUDIO_WINDOW:])
    tail = stream.flush()
    assert 60 + len(rest) + len(tail) == n_frames_for(len(audio)) == 90
    empty = WindowStream(model, **FAST)
    assert empty.flush().shape == (0, 126)


# --- seeds, prefix and blending -----------------------------------------------------------------

def test_seed_chain_and_zero_motion_prefix():
    model = make_personalized()
    infos, seen = [], []
    hook = model.prior.register_forward_pre_hook(
        lambda mod, args, kwargs: seen.append(kwargs["seed"].clone()), with_kwargs=True)
    generate(model, speech(TWO_AND_HALF), style=STYLE, callback=infos.append, **FAST)
    hook.remove()
    assert [i.index for i in infos] == [0, 1, 2] and [i.start_frame for i in infos] == [0, 30, 60]
    assert np.array_equal(infos[0].seed, np.zeros((SEED_FRAMES, 126), np.float32))  # mean pose, model space
    for prev, cur in zip(infos, infos[1:]):
        assert np.array_equal(cur.seed, prev.window[-SEED_FRAMES:])
    # what the network actually received: 3 forwards per window, every branch row the window's seed
    assert len(seen) == 9
    for k, info in enumerate(infos):
        for s in seen[3 * k:3 * k + 3]:
            assert s.shape == (3, SEED_FRAMES, 126)
            assert all(torch.equal(row, torch.from_numpy(info.seed)) for row in s)


def test_prefix_seeds_the_first_window():
    model = make_prior()
    prefix = skeleton.normalize_vectors(skeleton.MEAN_DIR_VEC[None] + 0.3 * np.random.default_rng(2).normal(
        size=(SEED_FRAMES, 126))).astype(np.float32)
    infos = []
    out = generate(model, speech(ONE_WINDOW), prefix=prefix, callback=infos.append, **FAST)
    np.testing.assert_allclose(infos[0].seed, skeleton.normalize(prefix), atol=1e-6)
    assert not np.allclose(out, generate(model, speech(ONE_WINDOW), **FAST), atol=1e-4)


def test_overlaps_are_cross_faded_and_output_trimmed():
    model = make_prior()
    infos = []
    out = generate(model, speech(TWO_AND_HALF), callback=infos.append, **FAST)
    w = [i.window for i in infos]
    full = np.zeros((WINDOW + 2 * HOP, 126), np.float32)
    full[:WINDOW] = w[0]
    for k in (1, 2):
        s = k * HOP
        for j in range(SEED_FRAMES):
            full[s + j] = (SEED_FRAMES - j) / 5 * w[k - 1][HOP + j] + (j + 1) / 5 * w[k][j]
        full[s + SEED_FRAMES:s + WINDOW] = w[k][SEED_FRAMES:]
    expect = skeleton.normalize_vectors(skeleton.denormalize(full))[:85]
    np.testing.assert_allclose(out, expect, atol=1e-5)


# --- forwards and guidance ----------------------------------------------------------------------

@pytest.mark.parametrize("personalized, style, batch", [(False, None, 2), (True, None, 2), (True, STYLE, 3)])
def test_one_batched_forward_per_step(personalized, style, batch):
    model = make_personalized() if personalized else make_prior()
    prior = model.prior if personalized else model
    calls, audio_calls, adapter_calls = [], [], []
    hooks = [prior.register_forward_hook(lambda m, a, o: calls.append(a[0].shape[0])),
             prior.audio_encoder.register_forward_hook(lambda *a: audio_calls.append(1))]
    if personalized:
        hooks.append(model.adapter.register_forward_hook(lambda *a: adapter_calls.append(1)))
    motion, info = generate(model, speech(TWO_AND_HALF), style=style, sampler="ddim", steps=5, return_info=True)
    for h in hooks:
        h.remove()
    assert len(calls) == 3 * 5 and set(calls) == {batch}
    assert info["forwards"] == [5, 5, 5] and info["branches"] == batch
    assert len(audio_calls) == 3  # audio features once per window, not per step
    assert len(adapter_calls) == (1 if personalized else 0)  # style modulation once per call


def test_ddpm_runs_every_step_with_its_own_noise():
    model = make_prior()
    a, info = generate(model, speech(20000), sampler="ddpm", return_info=True)  # the 500-step reference
    assert info["forwards"] == [500] and info["steps"] == 500 and np.isfinite(a).all()
    short = linear_schedule(40)  # ancestral noise drawn from the window's generator: reproducible
    b = generate(model, speech(ONE_WINDOW + 1100), sampler="ddpm", schedule=short, seed=2)
    assert np.array_equal(b, generate(model, speech(ONE_WINDOW + 1100), sampler="ddpm", schedule=short, seed=2))
    assert not np.allclose(b, generate(model, speech(ONE_WINDOW + 1100), sampler="ddpm", schedule=short, seed=3),
                           atol=1e-3)


def todays_model_fn(model, style, af, seed, g_a, g_s, sched):
    """The guided model_fn as WindowGenerator built it inline before the one guided path (f45af1a): its own
    3- (or 2-) branch batch and ε0 + g_a(ε1 − ε0) [+ g_s(ε2 − ε1)], then the conversion to ε."""
    prior = model.prior if isinstance(model, PersonalizedDenoiser) else model
    param, k = prior.parameterization, 3 if style is not None else 2
    if style is not None:
        mod = model.adapter(torch.from_numpy(style)[None].expand(3, -1), torch.tensor([True, True, False]))
    else:
        mod = model.style_modulation(None, 2) if isinstance(model, PersonalizedDenoiser) else None
    drop = torch.zeros(k, dtype=torch.bool)
    drop[0] = True

    def guided(x_t, t):
        x_in = param.net_input(sched, x_t, t)
        raw = prior(torch.cat([x_in] * k), torch.cat([t] * k), audio_feat=af.expand(k, -1, -1),
                    seed=seed.expand(k, -1, -1), drop_context=drop, style_mod=mod)
        e = raw.reshape((k, 1) + tuple(x_t.shape[1:]))
        out = e[0] + g_a * (e[1] - e[0])
        if k == 3:
            out = out + g_s * (e[2] - e[1])
        return param.to_eps(sched, out, x_t, t)
    return guided


@pytest.mark.parametrize("kind", ["eps", "x0", "edm"])
def test_window_model_fn_is_todays_guidance_bit_for_bit(kind):
    """to_eps(composite_guidance(PersonalizedDenoiser.branch_fn(net, ...), g_a, g_s)) with g_s_max_t=None
    equals the combination WindowGenerator built inline before, exactly (every parameterization; with a
    style, the null style, and the prior alone)."""
    cfg = build_config(overrides=["denoiser.width=32", "denoiser.depth=1", "denoiser.heads=2", "audio.channels=8",
                                  "audio.out_dim=8", "adapter.hidden=16", f"diffusion.prediction={kind}"])
    torch.manual_seed(0)
    prior, adapter = build_denoiser(cfg), build_adapter(cfg)
    with torch.no_grad():
        for p in adapter.parameters():
            p.add_(0.2 * torch.randn_like(p))
    pers = PersonalizedDenoiser(prior, adapter)
    sched = linear_schedule()
    x, seed = torch.randn(1, WINDOW, 126), torch.randn(1, SEED_FRAMES, 126)
    with torch.inference_mode():
        af = prior.encode_audio(torch.from_numpy(speech(AUDIO_WINDOW))[None])
        for model, style in ((pers, STYLE), (pers, None), (prior, None)):
            gen = WindowGenerator(model, style=style, g_a=1.15, g_s=6.0, **FAST)
            assert gen.g_s_max_t is None and gen.branches == (3 if style is not None else 2)
            ref = todays_model_fn(model, style, af, seed, 1.15, 6.0, sched)
            for t in (0, 137, 499):
                tt = torch.tensor([t])
                assert torch.equal(gen.model_fn(af, seed)(x, tt), ref(x, tt)), (type(model).__name__, style, t)


def test_window_branch_fn_is_the_one_branch_builder():
    """WindowGenerator.branch_fn is PersonalizedDenoiser.branch_fn on the inference net with the style
    modulation of PersonalizedDenoiser.guidance_modulation (the door training also uses)."""
    pers = make_personalized()
    x, t = torch.randn(3, WINDOW, 126), torch.tensor([250] * 3)
    seed = torch.randn(1, SEED_FRAMES, 126)
    with torch.inference_mode():
        af = pers.encode_audio(torch.from_numpy(speech(AUDIO_WINDOW))[None])
        gen = WindowGenerator(pers, style=STYLE, **FAST)
        mod = pers.guidance_modulation(torch.from_numpy(STYLE), 1)
        ref = PersonalizedDenoiser.branch_fn(pers.prior, audio_feat=af, seed=seed, style_mod=mod)
        out = gen.branch_fn(af, seed)(x, t)
        assert torch.equal(out, ref(x, t))
        # rows: ε0 = (null context, null style), ε1 = (context, null style), ε2 = (context, s); via forward()
        s = torch.from_numpy(STYLE)
        kw = dict(audio_feat=af, seed=seed)
        e0 = pers(x[0:1], t[:1], style=None, drop_context=torch.tensor([True]), **kw)
        e1 = pers(x[1:2], t[:1], style=None, **kw)
        e2 = pers(x[2:3], t[:1], style=s, **kw)
    for row, e in zip(out, (e0, e1, e2)):
        torch.testing.assert_close(row[None], e, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("kind", ["x0", "edm"])
def test_x0_predicting_model_is_converted_to_eps_for_the_sampler(kind):
    """The guided raw output goes through the model's to_eps (after net_input); one DDIM step from t = 499
    returns x̂0 itself."""
    cfg = build_config(overrides=["denoiser.width=32", "denoiser.depth=1", "denoiser.heads=2", "audio.channels=8",
                                  "audio.out_dim=8", "adapter.hidden=16", f"diffusion.prediction={kind}"])
    param = Parameterization(kind, cfg.diffusion.sigma_data)
    torch.manual_seed(0)
    prior = build_denoiser(cfg)
    sched = linear_schedule()
    x = torch.randn(1, WINDOW, 126)
    t = torch.tensor([250])
    seed = torch.zeros(1, SEED_FRAMES, 126)
    with torch.inference_mode():
        af = prior.encode_audio(torch.from_numpy(speech(AUDIO_WINDOW))[None])
        gen = WindowGenerator(prior, g_a=1.15, sampler="ddim", steps=1)
        two = lambda x2, t2: prior(x2, t2, audio_feat=af.repeat(2, 1, 1), seed=seed.repeat(2, 1, 1),
                                   drop_context=torch.tensor([True, False]))
        raw = composite_guidance(two, 1.15, None)(param.net_input(sched, x, t), t)
        torch.testing.assert_close(gen.model_fn(af, seed)(x, t), param.to_eps(sched, raw, x, t),
                                   rtol=1e-5, atol=1e-5)
        out, info = gen.window(0, speech(AUDIO_WINDOW), seed)
        x_T = torch.randn((1, WINDOW, 126), generator=gen.noise_generator(0))
        t_T = torch.tensor([499])
        x0_T = param.to_x0(sched, composite_guidance(two, 1.15, None)(param.net_input(sched, x_T, t_T), t_T),
                           x_T, t_T)
        torch.testing.assert_close(out, x0_T, rtol=1e-4, atol=1e-4)


def test_composite_with_gs_zero_is_the_prior_path_through_the_personalized_model():
    model, audio = make_personalized(), speech(TWO_AND_HALF)
    no_style = generate(model, audio, style=None, g_a=1.15, **FAST)
    gs0 = generate(model, audio, style=STYLE, g_a=1.15, g_s=0.0, **FAST)
    styled = generate(model, audio, style=STYLE, g_a=1.15, g_s=6.0, **FAST)
    np.testing.assert_allclose(gs0, no_style, atol=1e-6, rtol=0)
    assert not np.allclose(styled, no_style, atol=1e-3)  # the (perturbed) adapter does something


@pytest.mark.parametrize("g_s", [0.0, 6.0, -3.0])
def test_zero_init_adapter_reproduces_the_prior_for_any_style(g_s):
    prior_only = make_prior()
    model = make_personalized(zero_adapter=True)
    audio = speech(TWO_AND_HALF)
    ref = generate(prior_only, audio, style=None, seed=5, **FAST)
    style = np.random.default_rng(int(g_s) + 10).normal(size=256) * 3
    out = generate(model, audio, style=style, g_s=g_s, seed=5, **FAST)
    np.testing.assert_allclose(out, ref, atol=1e-6, rtol=0)


def test_style_guidance_interval_in_generation():
    """g_s_max_t=None is today's output; an interval covering every step is the same bit for bit; one
    below every step is the plain style branch (weight 1 = g_s 1.0) bit for bit; one in between is neither."""
    model, audio = make_personalized(), speech(TWO_AND_HALF)
    kw = dict(style=STYLE, g_a=1.15, g_s=6.0, sampler="ddim", steps=4, seed=2)  # t = 499, 374, 249, 124
    today = generate(model, audio, **kw)
    assert np.array_equal(generate(model, audio, g_s_max_t=None, **kw), today)
    assert np.array_equal(generate(model, audio, g_s_max_t=499, **kw), today)
    assert np.array_equal(generate(model, audio, g_s_max_t=124, **{**kw, "g_s": 6.0}),
                          generate(model, audio, g_s_max_t=124, **kw))
    plain = generate(model, audio, **{**kw, "g_s": 1.0})
    assert np.array_equal(generate(model, audio, g_s_max_t=100, **kw), plain)  # 100 < every t of the grid
    mid = generate(model, audio, g_s_max_t=300, **kw)  # g_s at t = 249, 124; 1 at t = 499, 374
    assert not np.allclose(mid, today, atol=1e-4) and not np.allclose(mid, plain, atol=1e-4)
    _, info = generate(model, audio, g_s_max_t=300, return_info=True, **kw)
    assert info["g_s_max_t"] == 300
    # without a style there is no style term: the interval changes nothing
    assert np.array_equal(generate(model, audio, style=None, g_s_max_t=10, sampler="ddim", steps=4),
                          generate(model, audio, style=None, sampler="ddim", steps=4))


@pytest.mark.parametrize("bad", [500, -1, 2.5, True, "7"])
def test_bad_style_guidance_interval_is_a_user_error(bad):
    with pytest.raises(UserError, match="g_s_max_t must be a timestep index between 0 and 499"):
        WindowGenerator(make_personalized(), style=STYLE, g_s_max_t=bad, **FAST)
    with pytest.raises(UserError, match="g_s_max_t must be a timestep index between 0 and 39"):
        WindowGenerator(make_personalized(), style=STYLE, g_s_max_t=40, schedule=linear_schedule(40), **FAST)


def test_guidance_defaults_come_from_the_diffusion_config():
    from cospeech.config import DiffusionConfig
    g = WindowGenerator(make_personalized(), style=STYLE, **FAST)
    d = DiffusionConfig()
    assert (g.g_a, g.g_s, g.g_s_max_t) == (d.g_a, d.g_s, d.g_s_max_t) == (1.15, 6.0, None)


# --- temporal smoothing of the sampled windows ------------------------------------------------------

def test_smooth_window_golden_kernel_and_edges():
    from cospeech.generation import smooth_window
    x = torch.zeros(1, 9, 1)
    x[0, 4, 0] = 1.0  # an impulse: the output is the kernel itself
    y = smooth_window(x, 0.7)[0, :, 0].numpy()
    k = np.exp(-0.5 * (np.arange(-3, 4) / 0.7) ** 2)
    assert np.allclose(y[1:8], k / k.sum(), atol=1e-7) and y[0] == 0 and y[8] == 0
    ramp = torch.linspace(-1, 1, 34).reshape(1, 34, 1).repeat(2, 1, 3)
    z = smooth_window(ramp, 1.0)
    assert torch.allclose(z[:, 4:-4], ramp[:, 4:-4], atol=1e-6)  # a symmetric kernel keeps a line
    assert torch.allclose(smooth_window(torch.full((1, 34, 5), 0.3), 1.3), torch.full((1, 34, 5), 0.3))
    assert smooth_window(ramp, 0.0) is ramp


def test_smoothing_lowers_the_jitter_of_the_generated_motion_and_zero_is_the_raw_sampler():
    from cospeech.eval.metrics import jitter_share
    from cospeech.generation import smooth_window
    model, audio = make_personalized(), speech(TWO_AND_HALF)
    raw = generate(model, audio, style=STYLE, seed=3, **FAST)
    assert np.array_equal(generate(model, audio, style=STYLE, seed=3, smooth=0.0, **FAST), raw)
    sm, info = generate(model, audio, style=STYLE, seed=3, smooth=1.0, return_info=True, **FAST)
    assert info["smooth"] == 1.0 and sm.shape == raw.shape
    assert np.allclose(unit(sm), 1.0, atol=1e-5)
    assert jitter_share(sm) < 0.6 * jitter_share(raw)
    # each window is smoothed before the cross-fade: window k's raw output is the smoothed sampler output
    seen = []
    generate(model, audio, style=STYLE, seed=3, smooth=1.0, callback=seen.append, **FAST)
    plain = []
    generate(model, audio, style=STYLE, seed=3, smooth=0.0, callback=plain.append, **FAST)
    first = smooth_window(torch.from_numpy(plain[0].window)[None], 1.0)[0].numpy()
    assert np.allclose(seen[0].window, first, atol=1e-6)


def test_smoothed_stream_equals_smoothed_batch():
    model, audio = make_personalized(), speech(TWO_AND_HALF)
    ref = generate(model, audio, style=STYLE, seed=2, smooth=0.8, **FAST)
    stream = WindowStream(model, style=STYLE, seed=2, smooth=0.8, **FAST)
    parts = [stream.push(c) for c in np.array_split(audio, 7)] + [stream.flush()]
    assert np.array_equal(np.concatenate(parts), ref)


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf"), 5.5, "x", True, None])
def test_bad_smoothing_is_a_user_error(bad):
    with pytest.raises(UserError, match="smooth must be"):
        WindowGenerator(make_prior(), smooth=bad, **FAST)


# --- hygiene ----------------------------------------------------------------------------------------

def test_generation_does_not_import_training_or_data():
    code = ("import sys, cospeech.generation; bad = [m for m in sys.modules if m.startswith(('cospeech.training', "
            "'cospeech.data'))]; assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_progress_bar(capsys):
    generate(make_prior(), speech(TWO_AND_HALF), progress=True, **FAST)
    assert "window" in capsys.readouterr().err
