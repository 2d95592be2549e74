"""Recipe: progressive step distillation of a guidance-distilled student (issue #20, stage 2).

**Stage 2, progressive** (Salimans & Ho, ICLR 2022), from N0 =
``distill.start_steps`` steps down to ``distill.steps``.  In a round with
``n`` student steps on the nested grid (:func:`~cospeech.diffusion.nested_grid`:
level k of n is timestep ``round(k T / n) − 1``, level 0 = clean data), the
teacher is the previous student, frozen, taking two deterministic DDIM steps
(levels 2k → 2k−1 → 2k−2 of the 2n grid) and the new student, initialised
from it, learns to take them in one.  With α = √ᾱ, σ = √(1−ᾱ), t = level 2k,
t'' = level 2k−2, the x̂0 that makes one DDIM step from x_t land exactly on
the teacher's x_t'' is::

    x̃ = (x_t'' − (σ_t''/σ_t) x_t) / (α_t'' − (σ_t''/σ_t) α_t)     (x̃ = x_t'' when t'' is clean)

and L = ‖w ⊙ (x̂0_ψ(x_t) − x̃)‖², the student's output converted to x̂0 (for a
"heads" student its composite main + (g_a − 1)Δa + (g_s − 1)Δs: the linear
structure in the scales stays).  The scales and styles are drawn as in stage 1
and given to teacher and student alike.  Seeds, audio and the window geometry are the training windows', so
the seed-frame conditioning and window-after-window streaming are unchanged.
"""

from __future__ import annotations

import copy

import torch
from torch import nn

from ... import checkpoint as ckpt
from ...config import Config, DistillConfig
from ...diffusion import NoiseSchedule, nested_grid, schedule_of
from ...errors import UserError
from ...models.denoiser import parameterization_of
from ...models.student import GuidedStudent
from ..loop import LossFn, Recipe
from .distill import (MATCH_KEYS, _draw_xt, _head_lr, _weight, _weighted_mse, distilled_extra, draw_conditions,
                      frozen, reference_styles, teacher_dataset)
from .refine import ReferenceWindowDataset

PROGRESSIVE = "distill_progressive"

__all__ = ["PROGRESSIVE", "progressive_target", "progressive_loss", "progressive_recipe"]


