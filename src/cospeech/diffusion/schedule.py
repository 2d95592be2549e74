"""Discrete-time Gaussian noise schedule (DDPM, Ho et al. 2020).

Time convention
---------------
Timesteps are **0-based integers** ``t in {0, ..., T-1}`` (``T = steps``,
500 in the paper, as in DiffGesture).  ``t = 0`` is the *least* noisy level
(``beta_0 = beta_start``), ``t = T-1`` the noisiest (``beta_{T-1} =
beta_end``).  With ``alpha_t = 1 - beta_t`` and ``alpha_bar_t = prod_{s<=t}
alpha_s`` (the paper's :math:`\\bar\\alpha_t`) the forward process is

    x_t = sqrt(alpha_bar_t) * x0 + sqrt(1 - alpha_bar_t) * eps,  eps ~ N(0, I).

"Clean data" sits one step *before* ``t = 0`` (``alpha_bar = 1``); samplers
end there.  Models are called with integer timesteps, a ``LongTensor`` of
shape ``(B,)`` -- no embedding is computed here; the denoiser owns its time
embedding.

All schedule tensors are 1-D, length ``T``, ``float64`` on the CPU; the
methods gather per-example coefficients, cast them to the data's dtype and
device, and broadcast them over every non-batch dimension, so ``x0`` may have
any shape ``(B, ...)`` (e.g. ``(B, 34, 126)`` motion windows).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Optional

import torch

Tensor = torch.Tensor
#: ``model_fn(x_t, t) -> eps``: x_t ``(B, ...)``, t ``LongTensor (B,)``, eps like x_t.
EpsModel = Callable[[Tensor, Tensor], Tensor]

__all__ = ["NoiseSchedule", "linear_schedule", "schedule_of", "EpsModel"]


@dataclass(frozen=True, eq=False)
class NoiseSchedule:
    """Precomputed coefficients of a ``T``-step variance-preserving schedule.

    Build with :func:`linear_schedule` or :meth:`from_betas`.  Every field is
    a float64 tensor of shape ``(T,)`` indexed by the 0-based timestep ``t``:

    ``betas`` (beta_t), ``alphas`` (1 - beta_t), ``alpha_bar`` (alpha_bar_t),
    ``alpha_bar_prev`` (alpha_bar_{t-1}, with alpha_bar_{-1} = 1),
    ``sqrt_alpha_bar``, ``sqrt_one_minus_alpha_bar``,
    ``posterior_variance`` (DDPM "fixed small" beta~_t =
    beta_t (1 - alpha_bar_{t-1}) / (1 - alpha_bar_t); beta~_0 = 0),
    ``posterior_mean_coef_x0`` / ``posterior_mean_coef_xt`` (the mean of
    q(x_{t-1} | x_t, x0) = coef_x0 * x0 + coef_xt * x_t),
    ``log_snr`` (log(alpha_bar_t / (1 - alpha_bar_t)); DPM-Solver's
    lambda_t = log(sqrt(alpha_bar_t) / sqrt(1 - alpha_bar_t)) is half of it,
    see :attr:`half_log_snr`).
    """

    betas: Tensor
    alphas: Tensor
    alpha_bar: Tensor
    alpha_bar_prev: Tensor
    sqrt_alpha_bar: Tensor
    sqrt_one_minus_alpha_bar: Tensor
    posterior_variance: Tensor
    posterior_mean_coef_x0: Tensor
    posterior_mean_coef_xt: Tensor
    log_snr: Tensor

    @classmethod
    def from_betas(cls, betas: Tensor) -> "NoiseSchedule":
        """Derive every coefficient from ``betas`` (shape ``(T,)``, values in (0, 1))."""
        b = torch.as_tensor(betas, dtype=torch.float64).detach().cpu().reshape(-1).clone()
        if b.numel() < 1 or not bool(((b > 0) & (b < 1)).all()):
            raise ValueError("betas must be a non-empty 1-D sequence with values in (0, 1)")
        a = 1.0 - b
        ab = torch.cumprod(a, dim=0)
        ab_prev = torch.cat([torch.ones(1, dtype=torch.float64), ab[:-1]])
        return cls(
            betas=b,
            alphas=a,
            alpha_bar=ab,
            alpha_bar_prev=ab_prev,
            sqrt_alpha_bar=ab.sqrt(),
            sqrt_one_minus_alpha_bar=(1.0 - ab).sqrt(),
            posterior_variance=b * (1.0 - ab_prev) / (1.0 - ab),
            posterior_mean_coef_x0=b * ab_prev.sqrt() / (1.0 - ab),
            posterior_mean_coef_xt=(1.0 - ab_prev) * a.sqrt() / (1.0 - ab),
            log_snr=ab.log() - torch.log1p(-ab),
        )

    # ------------------------------------------------------------------ info
    @property
    def steps(self) -> int:
        """Number of training timesteps ``T``."""
        return int(self.betas.numel())

    @property
    def half_log_snr(self) -> Tensor:
        """DPM-Solver's lambda_t = log(alpha_t / sigma_t) = log_snr / 2, shape ``(T,)``."""
        return 0.5 * self.log_snr

    def variance(self, kind: str = "small") -> Tensor:
        """Reverse-step variance, shape ``(T,)``: ``"small"`` = beta~_t, ``"large"`` = beta_t."""
        if kind == "small":
            return self.posterior_variance
        if kind == "large":
            return self.betas
        raise ValueError(f"variance must be 'small' or 'large', got {kind!r}")

    # ------------------------------------------------------------- helpers
    def _gather(self, coef: Tensor, t: Tensor, like: Tensor) -> Tensor:
        """``coef[t]`` cast to ``like``'s dtype/device, shaped ``(B, 1, ..., 1)``."""
        t = self._check_t(t, like)
        vals = coef.index_select(0, t.detach().to("cpu", torch.long))
        return vals.to(device=like.device, dtype=like.dtype).reshape((-1,) + (1,) * (like.dim() - 1))

    def _check_t(self, t: Tensor, like: Tensor) -> Tensor:
        t = torch.as_tensor(t)
        if t.dim() == 0:
            t = t.expand(like.shape[0])
        if t.dim() != 1 or t.shape[0] != like.shape[0]:
            raise ValueError(f"t must have shape (B,) = ({like.shape[0]},), got {tuple(t.shape)}")
        if t.dtype.is_floating_point or t.dtype == torch.bool:
            raise TypeError(f"t must be an integer tensor, got {t.dtype}")
        if t.numel() and (int(t.min()) < 0 or int(t.max()) >= self.steps):
            raise ValueError(f"timesteps must lie in [0, {self.steps - 1}]")
        return t

    # --------------------------------------------------------- diffusion
    def q_sample(self, x0: Tensor, t: Tensor, noise: Tensor) -> Tensor:
        """Forward process: ``sqrt(alpha_bar_t) x0 + sqrt(1 - alpha_bar_t) noise``.

        ``x0``, ``noise``: ``(B, ...)``; ``t``: integer ``(B,)``.  Returns ``(B, ...)``.
        """
        if noise.shape != x0.shape:
            raise ValueError(f"noise shape {tuple(noise.shape)} != x0 shape {tuple(x0.shape)}")
        return (self._gather(self.sqrt_alpha_bar, t, x0) * x0
                + self._gather(self.sqrt_one_minus_alpha_bar, t, x0) * noise)

    def predict_x0(self, x_t: Tensor, t: Tensor, eps: Tensor) -> Tensor:
        """Invert :meth:`q_sample` given a noise estimate:
        ``x0_hat = (x_t - sqrt(1 - alpha_bar_t) eps) / sqrt(alpha_bar_t)``.  Shapes ``(B, ...)``.
        """
        return ((x_t - self._gather(self.sqrt_one_minus_alpha_bar, t, x_t) * eps)
                / self._gather(self.sqrt_alpha_bar, t, x_t))

    def predict_eps(self, x_t: Tensor, t: Tensor, x0: Tensor) -> Tensor:
        """Noise implied by a data estimate: ``(x_t - sqrt(alpha_bar_t) x0) / sqrt(1 - alpha_bar_t)``."""
        return ((x_t - self._gather(self.sqrt_alpha_bar, t, x_t) * x0)
                / self._gather(self.sqrt_one_minus_alpha_bar, t, x_t))

    def posterior_mean(self, x_t: Tensor, t: Tensor, x0: Tensor) -> Tensor:
        """Mean of q(x_{t-1} | x_t, x0), shape ``(B, ...)``."""
        return (self._gather(self.posterior_mean_coef_x0, t, x_t) * x0
                + self._gather(self.posterior_mean_coef_xt, t, x_t) * x_t)

    def sample_timesteps(self, batch: int, generator: Optional[torch.Generator] = None,
                         device: Optional[torch.device | str] = None) -> Tensor:
        """Uniform integer timesteps in ``[0, T-1]``, ``LongTensor`` of shape ``(batch,)``.

        Drawn on ``generator``'s device (CPU by default), then moved to ``device``.
        """
        gen_device = generator.device if generator is not None else torch.device("cpu")
        t = torch.randint(0, self.steps, (batch,), generator=generator, device=gen_device)
        return t.to(device) if device is not None else t

    def noise_loss(self, model_fn: EpsModel, x0: Tensor, t: Optional[Tensor] = None,
                   noise: Optional[Tensor] = None, *, per_example: bool = False,
                   generator: Optional[torch.Generator] = None) -> Tensor:
        """Standard noise-prediction objective ``|| eps - eps_theta(x_t, t) ||^2``.

        ``x0``: clean data ``(B, ...)``.  ``t`` (``(B,)``) and ``noise`` (like ``x0``)
        are drawn with ``generator`` when omitted (t uniform, noise ~ N(0, I)).
        ``model_fn(x_t, t)`` must return a tensor shaped like ``x0``.  Returns the
        mean squared error over all elements (a scalar), or with
        ``per_example=True`` the mean over each example's elements, shape ``(B,)``.
        """
        if t is None:
            t = self.sample_timesteps(x0.shape[0], generator, device=x0.device)
        if noise is None:
            noise = _randn_like(x0, generator)
        x_t = self.q_sample(x0, t, noise)
        eps = model_fn(x_t, t.to(x0.device))
        if eps.shape != x0.shape:
            raise ValueError(f"model_fn returned shape {tuple(eps.shape)}, expected {tuple(x0.shape)}")
        err = (eps - noise).pow(2)
        if per_example:
            return err.reshape(err.shape[0], -1).mean(dim=1)
        return err.mean()


