"""Diffusion machinery: schedule, samplers, guidance.  Imports only torch.

* :mod:`.schedule` -- :class:`NoiseSchedule`, :func:`linear_schedule`,
  :func:`schedule_of` (a config's schedule; 500 steps, beta 1e-4 .. 0.02, 0-based timesteps ``t in [0, T-1]``),
  forward process and the noise-prediction loss.
* :mod:`.samplers` -- :func:`ddpm_sample` (500-step reference),
  :func:`ddim_sample`, :func:`dpm_solver_pp_sample`, :func:`dpm_solver_pp_sde_sample`, :data:`SAMPLERS`,
  :func:`sample`, and :func:`distilled_sample` (deterministic DDIM on the nested grid
  :func:`nested_grid`, the sampler of a step-distilled student); all are pure functions of
  ``model_fn(x_t, t) -> eps``.
* :mod:`.guidance` -- :func:`composite_guidance` builds ``model_fn`` from a
  batched ``branch_fn``: the paper's ``eps0 + g_a (eps1 - eps0) + g_s (eps2 - eps1)``
  (optionally with g_s only for ``t <= g_s_max_t``), or ``eps0 + g_a (eps1 - eps0)``
  without the style branch.
* :mod:`.parameterization` -- what a network outputs (``"eps"``, ``"x0"``,
  ``"v"``, ``"edm"``): :class:`Parameterization` converts to ε for the
  samplers; :func:`diffusion_loss`.

Nothing here knows about audio, style or skeletons.
"""

from .guidance import BranchFn, composite_guidance
from .parameterization import PREDICTIONS, Parameterization, as_eps_model, diffusion_loss
from .samplers import (SAMPLERS, Callback, ddim_sample, ddim_step, ddpm_sample, distilled_chain, distilled_sample,
                       dpm_solver_pp_sample, dpm_solver_pp_sde_sample, nested_grid, sample, timestep_grid)
from .schedule import EpsModel, NoiseSchedule, linear_schedule, schedule_of

__all__ = [
    "NoiseSchedule", "linear_schedule", "schedule_of", "EpsModel",
    "ddpm_sample", "ddim_sample", "dpm_solver_pp_sample", "dpm_solver_pp_sde_sample", "SAMPLERS", "sample",
    "timestep_grid", "Callback", "distilled_sample", "distilled_chain", "nested_grid", "ddim_step",
    "BranchFn", "composite_guidance",
    "PREDICTIONS", "Parameterization", "as_eps_model", "diffusion_loss",
]
