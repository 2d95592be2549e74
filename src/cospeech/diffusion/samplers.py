"""Reverse-process samplers: DDPM (reference), DDIM, DPM-Solver++(2M).

Every sampler is a pure function of

* ``model_fn(x_t, t) -> eps``: ``x_t`` of any shape ``(B, ...)``, ``t`` a
  ``LongTensor`` of shape ``(B,)`` (0-based timesteps, all equal within a
  call), returning a noise prediction shaped like ``x_t`` (guidance, if any,
  is already inside ``model_fn``, see :mod:`cospeech.diffusion.guidance`);
* a :class:`~cospeech.diffusion.schedule.NoiseSchedule` with ``T`` steps;
* ``x_T``: the initial noise ``(B, ...)``, passed in so results are
  reproducible; stochastic samplers also take a ``torch.Generator``.

They know nothing of audio, style or skeletons.  Schedule coefficients are
computed in float64 (python floats); the state is kept in ``x_T``'s dtype
(promoted to at least float32) and the result is returned in ``x_T``'s dtype.
No autograd graph is built (``torch.no_grad``), and nothing is modified in
place, so the samplers also run under ``torch.inference_mode()``.

``callback(i, t, x, x0_hat)``, if given, is called after step ``i``
(0-based) with the timestep ``t`` the model was evaluated at, the new state
``x`` and the current clean-data estimate ``x0_hat``.

Time grids for few-step samplers (:func:`timestep_grid`): the default is
**trailing** spacing, ``t_i = round(T - i T/n) - 1`` for ``i = 0..n-1``
(diffusers' ``timestep_spacing="trailing"``; Lin et al. 2024, "Common
diffusion noise schedules and sample steps are flawed").  It always starts at
``t = T-1``, where ``x_T`` is a valid sample of the noisiest marginal, and is
uniform in ``t``; diffusers' DDIM default ``"leading"`` starts at
``T - T/n`` and so feeds pure noise to a less noisy level.  With ``n = T``
it is the full chain ``T-1, ..., 0``.  After the last grid point every
sampler takes one final step to clean data (alpha_bar = 1, i.e. DDIM's
``set_alpha_to_one`` / diffusers' ``final_sigmas_type="zero"``).
"""

from __future__ import annotations

import math
from typing import Callable, Optional

import torch

from .schedule import EpsModel, NoiseSchedule, _randn_like

Tensor = torch.Tensor
Callback = Callable[[int, int, Tensor, Tensor], None]

__all__ = ["timestep_grid", "ddpm_sample", "ddim_sample", "dpm_solver_pp_sample", "distilled_sample", "distilled_chain",
           "nested_grid", "ddim_step", "SAMPLERS", "sample", "Callback"]

SPACINGS = ("trailing", "leading", "linspace")


