"""cospeech.diffusion: schedule, samplers (mechanics, golden values), guidance, imports."""

from __future__ import annotations

import ast
import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import cospeech.diffusion as D
from cospeech.diffusion import (SAMPLERS, composite_guidance, ddim_sample, ddpm_sample, dpm_solver_pp_sample,
                                linear_schedule, sample, schedule_of, timestep_grid)

T = 500


@pytest.fixture(scope="module")
def sched():
    return linear_schedule(T, 1e-4, 0.02)


def _py_alpha_bar(t: int, steps: int = T, b0: float = 1e-4, b1: float = 0.02) -> float:
    """alpha_bar_t with plain python floats: prod_{s<=t} (1 - beta_s), beta linear."""
    out = 1.0
    for s in range(t + 1):
        out *= 1.0 - (b0 + (b1 - b0) * s / (steps - 1))
    return out


def toy_model(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Fixed toy 'denoiser' for regression tests: eps = 0.1 x_t + 0.01 t."""
    return 0.1 * x + 0.01 * t.to(x.dtype).reshape((-1,) + (1,) * (x.dim() - 1))


# ------------------------------------------------------------------ schedule
def test_schedule_values(sched):
    assert sched.steps == T
    assert sched.betas[0].item() == pytest.approx(1e-4, abs=1e-15)
    assert sched.betas[-1].item() == pytest.approx(0.02, abs=1e-15)
    for name in ("betas", "alpha_bar", "posterior_variance", "log_snr"):
        v = getattr(sched, name)
        assert v.dtype == torch.float64 and v.shape == (T,)
    ab = sched.alpha_bar
    assert bool((ab[1:] < ab[:-1]).all()) and 0 < ab[-1] < ab[0] < 1
    assert bool((sched.log_snr[1:] < sched.log_snr[:-1]).all())
    for t in (0, 1, 10, 99, 250, 499):
        assert ab[t].item() == pytest.approx(_py_alpha_bar(t), rel=1e-12)
    # a few absolute anchors (same formula, recorded for readability)
    assert ab[0].item() == pytest.approx(0.9999, abs=1e-15)
    assert ab[499].item() == pytest.approx(_py_alpha_bar(499), rel=1e-12)
    assert 0.006 < ab[499].item() < 0.0068
    assert sched.alpha_bar_prev[0].item() == 1.0
    assert sched.alpha_bar_prev[7].item() == ab[6].item()
    # posterior (fixed-small) variance: beta~_t = beta_t (1 - ab_{t-1}) / (1 - ab_t), beta~_0 = 0
    t = 123
    exp = (sched.betas[t] * (1 - ab[t - 1]) / (1 - ab[t])).item()
    assert sched.posterior_variance[t].item() == pytest.approx(exp, rel=1e-12)
    assert sched.posterior_variance[0].item() == 0.0
    assert torch.equal(sched.variance("large"), sched.betas)
    lam = math.log(ab[t].item() / (1 - ab[t].item()))
    assert sched.log_snr[t].item() == pytest.approx(lam, rel=1e-12)
    assert sched.half_log_snr[t].item() == pytest.approx(lam / 2, rel=1e-12)
    with pytest.raises(ValueError):
        sched.variance("medium")


def test_schedule_rejects_bad_args():
    with pytest.raises(ValueError):
        linear_schedule(0)
    with pytest.raises(ValueError):
        linear_schedule(10, 0.0, 0.02)
    with pytest.raises(ValueError):
        D.NoiseSchedule.from_betas(torch.tensor([0.1, 1.0]))


def test_q_sample_predict_x0_roundtrip_and_statistics(sched):
    g = torch.Generator().manual_seed(0)
    n = 200_000
    x0 = torch.full((n, 1), 0.7, dtype=torch.float64)
    noise = torch.randn(n, 1, generator=g, dtype=torch.float64)
    for tv in (0, 100, 499):
        t = torch.full((n,), tv, dtype=torch.long)
        xt = sched.q_sample(x0, t, noise)
        ab = _py_alpha_bar(tv)
        se = math.sqrt(1 - ab) / math.sqrt(n)
        assert xt.mean().item() == pytest.approx(math.sqrt(ab) * 0.7, abs=5 * se)
        assert xt.std().item() == pytest.approx(math.sqrt(1 - ab), rel=0.01)
        assert torch.allclose(sched.predict_x0(xt, t, noise), x0, atol=1e-10)
        assert torch.allclose(sched.predict_eps(xt, t, x0), noise, atol=1e-8)
    # per-example t broadcast over any shape, dtype preserved
    x0 = torch.randn(3, 34, 126, generator=g)
    t = torch.tensor([0, 250, 499])
    xt = sched.q_sample(x0, t, torch.zeros_like(x0))
    assert xt.dtype == torch.float32
    for i in range(3):
        assert torch.allclose(xt[i], math.sqrt(_py_alpha_bar(int(t[i]))) * x0[i], atol=1e-6)
    with pytest.raises(ValueError):
        sched.q_sample(x0, torch.tensor([0, 500, 1]), torch.zeros_like(x0))
    with pytest.raises(TypeError):
        sched.q_sample(x0, torch.tensor([0.0, 1.0, 2.0]), torch.zeros_like(x0))


def test_posterior_mean_matches_eps_form(sched):
    g = torch.Generator().manual_seed(1)
    xt = torch.randn(4, 5, generator=g, dtype=torch.float64)
    eps = torch.randn(4, 5, generator=g, dtype=torch.float64)
    t = torch.tensor([1, 50, 300, 499])
    mean = sched.posterior_mean(xt, t, sched.predict_x0(xt, t, eps))
    a = sched.alphas[t].reshape(-1, 1)
    ref = (xt - sched.betas[t].reshape(-1, 1) / sched.sqrt_one_minus_alpha_bar[t].reshape(-1, 1) * eps) / a.sqrt()
    assert torch.allclose(mean, ref, atol=1e-10)


def test_sample_timesteps_and_noise_loss(sched):
    t = sched.sample_timesteps(100_000, torch.Generator().manual_seed(0))
    assert t.dtype == torch.long and t.shape == (100_000,)
    assert int(t.min()) == 0 and int(t.max()) == T - 1
    assert t.double().mean().item() == pytest.approx((T - 1) / 2, abs=2.0)
    x0 = torch.randn(8, 34, 126, generator=torch.Generator().manual_seed(1))
    tt = sched.sample_timesteps(8, torch.Generator().manual_seed(2))
    noise = torch.randn_like(x0)
    perfect = lambda xt, t_: sched.predict_eps(xt, t_, x0)  # noqa: E731
    assert sched.noise_loss(perfect, x0, tt, noise).item() == pytest.approx(0.0, abs=1e-8)
    zero = lambda xt, t_: torch.zeros_like(xt)  # noqa: E731
    assert sched.noise_loss(zero, x0, tt, noise).item() == pytest.approx(noise.pow(2).mean().item(), rel=1e-6)
    per = sched.noise_loss(zero, x0, tt, noise, per_example=True)
    assert per.shape == (8,)
    assert torch.allclose(per, noise.pow(2).mean(dim=(1, 2)))
    seen = {}

    def spy(xt, t_):
        seen["t"] = t_
        return torch.zeros_like(xt)
    a = sched.noise_loss(spy, x0, generator=torch.Generator().manual_seed(3))
    b = sched.noise_loss(spy, x0, generator=torch.Generator().manual_seed(3))
    assert a.item() == b.item() and seen["t"].shape == (8,)


# ------------------------------------------------------------------ grids
def test_timestep_grids():
    assert timestep_grid(T, 10) == [499, 449, 399, 349, 299, 249, 199, 149, 99, 49]
    assert timestep_grid(T, T) == list(range(T - 1, -1, -1))
    assert timestep_grid(T, 1) == [499]
    assert timestep_grid(T, 10, "leading") == [450, 400, 350, 300, 250, 200, 150, 100, 50, 0]
    lin = timestep_grid(T, 10, "linspace")
    assert lin[0] == 499 and lin[-1] == 0 and len(lin) == 10
    for n in (3, 7, 33, 128, 499):
        for sp in ("trailing", "leading", "linspace"):
            g = timestep_grid(T, n, sp)
            assert len(g) == n and all(a > b for a, b in zip(g, g[1:])) and 0 <= g[-1] and g[0] <= T - 1
    with pytest.raises(ValueError):
        timestep_grid(T, 0)
    with pytest.raises(ValueError):
        timestep_grid(T, T + 1)
    with pytest.raises(ValueError):
        timestep_grid(T, 10, "cosine")


# ------------------------------------------------------------------ samplers
# Golden values: x_T = torch.randn((2, 3, 4), generator=Generator().manual_seed(1234),
# dtype=float64); the model is toy_model; stochastic samplers use
# Generator().manual_seed(5).  Numbers were produced once by running these exact
# calls (torch 2.13 CPU, float64) and printing out.flatten()[:4]; the deterministic
# ones are also re-derived below by an independent scalar implementation.
GOLDEN = {
    ("ddpm", None): [-64.0493143445, -59.921668454, -64.7436822729, -60.4948530698],
    ("ddim", 0.0): [-42.5276555554, -38.4637434507, -37.8110444747, -32.2023570975],
    ("ddim", 1.0): [-59.2879132413, -62.0548865419, -60.5730691934, -52.005102367],
    ("dpm_solver_pp", None): [-39.1600294389, -35.2272037098, -34.5955583247, -29.1677859087],
}


def _golden_x_T():
    return torch.randn((2, 3, 4), generator=torch.Generator().manual_seed(1234), dtype=torch.float64)


@pytest.mark.parametrize("key", list(GOLDEN))
def test_golden_values(sched, key):
    name, eta = key
    kw = {}
    if name == "ddpm":
        kw["generator"] = torch.Generator().manual_seed(5)
    else:
        kw["steps"] = 10
    if name == "ddim":
        kw["eta"] = eta
        kw["generator"] = torch.Generator().manual_seed(5)
    out = sample(name, toy_model, sched, _golden_x_T(), **kw)
    assert out.shape == (2, 3, 4) and out.dtype == torch.float64
    assert out.flatten()[:4].tolist() == pytest.approx(GOLDEN[key], rel=1e-9)


def _scalar_ddim_dpm(x: float, grid: list[int], second_order: bool) -> float:
    """Plain-python DDIM (eta 0) / DPM-Solver++(2M) on one scalar with toy_model."""
    def ab(t):
        return 1.0 if t < 0 else _py_alpha_bar(t)
    d_prev, h_prev = None, None
    for i, s in enumerate(grid):
        t = grid[i + 1] if i + 1 < len(grid) else -1
        eps = 0.1 * x + 0.01 * s
        d = (x - math.sqrt(1 - ab(s)) * eps) / math.sqrt(ab(s))
        if t < 0:
            x = d
            break
        lam = lambda a: 0.5 * math.log(a / (1 - a))  # noqa: E731
        h = lam(ab(t)) - lam(ab(s))
        dh = d + 0.5 * h / h_prev * (d - d_prev) if (second_order and d_prev is not None) else d
        x = math.sqrt((1 - ab(t)) / (1 - ab(s))) * x - math.sqrt(ab(t)) * math.expm1(-h) * dh
        d_prev, h_prev = d, h
    return x


def test_golden_values_independent_scalar_rederivation():
    grid = [499 - 50 * i for i in range(10)]  # trailing spacing, 10 steps, T = 500
    xs = _golden_x_T().flatten()[:4].tolist()
    ddim = [_scalar_ddim_dpm(x, grid, False) for x in xs]
    dpm = [_scalar_ddim_dpm(x, grid, True) for x in xs]
    assert ddim == pytest.approx(GOLDEN[("ddim", 0.0)], rel=1e-9)
    assert dpm == pytest.approx(GOLDEN[("dpm_solver_pp", None)], rel=1e-9)


def test_determinism_dtype_and_shapes(sched):
    x_T = torch.randn(2, 34, 126, generator=torch.Generator().manual_seed(0))
    for name, kw in [("ddpm", {}), ("ddim", {"steps": 8, "eta": 0.5}), ("dpm_solver_pp", {"steps": 8})]:
        if name != "dpm_solver_pp":  # stochastic samplers: same generator seed
            a = sample(name, toy_model, sched, x_T, generator=torch.Generator().manual_seed(9), **kw)
            b = sample(name, toy_model, sched, x_T.clone(), generator=torch.Generator().manual_seed(9), **kw)
        else:
            a = sample(name, toy_model, sched, x_T, **kw)
            b = sample(name, toy_model, sched, x_T.clone(), **kw)
        assert torch.equal(a, b) and a.shape == x_T.shape and a.dtype == torch.float32
        assert torch.isfinite(a).all()
    c = ddpm_sample(toy_model, sched, x_T, generator=torch.Generator().manual_seed(10))
    assert not torch.equal(c, ddpm_sample(toy_model, sched, x_T, generator=torch.Generator().manual_seed(9)))
    x16 = x_T[:1].to(torch.bfloat16)
    assert ddim_sample(toy_model, sched, x16, steps=4).dtype == torch.bfloat16


def test_ddim_eta1_full_chain_equals_ddpm(sched):
    x_T = torch.randn(3, 5, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    a = ddpm_sample(toy_model, sched, x_T, generator=torch.Generator().manual_seed(4))
    b = ddim_sample(toy_model, sched, x_T, steps=T, eta=1.0, generator=torch.Generator().manual_seed(4))
    assert torch.allclose(a, b, rtol=1e-9, atol=1e-9)


def test_dpm_order1_equals_ddim(sched):
    x_T = torch.randn(3, 5, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    for n in (1, 5, 17):
        a = ddim_sample(toy_model, sched, x_T, steps=n)
        b = dpm_solver_pp_sample(toy_model, sched, x_T, steps=n, order=1)
        assert torch.allclose(a, b, rtol=1e-10, atol=1e-10)


def test_model_calls_callback_and_inference_mode(sched):
    calls = []

    def model(x, t):
        assert t.dtype == torch.long and t.shape == (x.shape[0],) and bool((t == t[0]).all())
        calls.append(int(t[0]))
        return toy_model(x, t)
    steps_seen = []
    x_T = torch.randn(2, 34, 126)
    with torch.inference_mode():
        out = dpm_solver_pp_sample(model, sched, x_T, steps=6,
                                   callback=lambda i, t, x, x0: steps_seen.append((i, t, x.shape, x0.shape)))
    assert calls == timestep_grid(T, 6) and out.shape == x_T.shape
    assert [s[:2] for s in steps_seen] == list(enumerate(timestep_grid(T, 6)))
    calls.clear()
    ddpm_sample(model, sched, x_T[:1])
    assert calls == list(range(T - 1, -1, -1))
    x_T.requires_grad_(True)
    assert not ddim_sample(toy_model, sched, x_T, steps=3).requires_grad


def test_clip_x0_and_dispatcher_errors(sched):
    x_T = torch.randn(4, 3, generator=torch.Generator().manual_seed(0))
    big = lambda x, t: -5.0 * torch.ones_like(x)  # noqa: E731  (x0_hat blows up)
    out = ddpm_sample(big, sched, x_T, clip_x0=1.0, generator=torch.Generator().manual_seed(0))
    assert out.abs().max().item() <= 1.0 + 1e-6
    assert set(SAMPLERS) == {"ddpm", "ddim", "dpm_solver_pp", "dpm_solver_pp_sde", "distilled"}
    with pytest.raises(ValueError, match="unknown sampler"):
        sample("euler", toy_model, sched, x_T, steps=3)
    with pytest.raises(ValueError, match="steps"):
        sample("ddim", toy_model, sched, x_T)
    with pytest.raises(ValueError, match="ddpm"):
        sample("ddpm", toy_model, sched, x_T, steps=10)
    with pytest.raises(ValueError):
        dpm_solver_pp_sample(toy_model, sched, x_T, steps=3, order=3)
    with pytest.raises(ValueError, match="shape"):
        ddim_sample(lambda x, t: x[:, :1], sched, x_T, steps=2)


# ------------------------------------------------------------------ guidance
def _three_branches(batch, calls):
    """Fake branch_fn: branch k (rows k*B:(k+1)*B) returns eps_k = (k+1) x + 0.001 t."""
    def branch_fn(xs, ts):
        calls.append(xs.shape[0])
        k = xs.shape[0] // batch
        scale = torch.arange(1, k + 1, dtype=xs.dtype).repeat_interleave(batch)
        shape = (-1,) + (1,) * (xs.dim() - 1)
        return scale.reshape(shape) * xs + 0.001 * ts.to(xs.dtype).reshape(shape)
    return branch_fn


def _branches_of(bf, x, t, k):
    """The fake branch outputs [eps_0, ..., eps_{k-1}] for x (B, ...), t (B,), as composite_guidance stacks them."""
    return bf(torch.cat([x] * k), torch.cat([t] * k)).reshape((k,) + tuple(x.shape)).unbind(0)


def test_composite_guidance_is_the_difference_form_bit_for_bit():
    """eps0 + g_a (eps1 - eps0) + g_s (eps2 - eps1), in that order and rounding (g_s_max_t=None, the
    default, is exactly this: today's combination); g_s=None drops the style branch (2 branches)."""
    calls = []
    B = 2
    bf = _three_branches(B, calls)
    x = torch.randn(B, 34, 126, dtype=torch.float64)
    t = torch.full((B,), 7, dtype=torch.long)
    e = _branches_of(bf, x, t, 3)
    calls.clear()
    g_a, g_s = 1.15, 6.0
    out = composite_guidance(bf, g_a, g_s)(x, t)
    assert torch.equal(out, (e[0] + g_a * (e[1] - e[0])) + g_s * (e[2] - e[1]))
    assert calls == [3 * B]  # one batched call per evaluation
    assert torch.equal(composite_guidance(bf, g_a, g_s, g_s_max_t=None)(x, t), out)
    two = composite_guidance(bf, 1.3, None)(x, t)
    assert calls[-1] == 2 * B and torch.equal(two, e[0] + 1.3 * (e[1] - e[0]))
    assert torch.equal(composite_guidance(bf, 1.0, 1.0)(x, t), e[0] + (e[1] - e[0]) + (e[2] - e[1]))
    assert torch.equal(composite_guidance(bf, 1.0, 0.0)(x, t), e[0] + (e[1] - e[0]))  # + 0·(e2 − e1), exactly 0
    # a style branch equal to eps1 (zero-initialised adapter): the style term is exactly zero for any g_s
    same = lambda xs, ts: torch.cat([xs[:B]] + [xs[B:2 * B] * 2] * (xs.shape[0] // B - 1))  # noqa: E731
    for gs in (0.0, 6.0, -3.0):
        assert torch.equal(composite_guidance(same, g_a, gs)(x, t), composite_guidance(same, g_a, None)(x, t))


def test_style_guidance_interval_uses_g_s_up_to_g_s_max_t_and_one_above():
    """w_s(t) = g_s for t <= g_s_max_t, 1 for t > g_s_max_t, per example and exactly."""
    B = 4
    bf = _three_branches(B, [])
    x = torch.randn(B, 34, 126, dtype=torch.float64)
    t = torch.tensor([3, 40, 41, 499])
    e = _branches_of(bf, x, t, 3)
    g_a, g_s = 1.15, 6.0
    base = e[0] + g_a * (e[1] - e[0])
    out = composite_guidance(bf, g_a, g_s, g_s_max_t=40)(x, t)
    for i, w in enumerate([g_s, g_s, 1.0, 1.0]):  # t = 3, 40 (at the threshold) take g_s; 41 and 499 take 1
        assert torch.equal(out[i], (base + w * (e[2] - e[1]))[i]), i
    assert not torch.equal(out[2], (base + g_s * (e[2] - e[1]))[2])
    # the whole range below / above the threshold: exactly g_s everywhere / exactly the plain branch (g_s = 1)
    assert torch.equal(composite_guidance(bf, g_a, g_s, g_s_max_t=499)(x, t), composite_guidance(bf, g_a, g_s)(x, t))
    assert torch.equal(composite_guidance(bf, g_a, g_s, g_s_max_t=0)(x, t[1:2].expand(B)),
                       composite_guidance(bf, g_a, 1.0)(x, t[1:2].expand(B)))
    with pytest.raises(ValueError, match="style branch"):
        composite_guidance(bf, g_a, None, g_s_max_t=10)


def test_guidance_interval_inside_a_sampler_switches_at_the_threshold(sched):
    """DDIM over 5 steps (t = 499, 399, 299, 199, 99) with g_s_max_t = 299: the style weight is 1 for the
    first two steps and g_s from t = 299 on."""
    B, seen = 1, []

    def branch_fn(xs, ts):
        k = xs.shape[0] // B
        return torch.cat([torch.zeros_like(xs[:B]), torch.zeros_like(xs[:B]), torch.ones_like(xs[:B])][:k])

    guided = composite_guidance(branch_fn, 1.15, 6.0, g_s_max_t=299)

    def model_fn(x, t):
        out = guided(x, t)
        seen.append((int(t[0]), float(out.flatten()[0])))
        return out
    ddim_sample(model_fn, sched, torch.zeros(B, 34, 126), steps=5)
    assert timestep_grid(T, 5) == [499, 399, 299, 199, 99]
    assert seen == [(499, 1.0), (399, 1.0), (299, 6.0), (199, 6.0), (99, 6.0)]


def test_schedule_of_a_config_is_its_linear_schedule():
    from cospeech.config import DiffusionConfig, preset
    d = DiffusionConfig(steps=40, beta_start=2e-4, beta_end=0.03)
    for cfg in (d, type("Cfg", (), {"diffusion": d})()):
        assert torch.equal(schedule_of(cfg).betas, linear_schedule(40, 2e-4, 0.03).betas)
    assert torch.equal(schedule_of(preset("tiny")).alpha_bar, linear_schedule().alpha_bar)


def test_guidance_stacks_branch_major_and_once_per_step(sched):
    B = 3
    seen = []

    def branch_fn(xs, ts):
        seen.append((xs.shape, ts.shape))
        assert torch.equal(xs[:B], xs[B:2 * B]) and torch.equal(xs[B:2 * B], xs[2 * B:])
        assert torch.equal(ts[:B], ts[2 * B:])
        return torch.zeros_like(xs)
    x_T = torch.randn(B, 34, 126)
    ddim_sample(composite_guidance(branch_fn, 1.15, 6.0), sched, x_T, steps=5)
    assert seen == [((3 * B, 34, 126), (3 * B,))] * 5
    with pytest.raises(ValueError, match="branch"):
        composite_guidance(lambda xs, ts: xs[:B], 1.15, 6.0)(x_T, torch.zeros(B, dtype=torch.long))


# ------------------------------------------------------------------ imports
def test_diffusion_imports_only_torch_and_stdlib():
    pkg = Path(D.__file__).parent
    allowed = {"torch", "math", "typing", "dataclasses", "__future__"}
    files = sorted(pkg.glob("*.py"))
    assert {f.name for f in files} >= {"__init__.py", "schedule.py", "samplers.py", "guidance.py"}
    for f in files:
        assert len(f.read_text().splitlines()) < 400, f.name
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level > 0:  # relative: must stay inside cospeech.diffusion
                    assert node.level == 1, f"{f.name}: {ast.dump(node)}"
                    continue
                mods = [node.module or ""]
            else:
                continue
            for m in mods:
                assert m.split(".")[0] in allowed, f"{f.name} imports {m}"
    # at run time too: a fresh interpreter importing cospeech.diffusion loads no other cospeech module
    code = "import sys, cospeech.diffusion; print(sorted(m for m in sys.modules if m.startswith('cospeech')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    loaded = ast.literal_eval(out.strip())
    assert all(m == "cospeech" or m.startswith("cospeech.diffusion") for m in loaded), loaded
