"""The sampling defaults: which reverse process, how many steps, DDIM's η, the temporal smoothing.

One place for the defaults of every command that samples (``generate``, ``robot``, ``evaluate``,
``tune-guidance``, the demo, the benchmarks), and the checks of a user's choice.
"""

from __future__ import annotations

import math
import numbers

from ..errors import UserError
from .sections import MAX_SMOOTH, DistillConfig, check_smooth


#: The reverse processes every command offers.
SAMPLERS = ("ddpm", "ddim", "dpm_solver_pp", "dpm_solver_pp_sde", "distilled")
#: The default reverse process of ``generate``, ``robot play``, ``tune-guidance``, ``evaluate`` and the
#: demo: SDE-DPM-Solver++(2M) with 15 steps, a stochastic few-step sampler that keeps the spread of the
#: paper's DDPM-500 (exact Gaussian oracle: s.d. 0.493 against DDPM-500's 0.495, where DDIM-15 with
#: η = 1, the previous default, gives 0.393 and so shrinks every gesture; tests/test_diffusion_gaussian.py).
#: Its quality against DDPM-500 on the validation people: ``cospeech bench --model ... --data ...``.
DEFAULT_SAMPLER = "dpm_solver_pp_sde"
#: Steps when none are given: ``None`` = ddpm's whole training schedule (500).
#: ``distilled`` (deterministic DDIM on the nested grid, for a step-distilled student) defaults to
#: ``DistillConfig.steps``; a distilled run's own step count is its default (``generation.load_generator``).
DEFAULT_STEPS = {"ddpm": None, "ddim": 15, "dpm_solver_pp": 10, "dpm_solver_pp_sde": 15,
                 "distilled": DistillConfig.steps}
#: σ (frames at 15 Hz) of the fixed Gaussian temporal smoothing of every sampled window, where a run is
#: loaded for generation (:func:`cospeech.generation.load_generator`) and nothing is known of the
#: person's own jitter (the prior; a raw embedding; a style file that does not carry it); with a
#: person's enrollment jitter the default is :data:`MATCH_SMOOTH`.  ``--smooth SIGMA`` fixes σ for
#: every window, 0 turns it off.  Chosen on the validation people of the three worlds that chose (g_a, g_s), with the
#: shipped models (docs/shipped/smoothing.json, ``scripts/choose_smoothing.py``): 0.6 is the only σ of the
#: grid that keeps every motion bar in every world (0.55: world 0's jitter 2.04 x real; 0.65 and up:
#: world 1's speed under 0.75 x).  (g_a, g_s) were chosen at 0.55; on those people SRA and FGD do not move with σ.
DEFAULT_SMOOTH = 0.6
#: ``smooth=MATCH_SMOOTH`` (the default where the person's enrollment jitter is known, ``--smooth match``):
#: each window smoothed with the smallest σ of :data:`MATCH_SMOOTH_GRID` whose jitter share is at most
#: :data:`JITTER_MATCH_FACTOR` x the jitter share of the person's enrollment motion
#: (:mod:`cospeech.generation.smoothing`).
MATCH_SMOOTH = "match"
#: the σ (frames) a matched window may get, ascending; 0 first: a window as smooth as its person stays as sampled
MATCH_SMOOTH_GRID = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 1.25, 1.5, 2.0, 2.5, 3.0)
#: c of the matched smoothing's cap, c x the enrollment motion's jitter share.  Chosen on the validation
#: people of the three tuning worlds (docs/shipped/smoothing.json, ``scripts/choose_smoothing.py``): the
#: largest smallest margin to the motion bars over every bar and world of the grid 1.5-2.5, above the best
#: fixed σ's; the window estimate (Hann-tapered, 34 frames) runs about 1.5x the sequence's, so c 2.25 lets a
#: window about 1.5x its person's jitter.
JITTER_MATCH_FACTOR = 2.25
#: DDIM's η when none is given (the other samplers take none: 0).
DEFAULT_ETA = {"ddpm": 0.0, "ddim": 1.0, "dpm_solver_pp": 0.0, "dpm_solver_pp_sde": 0.0, "distilled": 0.0}
#: ``sampler=MODEL_SAMPLER``: the run's own default (a distilled run: ``distilled`` at its steps; any
#: other: :data:`DEFAULT_SAMPLER`), resolved when the run is loaded.
MODEL_SAMPLER = "model"


def check_smoothing(value, what: str = "smooth") -> float | str:
    """``value`` as a smoothing choice: :data:`MATCH_SMOOTH` or a fixed σ in frames
    (:func:`~cospeech.config.sections.check_smooth`); anything else is a one-line UserError naming ``what``."""
    if isinstance(value, str) and value.strip().lower() == MATCH_SMOOTH:
        return MATCH_SMOOTH
    try:
        return check_smooth(value, what)
    except UserError:
        raise UserError(f"{what} must be {MATCH_SMOOTH!r} or a σ in frames between 0 and {MAX_SMOOTH:g}, "
                        f"got {value!r}") from None


def check_share(value, what: str) -> float:
    """``value`` as a jitter share, a real number in [0, 1]; anything else is a one-line UserError naming ``what``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not 0.0 <= float(value) <= 1.0:
        raise UserError(f"{what} must be a jitter share between 0 and 1, got {value!r}")
    return float(value)


def check_jitter_factor(value, what: str = "jitter_factor") -> float:
    """``value`` as c of the matched smoothing's cap, a number in (0, 100); else a one-line UserError."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not 0.0 < float(value) < 100.0:
        raise UserError(f"{what} must be a number between 0 and 100, got {value!r}")
    return float(value)


def sampling_choice(sampler: str, steps: int | None = None, eta: float | None = None,
                    what: str = "--eta", steps_what: str = "--steps") -> tuple[int | None, float]:
    """``(steps, eta)`` of ``sampler`` with the defaults filled in for the ones given as None.

    A :class:`UserError` for an unknown sampler, steps < 1 or a bad η (see
    :func:`ddim_eta_options`; ``what`` and ``steps_what`` name η and the steps in it); ddpm checks
    its steps against the schedule when it runs.
    """
    if sampler not in SAMPLERS:
        raise UserError(f"unknown sampler {sampler!r} ({', '.join(SAMPLERS)})")
    if steps is not None and int(steps) < 1:
        raise UserError(f"{steps_what} must be >= 1, got {steps}")
    steps = DEFAULT_STEPS[sampler] if steps is None else int(steps)
    eta = DEFAULT_ETA[sampler] if eta is None else float(eta)
    ddim_eta_options(eta, sampler, what)
    return steps, eta


def ddim_eta_options(eta: float, sampler: str, what: str = "--eta") -> dict | None:
    """Sampler options for DDIM's η: ``{"eta": η}``, or None for η = 0 (deterministic, every sampler).

    A :class:`UserError` (naming ``what``) unless η is a finite number >= 0, and > 0 only with ``ddim``.
    """
    eta = float(eta)
    if not (math.isfinite(eta) and eta >= 0) or (eta and sampler != "ddim"):
        raise UserError(f"{what} must be a number >= 0 and goes with the ddim sampler; got {eta:g} with {sampler}")
    return {"eta": eta} if eta else None
