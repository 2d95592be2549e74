"""Output parameterisations (ε, x0, v): conversions, losses, guidance, and an exact Gaussian oracle."""

from __future__ import annotations

import math

import pytest
import torch

from cospeech.config import build_config
from cospeech.diffusion import (PREDICTIONS, Parameterization, as_eps_model, ddim_sample, diffusion_loss,
                                linear_schedule)
from cospeech.errors import UserError
from cospeech.models.denoiser import build_denoiser

MU, SIGMA = 0.3, 0.5


@pytest.fixture(scope="module")
def sched():
    return linear_schedule(500)


def _draw(shape=(6, 5, 4), seed=0):
    g = torch.Generator().manual_seed(seed)
    x0 = torch.randn(shape, generator=g, dtype=torch.float64) * 0.4
    noise = torch.randn(shape, generator=g, dtype=torch.float64)
    t = torch.tensor([0, 1, 37, 250, 498, 499])
    return x0, noise, t


@pytest.mark.parametrize("kind", PREDICTIONS)
def test_target_converts_back_to_the_true_noise_and_data(sched, kind):
    p = Parameterization(kind, 0.4)
    x0, noise, t = _draw()
    x_t = sched.q_sample(x0, t, noise)
    out = p.target(sched, x0, noise, t)
    torch.testing.assert_close(p.to_eps(sched, out, x_t, t), noise, rtol=0, atol=1e-9)
    torch.testing.assert_close(p.to_x0(sched, out, x_t, t), x0, rtol=0, atol=1e-8)


def _as(sched, t):
    return sched.sqrt_alpha_bar[t].reshape(-1, 1, 1), sched.sqrt_one_minus_alpha_bar[t].reshape(-1, 1, 1)


def test_v_target_is_the_textbook_velocity(sched):
    x0, noise, t = _draw()
    a, s = _as(sched, t)
    torch.testing.assert_close(Parameterization("v").target(sched, x0, noise, t), a * noise - s * x0)


def test_edm_preconditioning(sched):
    """c_in x_t has unit variance for σ_d-std data at every t; the target has unit variance too."""
    sd = 0.4
    p = Parameterization("edm", sd)
    g = torch.Generator().manual_seed(1)
    x0 = sd * torch.randn(6, 4000, generator=g, dtype=torch.float64)
    noise = torch.randn(6, 4000, generator=g, dtype=torch.float64)
    t = torch.tensor([0, 1, 37, 250, 498, 499])
    x_t = sched.q_sample(x0, t, noise)
    torch.testing.assert_close(p.net_input(sched, x_t, t).std(dim=1), torch.ones(6, dtype=torch.float64),
                               rtol=0, atol=0.05)
    torch.testing.assert_close(p.target(sched, x0, noise, t).std(dim=1), torch.ones(6, dtype=torch.float64),
                               rtol=0, atol=0.05)
    # x̂0 from a zero output is the best linear estimate: ≈ x_t at t = 0, ≈ 0 at t = 499
    x0_lin = p.to_x0(sched, torch.zeros_like(x_t), x_t, t)
    assert (x0_lin[0] - x_t[0]).abs().max() < 0.01 * x_t[0].abs().max()
    assert x0_lin[-1].std() < 0.2 * sd
    # scalar t broadcasts
    torch.testing.assert_close(p.net_input(sched, x_t[:1], torch.tensor(37)), p.net_input(sched, x_t[:1],
                                                                                       torch.tensor([37])))


def test_eps_loss_is_the_noise_loss(sched):
    x0, noise, t = _draw()
    net = lambda x, tt: 0.7 * x + 0.01 * tt.reshape(-1, 1, 1)  # noqa: E731
    assert diffusion_loss(sched, net, x0, t, noise).item() == sched.noise_loss(net, x0, t, noise).item()
    per = diffusion_loss(sched, net, x0, t, noise, per_example=True)
    torch.testing.assert_close(per, sched.noise_loss(net, x0, t, noise, per_example=True))


def test_x0_loss_and_velocity_term(sched):
    x0, noise, t = _draw()
    perfect = lambda x, tt: x0  # noqa: E731
    x0p = Parameterization("x0")
    assert diffusion_loss(sched, perfect, x0, t, noise, param=x0p, velocity_weight=5.0).item() == 0.0
    shifted = lambda x, tt: x0 + 0.1  # noqa: E731  constant offset: no velocity error
    assert diffusion_loss(sched, shifted, x0, t, noise, param=x0p, velocity_weight=5.0).item() == \
        pytest.approx(0.01)
    ramp = torch.arange(5, dtype=torch.float64).reshape(1, 5, 1) * 0.1  # Δ = 0.1 every frame
    drift = lambda x, tt: x0 + ramp  # noqa: E731
    plain = diffusion_loss(sched, drift, x0, t, noise, param=x0p).item()
    with_vel = diffusion_loss(sched, drift, x0, t, noise, param=x0p, velocity_weight=2.0).item()
    assert with_vel - plain == pytest.approx(2.0 * 0.01)


def test_feature_weight_scales_each_last_dim_error(sched):
    x0, noise, t = _draw()
    d = x0.shape[-1]
    x0p = Parameterization("x0")
    off = torch.zeros(d, dtype=x0.dtype)
    off[0] = 0.1  # error only in feature 0
    wrong = lambda x, tt: x0 + off  # noqa: E731
    base = diffusion_loss(sched, wrong, x0, t, noise, param=x0p).item()
    w = torch.ones(d)
    w[0] = 3.0
    assert diffusion_loss(sched, wrong, x0, t, noise, param=x0p, feature_weight=w).item() == pytest.approx(3 * base)
    w[0], w[1] = 1.0, 50.0  # weight where there is no error changes nothing
    assert diffusion_loss(sched, wrong, x0, t, noise, param=x0p, feature_weight=w).item() == pytest.approx(base)
    assert diffusion_loss(sched, wrong, x0, t, noise, param=x0p, feature_weight=torch.ones(d)).item() == base


