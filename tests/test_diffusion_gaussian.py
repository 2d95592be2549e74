"""Sampler accuracy against an analytic target: x0 ~ N(mu, sigma^2).

For Gaussian data the exact noise predictor is known in closed form,

    eps*(x_t, t) = sqrt(1 - ab_t) (x_t - sqrt(ab_t) mu) / (ab_t sigma^2 + 1 - ab_t),

so the samplers can be run with a perfect "model" and their output compared
with (a) the target N(mu, sigma^2) and (b) the exact probability-flow ODE map
from x_T to x_0, which for a Gaussian is affine and keeps the standardised
value fixed: x_0 = mu + sigma (x_T - sqrt(ab_{T-1}) mu) / sqrt(v_{T-1}),
v_t = ab_t sigma^2 + 1 - ab_t.  (b) measures discretisation error path by path,
free of sampling noise.  Note the irreducible terminal mismatch: x_T ~ N(0, 1)
while the true marginal at t = T-1 is N(sqrt(ab)mu, v) with sqrt(ab_{499}) =
0.081, so even the exact ODE map gives mean mu - 0.012 for mu = 0.3, sigma = 0.5.
"""

from __future__ import annotations

import math

import pytest
import torch

from cospeech.diffusion import ddim_sample, ddpm_sample, dpm_solver_pp_sample, linear_schedule

MU, SIGMA = 0.3, 0.5
N = 20_000
T = 500


@pytest.fixture(scope="module")
def sched():
    return linear_schedule(T)


def _py_alpha_bars(steps=T, b0=1e-4, b1=0.02):
    out, acc = [], 1.0
    for s in range(steps):
        acc *= 1.0 - (b0 + (b1 - b0) * s / (steps - 1))
        out.append(acc)
    return out


AB = _py_alpha_bars()


