"""What the network's input and output mean: ε, x0, v or EDM-preconditioned x0.

The samplers speak ε only (``model_fn(x_t, t) -> ε``).  A network may
instead be trained to output the clean data x̂0 (MDM), the velocity
v = a ε − s x0 (Salimans & Ho 2022), or -- ``"edm"`` -- a unit-variance
residual F with x̂0 = c_skip x_t + c_out F and input c_in x_t (Karras et al.
2022, written for the variance-preserving x_t).  :class:`Parameterization`
turns any of them into the ε the samplers expect, so sampling and guidance
never change.  With ``a = sqrt(ᾱ_t)``, ``s = sqrt(1 − ᾱ_t)`` and the data
std σ_d::

    kind    network input   ε̂ from the output ``out``
    "eps"   x_t             out                      (DiffGesture, the paper)
    "x0"    x_t             (x_t − a·out) / s
    "v"     x_t             a·out + s·x_t
    "edm"   c_in·x_t        (x_t − a·x̂0) / s,  x̂0 = c_skip·x_t + c_out·out

    c_skip = a σ_d² / (a² σ_d² + s²),  c_out = s σ_d / sqrt(a² σ_d² + s²),
    c_in = 1 / sqrt(a² σ_d² + s²)

Every output map is affine in ``out`` with coefficients that do not depend on
the guidance branch, and the input scaling is the same for every branch, so a
guidance combination whose weights sum to one (``ε0 + g_a(ε1 − ε0) +
g_s(ε2 − ε1)``) gives the same ε̂ whether it combines raw outputs or
converted ones.

Why anything but ε: at t = 499 the paper's ε-prediction places x̂0 =
(x_t − 0.997 ε̂)/0.082, so ε must be right to ~1e-3 before samples are
anything but noise, and a small model trained for minutes on a CPU never
gets there.  "edm" hands the network the easy parts (x̂0 ≈ x_t at low noise,
≈ the data mean at high noise) and leaves it a unit-variance residual at every
t; see the prior recipe for the measurements.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import torch

from .schedule import EpsModel, NoiseSchedule

Tensor = torch.Tensor

#: The parameterisations a network may be trained with.
PREDICTIONS = ("eps", "x0", "v", "edm")

__all__ = ["PREDICTIONS", "Parameterization", "as_eps_model", "diffusion_loss"]


@dataclass(frozen=True)
class Parameterization:
    """One of :data:`PREDICTIONS`; ``sigma_data`` (σ_d, the data std) is used by ``"edm"`` only.

    Every method takes the schedule, tensors ``(B, ...)`` and integer
    timesteps ``t`` of shape ``(B,)`` (or a scalar, broadcast over B).
    """

    kind: str = "eps"
    sigma_data: float = 1.0

    def __post_init__(self) -> None:
        if self.kind not in PREDICTIONS:
            raise ValueError(f"prediction must be one of {', '.join(PREDICTIONS)}, got {self.kind!r}")
        if not (math.isfinite(self.sigma_data) and self.sigma_data > 0):
            raise ValueError(f"sigma_data must be a finite number > 0, got {self.sigma_data}")

    def _as(self, schedule: NoiseSchedule, t: Tensor, like: Tensor) -> tuple[Tensor, Tensor]:
        t = torch.as_tensor(t)
        if t.ndim == 0:
            t = t.expand(like.shape[0])
        return (schedule._gather(schedule.sqrt_alpha_bar, t, like),
                schedule._gather(schedule.sqrt_one_minus_alpha_bar, t, like))

    def _edm(self, a: Tensor, s: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        sd2 = self.sigma_data ** 2
        norm = (a * a * sd2 + s * s).sqrt()
        return a * sd2 / norm.pow(2), s * self.sigma_data / norm, 1.0 / norm

    def net_input(self, schedule: NoiseSchedule, x_t: Tensor, t: Tensor) -> Tensor:
        """What the network is fed for ``x_t``: ``x_t`` itself, or c_in·x_t for ``"edm"``."""
        if self.kind != "edm":
            return x_t
        return self._edm(*self._as(schedule, t, x_t))[2] * x_t

    def to_x0(self, schedule: NoiseSchedule, out: Tensor, x_t: Tensor, t: Tensor) -> Tensor:
        """x̂0 implied by the network output ``out`` at ``x_t``."""
        if self.kind == "x0":
            return out
        a, s = self._as(schedule, t, x_t)
        if self.kind == "eps":
            return (x_t - s * out) / a
        if self.kind == "v":
            return a * x_t - s * out
        c_skip, c_out, _ = self._edm(a, s)
        return c_skip * x_t + c_out * out

    def to_eps(self, schedule: NoiseSchedule, out: Tensor, x_t: Tensor, t: Tensor) -> Tensor:
        """ε̂ implied by the network output ``out`` at ``x_t``."""
        if self.kind == "eps":
            return out
        a, s = self._as(schedule, t, x_t)
        if self.kind == "v":
            return a * out + s * x_t
        return (x_t - a * self.to_x0(schedule, out, x_t, t)) / s

    def target(self, schedule: NoiseSchedule, x0: Tensor, noise: Tensor, t: Tensor) -> Tensor:
        """The regression target of the network output for ``x0`` noised with ``noise`` at ``t``."""
        if self.kind == "eps":
            return noise
        if self.kind == "x0":
            return x0
        a, s = self._as(schedule, t, x0)
        if self.kind == "v":
            return a * noise - s * x0
        c_skip, c_out, _ = self._edm(a, s)
        return (x0 - c_skip * (a * x0 + s * noise)) / c_out


def as_eps_model(net_fn: Callable[[Tensor, Tensor], Tensor], schedule: NoiseSchedule,
                 param: Parameterization) -> EpsModel:
    """Wrap a raw network ``net_fn(net_input, t) -> out`` as the samplers' ``model_fn(x_t, t) -> ε̂``."""
    if param.kind == "eps":
        return net_fn

    def model_fn(x_t: Tensor, t: Tensor) -> Tensor:
        return param.to_eps(schedule, net_fn(param.net_input(schedule, x_t, t), t), x_t, t)

    return model_fn