def test_bad_prediction_and_shapes(sched):
    x0, noise, t = _draw()
    with pytest.raises(ValueError, match="prediction must be one of"):
        Parameterization("score")
    with pytest.raises(ValueError, match="sigma_data"):
        Parameterization("edm", 0.0)
    with pytest.raises(ValueError, match="noise shape"):
        diffusion_loss(sched, lambda x, tt: x, x0, t, noise[:, :2])
    with pytest.raises(UserError, match="diffusion.prediction"):
        build_config(overrides=["diffusion.prediction=score"])
    with pytest.raises(UserError, match="velocity_weight"):
        build_config(overrides=["diffusion.velocity_weight=-1"])


@pytest.mark.parametrize("kind", ["x0", "v", "edm"])
def test_guidance_on_raw_outputs_equals_guidance_on_eps(sched, kind):
    """Composite weights sum to one, so combining raw outputs then converting == converting each branch."""
    g = torch.Generator().manual_seed(3)
    x_t = torch.randn(4, 5, 3, generator=g, dtype=torch.float64)
    t = torch.tensor([3, 100, 300, 499])
    e0, e1, e2 = (torch.randn(4, 5, 3, generator=g, dtype=torch.float64) for _ in range(3))
    g_a, g_s = 1.15, 6.0
    raw = e0 + g_a * (e1 - e0) + g_s * (e2 - e1)
    p = Parameterization(kind, 0.4)
    conv = [p.to_eps(sched, e, x_t, t) for e in (e0, e1, e2)]
    per_branch = conv[0] + g_a * (conv[1] - conv[0]) + g_s * (conv[2] - conv[1])
    torch.testing.assert_close(p.to_eps(sched, raw, x_t, t), per_branch, rtol=1e-9, atol=1e-9)


def _ab(sched, t):
    return sched.alpha_bar[t].to(torch.float64).reshape(-1, 1)


def test_exact_x0_oracle_through_as_eps_model_samples_the_gaussian(sched):
    """E[x0 | x_t] for x0 ~ N(μ, σ²) wrapped as an ε-model: DDIM follows the exact probability flow."""
    def x0_oracle(x, t):
        tt = torch.as_tensor(t).expand(x.shape[0])
        a = _ab(sched, tt)
        return MU + SIGMA ** 2 * a.sqrt() * (x - a.sqrt() * MU) / (a * SIGMA ** 2 + 1 - a)

    def eps_oracle(x, t):
        a = _ab(sched, torch.as_tensor(t).expand(x.shape[0]))
        return (1 - a).sqrt() * (x - a.sqrt() * MU) / (a * SIGMA ** 2 + 1 - a)

    x_T = torch.randn(200, 100, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    out = ddim_sample(as_eps_model(x0_oracle, sched, Parameterization("x0")), sched, x_T, steps=500)
    # the wrapped x0 oracle is the ε oracle: the same path to rounding
    torch.testing.assert_close(out, ddim_sample(eps_oracle, sched, x_T, steps=500), rtol=0, atol=1e-9)
    a = float(sched.alpha_bar[-1])
    exact = MU + SIGMA * (x_T - math.sqrt(a) * MU) / math.sqrt(a * SIGMA ** 2 + 1 - a)
    assert (out - exact).pow(2).mean().sqrt().item() < 3e-3
    assert abs(out.mean().item() - MU) < 0.025 and abs(out.std().item() - SIGMA) < 0.012
    assert as_eps_model(x0_oracle, sched, Parameterization()) is x0_oracle

    # the same oracle in EDM form: F* = (x0* − c_skip x_t)/c_out, fed c_in x_t
    p = Parameterization("edm", 0.4)

    def edm_oracle(x_in, t):
        tt = torch.as_tensor(t).expand(x_in.shape[0])
        a = _ab(sched, tt)
        x_t = x_in * (a * 0.16 + 1 - a).sqrt()
        c_skip, c_out, _ = p._edm(a.sqrt(), (1 - a).sqrt())
        return (x0_oracle(x_t, t) - c_skip * x_t) / c_out

    out_edm = ddim_sample(as_eps_model(edm_oracle, sched, p), sched, x_T, steps=500)
    torch.testing.assert_close(out_edm, out, rtol=0, atol=1e-8)


def test_denoiser_carries_its_parameterization():
    assert build_denoiser(build_config()).parameterization.kind == build_config().diffusion.prediction
    paper = build_config(preset_name="paper", overrides=["denoiser.width=32", "denoiser.depth=1", "denoiser.heads=2"])
    assert build_denoiser(paper).parameterization == Parameterization("eps", paper.diffusion.sigma_data)
    den = build_denoiser(build_config(overrides=["diffusion.prediction=edm", "diffusion.sigma_data=0.5"]))
    assert den.parameterization == Parameterization("edm", 0.5)


def test_config_accepts_exactly_the_parameterizations():
    """config.py keeps its own list (it must not import torch); it has to stay equal to PREDICTIONS."""
    for kind in PREDICTIONS:
        assert build_config(overrides=[f"diffusion.prediction={kind}"]).diffusion.prediction == kind
    with pytest.raises(UserError):
        build_config(overrides=["diffusion.prediction=eps2"])