def oracle(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Exact eps for x0 ~ N(MU, SIGMA^2 I), any shape (B, ...), t LongTensor (B,)."""
    a = torch.tensor([AB[int(i)] for i in t], dtype=x.dtype).reshape((-1,) + (1,) * (x.dim() - 1))
    return (1 - a).sqrt() * (x - a.sqrt() * MU) / (a * SIGMA ** 2 + 1 - a)


def exact_flow(x_T: torch.Tensor) -> torch.Tensor:
    a = AB[-1]
    return MU + SIGMA * (x_T - math.sqrt(a) * MU) / math.sqrt(a * SIGMA ** 2 + 1 - a)


@pytest.fixture(scope="module")
def x_T():
    return torch.randn(100, 200, generator=torch.Generator().manual_seed(0), dtype=torch.float64)


def _stats(out, ref):
    return {"rms": (out - ref).pow(2).mean().sqrt().item(),
            "dmean": out.mean().item() - MU, "dstd": out.std().item() - SIGMA}


def _ddpm_law():
    """Exact mean/std of the DDPM-500 (fixed-small) chain's output with the oracle, x_T ~ N(0,1).

    With a Gaussian target every step is affine plus Gaussian noise:
    x0_hat = MU + SIGMA^2 sqrt(a)(x - sqrt(a) MU)/v_t, x_{t-1} = c0 x0_hat + c1 x + sqrt(var) z.
    """
    m, var = 0.0, 1.0
    for t in range(T - 1, -1, -1):
        a, a_prev = AB[t], (AB[t - 1] if t > 0 else 1.0)
        beta = 1 - a / a_prev
        c0 = beta * math.sqrt(a_prev) / (1 - a)
        c1 = (1 - a_prev) * math.sqrt(1 - beta) / (1 - a)
        v = a * SIGMA ** 2 + 1 - a
        gain = SIGMA ** 2 * math.sqrt(a) / v
        k = c0 * gain + c1
        m = k * m + c0 * (MU - gain * math.sqrt(a) * MU)
        var = k * k * var + (beta * (1 - a_prev) / (1 - a) if t > 0 else 0.0)
    return m, math.sqrt(var)


def test_ddpm_500_matches_target(sched, x_T):
    out = ddpm_sample(oracle, sched, x_T, generator=torch.Generator().manual_seed(1))
    m, s = _ddpm_law()
    # the chain's own law is almost the target: fixed-small variance ignores Var(x0 | x_t),
    # which costs ~0.006 of std; the mean is unbiased (the noise forgets the x_T mismatch)
    assert abs(m - MU) < 1e-3 and -0.01 < s - SIGMA < 0
    se_m, se_s = SIGMA / math.sqrt(N), SIGMA / math.sqrt(2 * N)
    assert abs(out.mean().item() - m) < 4.5 * se_m
    assert abs(out.std().item() - s) < 4.5 * se_s
    assert abs(out.mean().item() - MU) < 0.016 and abs(out.std().item() - SIGMA) < 0.016


def test_ddim_follows_probability_flow(sched, x_T):
    ref = exact_flow(x_T)
    res = {n: _stats(ddim_sample(oracle, sched, x_T, steps=n), ref) for n in (5, 10, 20, 50, 100, 500)}
    rms = [res[n]["rms"] for n in (5, 10, 20, 50, 100, 500)]
    assert all(a > b for a, b in zip(rms, rms[1:]))  # error falls with steps
    assert 1.6 < res[50]["rms"] / res[100]["rms"] < 2.4  # first order
    assert res[500]["rms"] < 3e-3
    for n in (100, 500):
        assert abs(res[n]["dmean"]) < 0.025 and abs(res[n]["dstd"]) < 0.012
    assert abs(res[50]["dmean"]) < 0.025 and abs(res[50]["dstd"]) < 0.025
    # deterministic: eta = 0 ignores the generator
    a = ddim_sample(oracle, sched, x_T[:2], steps=10, generator=torch.Generator().manual_seed(1))
    assert torch.equal(a, ddim_sample(oracle, sched, x_T[:2], steps=10))


def test_dpm_solver_pp_second_order_and_beats_ddim(sched, x_T):
    ref = exact_flow(x_T)
    for n in (5, 10, 15, 20, 50):
        d = _stats(ddim_sample(oracle, sched, x_T, steps=n), ref)
        p = _stats(dpm_solver_pp_sample(oracle, sched, x_T, steps=n), ref)
        assert p["rms"] <= d["rms"]
        assert abs(p["dstd"]) <= abs(d["dstd"]) + 1e-3
    e10 = _stats(dpm_solver_pp_sample(oracle, sched, x_T, steps=10), ref)["rms"]
    e20 = _stats(dpm_solver_pp_sample(oracle, sched, x_T, steps=20), ref)
    assert e10 / e20["rms"] > 4.0 and e20["rms"] < 0.01
    assert abs(e20["dmean"]) < 0.025 and abs(e20["dstd"]) < 0.01
    full = _stats(dpm_solver_pp_sample(oracle, sched, x_T, steps=T), ref)
    assert full["rms"] < 1e-4


def test_float32_state(sched, x_T):
    x32 = x_T.float()
    out = dpm_solver_pp_sample(oracle, sched, x32, steps=20)
    assert out.dtype == torch.float32
    assert (out.double() - exact_flow(x_T)).pow(2).mean().sqrt().item() < 0.01


def _law_of(name, sched, x_T, steps, eta=0.0):
    from cospeech.diffusion import sample
    kw = {"generator": torch.Generator().manual_seed(1)}
    if name == "ddim":
        kw["eta"] = eta
    if name == "dpm_solver_pp":
        kw = {}
    out = sample(name, oracle, sched, x_T, steps=steps, **kw)
    return out.mean().item(), out.std().item()


def test_the_default_sampler_keeps_the_gesture(sched, x_T):
    """The package's default reverse process keeps the target's spread like DDPM-500 does.

    Few-step stochastic DDIM shrinks it (each big step uses the mean x0 estimate and drops
    Var(x0 | x_t)); the default must not: its s.d. is within 3 % of the 500-step chain's, both ways.
    """
    from cospeech.config import DEFAULT_ETA, DEFAULT_SAMPLER, DEFAULT_STEPS
    m_ref, s_ref = _ddpm_law()
    m, s = _law_of(DEFAULT_SAMPLER, sched, x_T, DEFAULT_STEPS[DEFAULT_SAMPLER], DEFAULT_ETA[DEFAULT_SAMPLER])
    assert abs(s / s_ref - 1) < 0.03, (DEFAULT_SAMPLER, s, s_ref)
    assert abs(m - m_ref) < 0.02
    # what the old default did: DDIM-15, eta = 1 loses a fifth of the spread
    assert _law_of("ddim", sched, x_T, 15, 1.0)[1] < 0.8 * s_ref


def test_sde_dpm_solver_pp(sched, x_T):
    from cospeech.diffusion import dpm_solver_pp_sde_sample
    g = lambda: torch.Generator().manual_seed(1)  # noqa: E731
    # order 1 is exactly DDIM with eta = 1 (same noise draws)
    a = dpm_solver_pp_sde_sample(oracle, sched, x_T[:4], steps=12, order=1, generator=g())
    b = ddim_sample(oracle, sched, x_T[:4], steps=12, eta=1.0, generator=g())
    assert torch.allclose(a, b, atol=1e-10)
    # second order: the spread of 15 steps is the 500-step chain's; it is stochastic and reproducible
    s15 = dpm_solver_pp_sde_sample(oracle, sched, x_T, steps=15, generator=g())
    assert abs(s15.std().item() / _ddpm_law()[1] - 1) < 0.01 and abs(s15.mean().item() - MU) < 0.01
    assert torch.equal(s15[:2], dpm_solver_pp_sde_sample(oracle, sched, x_T, steps=15, generator=g())[:2])
    assert not torch.equal(s15[:2], dpm_solver_pp_sde_sample(oracle, sched, x_T, steps=15,
                                                             generator=torch.Generator().manual_seed(2))[:2])
    with pytest.raises(ValueError, match="order"):
        dpm_solver_pp_sde_sample(oracle, sched, x_T, steps=5, order=3)