def diffusion_loss(schedule: NoiseSchedule, net_fn: Callable[[Tensor, Tensor], Tensor], x0: Tensor,
                   t: Tensor, noise: Tensor, *, param: Parameterization = Parameterization(),
                   velocity_weight: float = 0.0, per_example: bool = False,
                   feature_weight: Tensor | None = None) -> Tensor:
    """Mean squared error of the raw network output against its target (:meth:`Parameterization.target`).

    The default ``"eps"`` is exactly :meth:`NoiseSchedule.noise_loss` (the
    paper's ‖ε − ε_θ‖²).  ``velocity_weight`` λ adds λ·‖Δx̂0 − Δx0‖² on the
    frame-to-frame differences along dim 1 (MDM's velocity term).  ``x0``,
    ``noise``: ``(B, N, ...)``; ``t``: integer ``(B,)``.  ``feature_weight``:
    weights of the last dimension (e.g. ``(126,)``, broadcast over batch and
    frames) applied to both squared errors; None = all ones.  Returns a
    scalar, or ``(B,)`` with ``per_example=True``.
    """
    if noise.shape != x0.shape:
        raise ValueError(f"noise shape {tuple(noise.shape)} != x0 shape {tuple(x0.shape)}")
    x_t = schedule.q_sample(x0, t, noise)
    out = net_fn(param.net_input(schedule, x_t, t), t.to(x0.device))
    if out.shape != x0.shape:
        raise ValueError(f"net_fn returned shape {tuple(out.shape)}, expected {tuple(x0.shape)}")
    b = x0.shape[0]
    err = (out - param.target(schedule, x0, noise, t)).pow(2)
    if feature_weight is not None:
        err = err * feature_weight.to(err)
    loss = err.reshape(b, -1).mean(dim=1) if per_example else err.mean()
    if velocity_weight:
        x0_hat = param.to_x0(schedule, out, x_t, t)
        dv = ((x0_hat[:, 1:] - x0_hat[:, :-1]) - (x0[:, 1:] - x0[:, :-1])).pow(2)
        if feature_weight is not None:
            dv = dv * feature_weight.to(dv)
        loss = loss + velocity_weight * (dv.reshape(b, -1).mean(dim=1) if per_example else dv.mean())
    return loss