def _randn_like(x: Tensor, generator: Optional[torch.Generator]) -> Tensor:
    """Standard normal noise shaped like ``x``, drawn on the generator's device."""
    gen_device = generator.device if generator is not None else x.device
    z = torch.randn(x.shape, generator=generator, device=gen_device, dtype=x.dtype)
    return z.to(x.device)


def linear_schedule(steps: int = 500, beta_start: float = 1e-4,
                    beta_end: float = 0.02) -> NoiseSchedule:
    """Linear beta schedule ``beta_t = beta_start + (beta_end - beta_start) t / (T-1)``.

    Defaults are the paper's / DiffGesture's (500 steps, 1e-4 .. 0.02), i.e.
    ``beta_0 = 1e-4`` and ``beta_{499} = 0.02``.
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    if not (0.0 < beta_start < 1.0 and 0.0 < beta_end < 1.0) or math.isnan(beta_start + beta_end):
        raise ValueError("beta_start and beta_end must lie in (0, 1)")
    if steps == 1:
        betas = torch.tensor([beta_start], dtype=torch.float64)
    else:
        betas = torch.linspace(beta_start, beta_end, steps, dtype=torch.float64)
    return NoiseSchedule.from_betas(betas)


def schedule_of(cfg) -> NoiseSchedule:
    """The training noise schedule of a config: ``cfg`` is a ``cospeech.config.Config`` or its
    ``DiffusionConfig`` (anything with ``steps``, ``beta_start``, ``beta_end``, or a ``.diffusion`` that has
    them); :func:`linear_schedule` of those.  The one place a run's schedule is rebuilt."""
    d = getattr(cfg, "diffusion", cfg)
    return linear_schedule(int(d.steps), float(d.beta_start), float(d.beta_end))