def timestep_grid(num_train_steps: int, steps: int, spacing: str = "trailing") -> list[int]:
    """Descending integer timesteps at which a ``steps``-step sampler calls the model.

    ``spacing``: ``"trailing"`` (default, includes ``T-1``; see module doc),
    ``"leading"`` (``(n-1-i) * (T // n)``, diffusers' DDIM default, lowest
    point 0), ``"linspace"`` (``round(linspace(T-1, 0, n))``, includes both
    ends).  Returns ``steps`` distinct values in ``[0, T-1]``.
    """
    T = int(num_train_steps)
    n = int(steps)
    if not 1 <= n <= T:
        raise ValueError(f"steps must be in [1, {T}], got {steps}")
    if spacing == "trailing":
        grid = [int(round(T - i * T / n)) - 1 for i in range(n)]
    elif spacing == "leading":
        grid = [(n - 1 - i) * (T // n) for i in range(n)]
    elif spacing == "linspace":
        grid = [int(round((T - 1) * (1.0 - i / (n - 1)))) if n > 1 else T - 1 for i in range(n)]
    else:
        raise ValueError(f"spacing must be one of {SPACINGS}, got {spacing!r}")
    if any(a <= b for a, b in zip(grid, grid[1:])) or grid[-1] < 0 or grid[0] > T - 1:
        raise AssertionError(f"internal error: bad grid {grid}")  # pragma: no cover
    return grid


# ---------------------------------------------------------------- helpers
def _work_dtype(x_T: Tensor) -> torch.dtype:
    if not x_T.dtype.is_floating_point:
        raise TypeError(f"x_T must be a floating-point tensor, got {x_T.dtype}")
    return torch.promote_types(x_T.dtype, torch.float32)


def _call(model_fn: EpsModel, x: Tensor, t: int, in_dtype: torch.dtype) -> Tensor:
    """Evaluate ``model_fn`` at integer timestep ``t`` for the whole batch."""
    tt = torch.full((x.shape[0],), t, dtype=torch.long, device=x.device)
    eps = model_fn(x.to(in_dtype), tt)
    if eps.shape != x.shape:
        raise ValueError(f"model_fn returned shape {tuple(eps.shape)}, expected {tuple(x.shape)}")
    return eps.to(x.dtype)


def _abar(schedule: NoiseSchedule, t: int) -> float:
    """alpha_bar_t as a python float; ``t = -1`` means clean data (alpha_bar = 1)."""
    return 1.0 if t < 0 else float(schedule.alpha_bar[t])


def _check(schedule: NoiseSchedule, x_T: Tensor) -> None:
    if x_T.dim() < 1 or x_T.shape[0] < 1:
        raise ValueError("x_T must have a leading batch dimension (B, ...) with B >= 1")
    if not isinstance(schedule, NoiseSchedule):
        raise TypeError("schedule must be a NoiseSchedule")


# ------------------------------------------------------------------ DDPM
@torch.no_grad()
def ddpm_sample(model_fn: EpsModel, schedule: NoiseSchedule, x_T: Tensor, *,
                generator: Optional[torch.Generator] = None, clip_x0: Optional[float] = None,
                variance: str = "small", callback: Optional[Callback] = None) -> Tensor:
    """Ancestral DDPM sampling over all ``T`` steps (the paper's 500-step reference).

    For ``t = T-1, ..., 0``: ``x0_hat = (x_t - sqrt(1-alpha_bar_t) eps) /
    sqrt(alpha_bar_t)`` (clamped to ``[-clip_x0, clip_x0]`` if given), then
    ``x_{t-1} = mu~_t(x_t, x0_hat) + sqrt(var_t) z`` with the posterior mean
    mu~_t of q(x_{t-1} | x_t, x0) and ``var_t`` = beta~_t (``variance="small"``,
    DDPM "fixed small", the default) or beta_t (``"large"``); no noise is added
    at ``t = 0``, so the result is ``x0_hat`` at ``t = 0``.  ``z`` is drawn from
    ``generator`` (``T-1`` draws shaped like ``x_T``).  Returns ``(B, ...)``
    in ``x_T``'s dtype.
    """
    _check(schedule, x_T)
    var = schedule.variance(variance)
    wd = _work_dtype(x_T)
    x = x_T.to(wd)
    for i, t in enumerate(range(schedule.steps - 1, -1, -1)):
        eps = _call(model_fn, x, t, x_T.dtype)
        ab = _abar(schedule, t)
        x0 = (x - math.sqrt(1.0 - ab) * eps) / math.sqrt(ab)
        if clip_x0 is not None:
            x0 = x0.clamp(-clip_x0, clip_x0)
        mean = (float(schedule.posterior_mean_coef_x0[t]) * x0
                + float(schedule.posterior_mean_coef_xt[t]) * x)
        if t > 0:
            x = mean + math.sqrt(float(var[t])) * _randn_like(x, generator)
        else:
            x = mean
        if callback is not None:
            callback(i, t, x, x0)
    return x.to(x_T.dtype)


# ------------------------------------------------------------------ DDIM
@torch.no_grad()
def ddim_sample(model_fn: EpsModel, schedule: NoiseSchedule, x_T: Tensor, *, steps: int,
                eta: float = 0.0, generator: Optional[torch.Generator] = None,
                spacing: str = "trailing", callback: Optional[Callback] = None) -> Tensor:
    """DDIM (Song et al. 2021) on a ``steps``-point grid (:func:`timestep_grid`).

    From grid point ``t`` to the next one ``s`` (clean data after the last):
    ``x_s = sqrt(alpha_bar_s) x0_hat + sqrt(1 - alpha_bar_s - sigma^2) eps + sigma z``
    with ``sigma = eta sqrt((1-alpha_bar_s)/(1-alpha_bar_t)) sqrt(1 - alpha_bar_t/alpha_bar_s)``.
    ``eta = 0`` is deterministic (a first-order solver of the probability-flow
    ODE); ``eta = 1`` with ``steps = T`` is exactly DDPM with fixed-small
    variance (same noise draws from ``generator``).  Noise is drawn only when
    ``sigma > 0``.  Returns ``(B, ...)`` in ``x_T``'s dtype.
    """
    _check(schedule, x_T)
    if eta < 0:
        raise ValueError(f"eta must be >= 0, got {eta}")
    grid = timestep_grid(schedule.steps, steps, spacing)
    wd = _work_dtype(x_T)
    x = x_T.to(wd)
    for i, t in enumerate(grid):
        s = grid[i + 1] if i + 1 < len(grid) else -1
        ab_t, ab_s = _abar(schedule, t), _abar(schedule, s)
        eps = _call(model_fn, x, t, x_T.dtype)
        x0 = (x - math.sqrt(1.0 - ab_t) * eps) / math.sqrt(ab_t)
        sigma = eta * math.sqrt((1.0 - ab_s) / (1.0 - ab_t) * (1.0 - ab_t / ab_s))
        x = math.sqrt(ab_s) * x0 + math.sqrt(max(1.0 - ab_s - sigma * sigma, 0.0)) * eps
        if sigma > 0.0:
            x = x + sigma * _randn_like(x, generator)
        if callback is not None:
            callback(i, t, x, x0)
    return x.to(x_T.dtype)


# ---------------------------------------------------------- DPM-Solver++
@torch.no_grad()
def dpm_solver_pp_sample(model_fn: EpsModel, schedule: NoiseSchedule, x_T: Tensor, *,
                         steps: int, order: int = 2, spacing: str = "trailing",
                         callback: Optional[Callback] = None) -> Tensor:
    """DPM-Solver++ multistep (Lu et al. 2022) in data prediction, ``steps`` model calls.

    Discrete-time schedule: ``alpha_t = sqrt(alpha_bar_t)``, ``sigma_t =
    sqrt(1 - alpha_bar_t)``, ``lambda_t = log(alpha_t / sigma_t)``; data
    prediction ``D_t = x0_hat(x_t, t)``.  Step from grid point ``s`` to ``t``
    with ``h = lambda_t - lambda_s``:

    * order 1 (= DDIM, eta 0): ``x_t = (sigma_t/sigma_s) x_s - alpha_t (e^{-h} - 1) D_s``;
    * order 2 (2M, "midpoint" form as diffusers' default): ``D_s`` is replaced by
      ``D_s + (D_s - D_prev) / (2 r)``, ``r = h_prev / h``, using the previous
      grid point's data prediction (no extra model calls).

    The first step is first order (no history).  The final step goes to clean
    data (``lambda = +inf``, ``x_0 = D_s``) and is necessarily first order --
    the 2M correction diverges as ``h -> inf`` -- which is what diffusers does
    with ``final_sigmas_type="zero"`` (it forces the lower-order final step).
    Time grid: uniform in ``t``, trailing by default (:func:`timestep_grid`),
    the same grid as :func:`ddim_sample` so the two are comparable step for
    step.  Use trailing: grids that end at ``t = 0`` (``"leading"``,
    ``"linspace"``) make the last 2M step span a large lambda jump into
    ``t = 0`` and overshoot (on the Gaussian test, 10 steps: rms error 0.17
    vs 0.049 trailing); on the trailing grid, dropping to first order before
    the final step (diffusers' ``lower_order_final``) only adds error (0.077).
    Returns ``(B, ...)`` in ``x_T``'s dtype.
    """
    return _dpm_solver_pp(model_fn, schedule, x_T, steps=steps, order=order, spacing=spacing, callback=callback)


# ------------------------------------------------------ DPM-Solver++ SDE
@torch.no_grad()
def dpm_solver_pp_sde_sample(model_fn: EpsModel, schedule: NoiseSchedule, x_T: Tensor, *,
                             steps: int, order: int = 2, generator: Optional[torch.Generator] = None,
                             spacing: str = "trailing", callback: Optional[Callback] = None) -> Tensor:
    """SDE-DPM-Solver++ multistep (Lu et al. 2022, §5), ``steps`` model calls: a stochastic few-step sampler.

    Same grid, ``lambda_t`` and data prediction ``D`` as :func:`dpm_solver_pp_sample`.
    Step from grid point ``s`` to ``t`` with ``h = lambda_t - lambda_s``::

        x_t = (sigma_t / sigma_s) e^{-h} x_s + alpha_t (1 - e^{-2h}) D_hat + sigma_t sqrt(1 - e^{-2h}) z

    with ``D_hat = D_s`` for order 1 (which is exactly DDIM with ``eta = 1``)
    and, for order 2 (2M, "midpoint"), ``D_hat = D_s + (D_s - D_prev) / (2 r)``,
    ``r = h_prev / h``.  The final step returns ``D`` (clean data, no noise).
    ``z`` comes from ``generator`` (``steps - 1`` draws shaped like ``x_T``).

    Why it is here: few-step ancestral sampling under-disperses, because each
    step uses the *mean* x0 estimate and so drops Var(x0 | x_t).  On the exact
    Gaussian oracle (x0 ~ N(0.3, 0.5^2), ``tests/test_diffusion_gaussian.py``)
    15 steps give s.d. 0.493 here against DDIM eta = 1's 0.393 and DDPM-500's
    0.495: the second-order term restores what the big steps lose.  (It
    overshoots slightly with more steps: 0.51 at 20, 0.52 at 25.)
    Returns ``(B, ...)`` in ``x_T``'s dtype.
    """
    return _dpm_solver_pp(model_fn, schedule, x_T, steps=steps, order=order, spacing=spacing, callback=callback,
                          sde=True, generator=generator)


def _dpm_solver_pp(model_fn: EpsModel, schedule: NoiseSchedule, x_T: Tensor, *, steps: int, order: int,
                   spacing: str, callback: Optional[Callback], sde: bool = False,
                   generator: Optional[torch.Generator] = None) -> Tensor:
    """The multistep loop of :func:`dpm_solver_pp_sample` (``sde=False``) and
    :func:`dpm_solver_pp_sde_sample` (``sde=True``): the same grid, data prediction
    and 2M correction; only the update from ``s`` to ``t`` differs."""
    _check(schedule, x_T)
    if order not in (1, 2):
        raise ValueError(f"order must be 1 or 2, got {order}")
    grid = timestep_grid(schedule.steps, steps, spacing)
    wd = _work_dtype(x_T)
    x = x_T.to(wd)
    d_prev: Optional[Tensor] = None
    h_prev = 0.0
    for i, s in enumerate(grid):
        t = grid[i + 1] if i + 1 < len(grid) else -1
        ab_s = _abar(schedule, s)
        eps = _call(model_fn, x, s, x_T.dtype)
        d = (x - math.sqrt(1.0 - ab_s) * eps) / math.sqrt(ab_s)
        if t < 0:
            x = d
        else:
            ab_t = _abar(schedule, t)
            lam_s = 0.5 * (math.log(ab_s) - math.log1p(-ab_s))
            lam_t = 0.5 * (math.log(ab_t) - math.log1p(-ab_t))
            h = lam_t - lam_s
            if order == 2 and d_prev is not None:
                d_hat = d + (0.5 * h / h_prev) * (d - d_prev)
            else:
                d_hat = d
            if sde:
                decay = -math.expm1(-2.0 * h)  # 1 - e^{-2h}
                x = (math.sqrt((1.0 - ab_t) / (1.0 - ab_s)) * math.exp(-h) * x
                     + math.sqrt(ab_t) * decay * d_hat
                     + math.sqrt((1.0 - ab_t) * decay) * _randn_like(x, generator))
            else:
                x = (math.sqrt((1.0 - ab_t) / (1.0 - ab_s)) * x
                     - math.sqrt(ab_t) * math.expm1(-h) * d_hat)
            h_prev = h
        d_prev = d
        if callback is not None:
            callback(i, s, x, d)
    return x.to(x_T.dtype)


# ------------------------------------------------------------- distilled
def nested_grid(num_train_steps: int, steps: int) -> list[int]:
    """The ``steps``-point grid of :func:`distilled_sample`, descending: ``τ_k = round(k T / n) − 1``,
    ``k = n..1`` (level k of n, level 0 = clean data) -- the trailing grid of :func:`timestep_grid`.

    Grids nest: level ``2k`` of ``2n`` steps is level ``k`` of ``n`` (the same number ``k T / n``
    is rounded), so every step of an ``n``-step sampler spans exactly two steps of the ``2n``-step
    one -- what progressive distillation (Salimans & Ho 2022) needs.  For T = 500:
    n = 4 -> [499, 374, 249, 124].
    """
    return timestep_grid(num_train_steps, steps, "trailing")


def ddim_step(x: Tensor, x0: Tensor, ab_t: float, ab_s: float) -> Tensor:
    """Deterministic DDIM from ``x`` (at ᾱ_t) to ᾱ_s given the data estimate ``x0``:
    ``x_s = α_s x0 + (σ_s/σ_t)(x − α_t x0)``, α = √ᾱ, σ = √(1 − ᾱ) (ᾱ_s = 1: ``x0`` itself)."""
    if ab_s >= 1.0:
        return x0
    a_t, a_s = math.sqrt(ab_t), math.sqrt(ab_s)
    r = math.sqrt((1.0 - ab_s) / (1.0 - ab_t))
    return a_s * x0 + r * (x - a_t * x0)


@torch.no_grad()
def distilled_sample(model_fn: EpsModel, schedule: NoiseSchedule, x_T: Tensor, *, steps: int,
                     callback: Optional[Callback] = None) -> Tensor:
    """:func:`distilled_chain` without gradients: the sampler of a step-distilled student (its doc)."""
    return distilled_chain(model_fn, schedule, x_T, steps=steps, callback=callback)


def distilled_chain(model_fn: EpsModel, schedule: NoiseSchedule, x_T: Tensor, *, steps: int,
                    callback: Optional[Callback] = None) -> Tensor:
    """The sampler of a step-distilled student: ``steps`` deterministic DDIM steps on :func:`nested_grid`.

    Exactly ``steps`` calls of ``model_fn`` (one per grid point τ_n .. τ_1), each followed by
    :func:`ddim_step` to the next level (clean data after τ_1); no noise, so the result is a
    function of ``x_T`` alone.  With ``steps = n`` it is what a student distilled for ``n`` steps
    was trained to do (each of its steps = two steps of its ``2n``-step teacher).  Returns
    ``(B, ...)`` in ``x_T``'s dtype.  Differentiable (no ``no_grad`` here): the distributional stage
    of a distillation backpropagates through the whole chain; :func:`distilled_sample` is this
    without gradients.
    """
    _check(schedule, x_T)
    grid = nested_grid(schedule.steps, steps)
    x = x_T.to(_work_dtype(x_T))
    for i, t in enumerate(grid):
        s = grid[i + 1] if i + 1 < len(grid) else -1
        ab_t = _abar(schedule, t)
        eps = _call(model_fn, x, t, x_T.dtype)
        x0 = (x - math.sqrt(1.0 - ab_t) * eps) / math.sqrt(ab_t)
        x = ddim_step(x, x0, ab_t, _abar(schedule, s))
        if callback is not None:
            callback(i, t, x, x0)
    return x.to(x_T.dtype)


# -------------------------------------------------------------- registry
SAMPLERS: dict[str, Callable[..., Tensor]] = {
    "ddpm": ddpm_sample,
    "ddim": ddim_sample,
    "dpm_solver_pp": dpm_solver_pp_sample,
    "dpm_solver_pp_sde": dpm_solver_pp_sde_sample,
    "distilled": distilled_sample,
}


def sample(name: str, model_fn: EpsModel, schedule: NoiseSchedule, x_T: Tensor, *,
           steps: Optional[int] = None, **kwargs) -> Tensor:
    """Dispatch to ``SAMPLERS[name]`` (``"ddpm"``, ``"ddim"``, ``"dpm_solver_pp"``, ``"dpm_solver_pp_sde"``,
    ``"distilled"``).

    ``steps``: number of model calls.  DDPM always runs all ``T`` steps
    (``steps`` must be ``None`` or ``T``); the others need it.
    Other keyword arguments (``eta``, ``generator``, ``order``, ``spacing``,
    ``clip_x0``, ``variance``, ``callback``) go to the sampler.
    """
    try:
        fn = SAMPLERS[name]
    except KeyError:
        raise ValueError(f"unknown sampler {name!r} (choose from {', '.join(SAMPLERS)})") from None
    if fn is ddpm_sample:
        if steps is not None and steps != schedule.steps:
            raise ValueError(f"ddpm always runs all {schedule.steps} steps; got steps={steps} "
                             f"(use 'ddim' with eta=1 for a shorter stochastic chain)")
        return fn(model_fn, schedule, x_T, **kwargs)
    if steps is None:
        raise ValueError(f"sampler {name!r} needs steps=")
    return fn(model_fn, schedule, x_T, steps=steps, **kwargs)