def _levels(schedule: NoiseSchedule, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(timestep of level j, ᾱ of level j)`` for j = 0..n of the n-step nested grid, float64/long
    tensors of length n+1 (level 0: clean, ᾱ = 1, its timestep entry −1 unused)."""
    grid = nested_grid(schedule.steps, n)[::-1]  # ascending: level 1..n
    ts = torch.tensor([-1] + grid, dtype=torch.long)
    ab = torch.cat([torch.ones(1, dtype=torch.float64), schedule.alpha_bar[torch.tensor(grid)]])
    return ts, ab


def progressive_target(x_t: torch.Tensor, x_tpp: torch.Tensor, ab_t: torch.Tensor, ab_tpp: torch.Tensor) -> torch.Tensor:
    """x̃ with one DDIM step from ``x_t`` (ᾱ_t) landing on ``x_tpp`` (ᾱ_t''), per example (module doc).

    ``ab_t``, ``ab_tpp``: ``(B,)`` float64; ᾱ_t'' = 1 (clean) gives x̃ = x_t''."""
    shape = (-1,) + (1,) * (x_t.dim() - 1)
    a_t, s_t = ab_t.sqrt(), (1 - ab_t).sqrt()
    a_pp, s_pp = ab_tpp.sqrt(), (1 - ab_tpp).clamp_min(0).sqrt()
    r = s_pp / s_t
    num_c, den = r.reshape(shape).to(x_t), (a_pp - r * a_t).reshape(shape).to(x_t)
    return (x_tpp - num_c * x_t) / den


def _ddim_to(x: torch.Tensor, x0: torch.Tensor, ab_from: torch.Tensor, ab_to: torch.Tensor) -> torch.Tensor:
    """Per-example deterministic DDIM step (:func:`~cospeech.diffusion.ddim_step`), ᾱ as ``(B,)`` float64."""
    shape = (-1,) + (1,) * (x.dim() - 1)
    a_f, a_t = ab_from.sqrt().reshape(shape).to(x), ab_to.sqrt().reshape(shape).to(x)
    r = ((1 - ab_to) / (1 - ab_from)).sqrt().reshape(shape).to(x)
    return a_t * x0 + r * (x - a_f * x0)


def progressive_loss(teacher: GuidedStudent, schedule: NoiseSchedule, n: int, dc: DistillConfig, *, g_a: float,
                     g_s: float, param, weight: torch.Tensor | None = None) -> LossFn:
    """``loss_fn(distilled_model, batch, generator)`` of a progressive round to ``n`` steps (module doc):
    ``teacher`` = the frozen 2n-step student.  Draws, in order: the level k ~ U{1..n}, ε, then
    :func:`draw_conditions`.  Scalars: ``null_style_frac``."""
    ts, ab = _levels(schedule, 2 * n)

    def x0_of(net: GuidedStudent, x: torch.Tensor, t: torch.Tensor, cond, audio, seed) -> torch.Tensor:
        out = net(param.net_input(schedule, x, t), t, audio=audio, seed=seed, cond=cond)
        return param.to_x0(schedule, out, x, t)

    def loss_fn(model: nn.Module, batch: dict, generator: torch.Generator):
        x0, seed, audio = batch["motion"], batch["seed"], batch["audio"]
        b, dev = x0.shape[0], x0.device
        s = reference_styles(model.encoder, batch)
        k = torch.randint(1, n + 1, (b,), generator=generator, device=generator.device).cpu()
        j = 2 * k  # levels of the 2n grid: t = 2k, t' = 2k − 1, t'' = 2k − 2
        t, t1 = ts[j].to(dev), ts[j - 1].to(dev)
        x_t = _draw_xt(schedule, x0, t, generator)
        ga, gs, null = draw_conditions(b, generator, dc, g_a, g_s, dev)
        with torch.no_grad():
            tmod = teacher.condition(s, ga, gs, b, null=null)
            x1 = _ddim_to(x_t, x0_of(teacher, x_t, t, tmod, audio, seed), ab[j], ab[j - 1])
            t1c = t1.clamp_min(0)  # level 1 -> 0 never happens here (j - 1 >= 1)
            x2 = _ddim_to(x1, x0_of(teacher, x1, t1c, tmod, audio, seed), ab[j - 1], ab[j - 2])
            target = progressive_target(x_t, x2, ab[j], ab[j - 2])
        student: GuidedStudent = model.denoiser
        mod = student.condition(s, ga, gs, b, null=null)
        loss = _weighted_mse(x0_of(student, x_t, t, mod, audio, seed), target, weight)
        return loss, {"null_style_frac": null.float().mean()}

    loss_fn.teacher = teacher  # type: ignore[attr-defined]
    return loss_fn


def progressive_recipe(cfg: Config, corpus, *, teacher, parent, n: int,
                       dataset: ReferenceWindowDataset | None = None) -> Recipe:
    """A progressive round to ``n`` steps: ``parent`` (the previous stage's ``distilled`` run, for 2n
    steps) frozen as the teacher, the student initialised from it (kind ``"distilled"``, ``steps = n``).
    ``teacher``: the original personalized run (recorded, and the source of the data)."""
    tinfo = ckpt.read_info(teacher)
    prev, pinfo = ckpt.load(parent, kinds=("distilled",))
    if int(pinfo.extra["steps"]) != 2 * n:
        raise UserError(f"{pinfo.path} is a student for {pinfo.extra['steps']} steps; a round to {n} needs {2 * n}")
    if pinfo.extra["teacher_fingerprint"] != tinfo.fingerprint:
        raise UserError(f"{pinfo.path} was distilled from another teacher than {tinfo.path}")
    if dataset is None:
        dataset = teacher_dataset(cfg, corpus, tinfo)
    model = copy.deepcopy(prev)  # the student starts as its teacher; the loaded one stays frozen
    model.encoder.requires_grad_(False)
    model.denoiser.requires_grad_(True)
    d = tinfo.config.diffusion
    loss_fn = progressive_loss(frozen(prev.denoiser), schedule_of(cfg), n, cfg.distill, g_a=d.g_a, g_s=d.g_s,
                               param=parameterization_of(cfg), weight=_weight(cfg))
    trainable = [k for k, _ in model.named_parameters() if k.startswith("denoiser.")]
    extra = distilled_extra(tinfo, steps=n, stage=f"round_{n}", parent=pinfo.fingerprint, dataset=dataset,
                            design=model.denoiser.design)
    return Recipe(name=PROGRESSIVE, kind="distilled", model=model, loss_fn=loss_fn, dataset=dataset,
                  trainable=trainable, extra=extra, lr_scale=_head_lr(cfg, model.denoiser),
                  ignores=(MATCH_KEYS,))
