"""Recipes: guidance distillation, then progressive step distillation, of a personalized run (issue #20).

**Stage 1, guidance** (Meng et al., CVPR 2023).  Student f_ψ
(:class:`~cospeech.models.student.GuidedStudent`, initialised from the
teacher: at step 0 it *is* the teacher's style branch ε2) and the frozen
teacher, on the refinement's data (:class:`~.refine.ReferenceWindowDataset`:
target windows x0 ``(B, 34, 126)``, seeds, audio, and a same-speaker
reference segment whose frozen-E_φ embedding is s).  Per example::

    t ~ U{0..T−1},  ε ~ N(0, I),  x_t = √ᾱ_t x0 + √(1−ᾱ_t) ε
    (g_a, g_s) ~ U[g_a_range] × U[g_s_range]   (default_share of them: the run's own g_a, g_s)
    s -> s∅ with probability null_style_prob   (then the target is ε0 + g_a(ε1 − ε0))
    ε0, ε1, ε2 of the frozen teacher (3 branches, no gradient; ε2 = ε1 for a null-style example)
    target = ε0 + g_a(ε1 − ε0) + g_s(ε2 − ε1) = ε2 + (g_a − 1)(ε1 − ε0) + (g_s − 1)(ε2 − ε1)

A ``"heads"`` student (the default, :mod:`cospeech.models.student`) has the three
terms as outputs of one trunk forward, (main, Δa, Δs), each ``(B, 34, 126)``, and
each is supervised against its own teacher term::

    L = ‖w ⊙ (main − ε2)‖² + λ_a ‖w ⊙ (Δa − (ε1 − ε0))‖² + λ_s ‖m ⊙ w ⊙ (Δs − (ε2 − ε1))‖²
        + λ_c ‖w ⊙ (f_ψ(g_a, g_s) − target)‖²,    f_ψ = main + (g_a − 1)Δa + (g_s − 1)Δs

with λ_a = ``delta_weight`` (g_a* − 1)², λ_s = ``delta_weight`` (g_s* − 1)² at the run's
own scales (g_a*, g_s*) = (3.5, 5) for the shipped model: 6.25 and 16, i.e. each
difference's error as it enters the composite at the operating point, so the small style
term is not drowned by the large ε2; m = 0 on null-style examples (whose Δs is never used).
With ``delta_norm = "example"`` (the default) the two Δ terms are balanced over timesteps:
each example's squared error is divided by its own target's mean square (plus 1 % of the
batch's) and the batch mean rescaled by the batch's mean square (:func:`_balanced_mse`), because
ε1 − ε0 is about 100x larger (in mean square) at t = 499 than at t = 30 and a plain MSE left
Δa worse than zero below t ≈ 350 (the first try, docs/shipped/distill/heads/README.md);
``"none"``: the plain MSEs above.
λ_c = ``composite_weight`` (0 by default) adds the composite at the drawn scales.  Means
are over every element of the batch.  An ``"embedding"`` student (the first run's) has
only the composite: L = ‖w ⊙ (f_ψ(x_t, t, a, s, g_a, g_s) − target)‖².

All in the network's own parameterization (x̂0 for the shipped models; the
guidance weights sum to one so the combination is the same in x̂0 or ε), with
``w`` the refinement's arm weighting (``refine.arm_weight``).  Uniform scales:
the bar is set at one operating point, but users turn g_a and g_s, so the
student must be right over the whole box; the ``default_share`` draws at the
run's own (g_a, g_s) give that point extra weight.  Uniform rather than
log-uniform because g_s = 0 (no style) is a valid scale and the box is
narrow (about one decade).  (The "heads" student's component terms do not depend on the
drawn scales: only its optional composite term and the progressive rounds do.)

**Stage 2, progressive**: :mod:`.distill_progressive`.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ... import checkpoint as ckpt
from ...config import Config, DistillConfig
from ...data.windows import WindowDataset
from ...diffusion import NoiseSchedule, schedule_of
from ...errors import UserError
from ...models import PersonalizedDenoiser, PersonalizedModel
from ...models.student import HEAD_DESIGNS, DistilledModel, GuidedStudent
from ...skeleton import MEAN_DIR_VEC
from ..loop import LossFn, Recipe
from ..state import seed_everything
from .prior import prior_dataset
from .refine import SPLITS, ReferenceWindowDataset, arm_feature_weight

GUIDANCE = "distill_guidance"
#: the distributional stage's settings, which the guidance stage and the rounds never read (so a finished
#: distillation can be resumed with a match stage added)
MATCH_KEYS = "distill.match_"

__all__ = ["GUIDANCE", "distill_dataset", "draw_conditions", "reference_styles", "teacher_branch_fn", "teacher_branches",
           "teacher_composite", "guided_jump", "guidance_loss", "guidance_recipe", "distilled_extra", "frozen"]


def frozen(module: nn.Module) -> nn.Module:
    """``module`` with no gradients and in eval mode (in place); returns it."""
    module.requires_grad_(False)
    return module.eval()


def distill_dataset(corpus, *, split=SPLITS, exclude: list[str] | tuple[str, ...] = (),
                    ref_windows: int = 12) -> ReferenceWindowDataset:
    """The refinement's windows of ``split`` with same-speaker reference segments, minus ``exclude``
    (the teacher's held-out identities, ``extra["val_speakers"]``)."""
    base = prior_dataset(corpus, split=tuple(split))
    if exclude:
        keep = [sp for sp in base.speakers if sp not in set(exclude)]
        base = WindowDataset(base.corpus, split=tuple(split), speakers=keep, with_audio=True)
    ds = ReferenceWindowDataset(base, ref_windows=ref_windows)
    if len(ds) == 0:
        raise UserError(f"{base.corpus.path}: no window with a same-speaker reference to distil on")
    return ds


def draw_conditions(b: int, generator: torch.Generator, dc: DistillConfig, g_a: float, g_s: float,
                    device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per example ``(g_a (B,), g_s (B,), null_style (B,) bool)`` (module doc), from ``generator``
    in this order: uniform g_a, uniform g_s, the default-share draw, the null-style draw."""
    gd = generator.device
    u_a = torch.rand(b, generator=generator, device=gd, dtype=torch.float64)
    u_s = torch.rand(b, generator=generator, device=gd, dtype=torch.float64)
    at_default = torch.rand(b, generator=generator, device=gd) < dc.default_share
    null = torch.rand(b, generator=generator, device=gd) < dc.null_style_prob
    ga = dc.g_a_range[0] + (dc.g_a_range[1] - dc.g_a_range[0]) * u_a
    gs = dc.g_s_range[0] + (dc.g_s_range[1] - dc.g_s_range[0]) * u_s
    ga = torch.where(at_default, torch.full_like(ga, g_a), ga)
    gs = torch.where(at_default, torch.full_like(gs, g_s), gs)
    return ga.float().to(device), gs.float().to(device), null.to(device)


def reference_styles(encoder: nn.Module, batch: dict) -> torch.Tensor:
    """s = mean over each reference segment of the frozen E_φ's μ, ``(B, 256)`` (no gradient); target
    windows of one clip with references from another clip share the first one's (as ``share_refs``)."""
    ref = batch["ref"]
    b, r = ref.shape[:2]
    first: dict[str, int] = {}
    rep = [first.setdefault(c, i) if rc != c else i for i, (c, rc) in enumerate(zip(batch["clip"], batch["ref_clip"]))]
    uniq = sorted(set(rep))
    pos = {k: j for j, k in enumerate(uniq)}
    with torch.no_grad():
        sub = ref[torch.tensor(uniq, device=ref.device)]
        mu = encoder.encode(sub.reshape(len(uniq) * r, *ref.shape[2:])).mu.reshape(len(uniq), r, -1).mean(dim=1)
    return mu[torch.tensor([pos[k] for k in rep], device=ref.device)]


def _draw_xt(schedule: NoiseSchedule, x0: torch.Tensor, t: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    noise = torch.randn(x0.shape, generator=generator, device=generator.device, dtype=x0.dtype).to(x0.device)
    return schedule.q_sample(x0, t, noise)


def _weighted_mse(out: torch.Tensor, target: torch.Tensor, weight: torch.Tensor | None) -> torch.Tensor:
    err = (out - target).pow(2)
    return (err * weight.to(err) if weight is not None else err).mean()


def _balanced_mse(out: torch.Tensor, target: torch.Tensor, weight: torch.Tensor | None,
                  rows: torch.Tensor | None = None) -> torch.Tensor:
    """The per-example RELATIVE error ``e_i = mean(w (out_i − target_i)²) / (m_i + 0.01 m̄)``,
    ``m_i = mean(w target_i²)``, averaged over the batch (or over ``rows: (B,)`` bool) and multiplied
    by the batch's m̄ = mean_i m_i (no gradient), so it has the size of an MSE but every example
    (every timestep) counts alike: the guidance differences are ~100x larger at t = 499 than at
    t = 30, and a plain MSE fits only the noisy end (stage 1 of the first heads try)."""
    wt = weight.to(out) if weight is not None else 1.0
    dims = tuple(range(1, out.dim()))
    num = ((out - target).pow(2) * wt).mean(dim=dims)
    den = (target.pow(2) * wt).mean(dim=dims).detach()
    if rows is not None:
        num, den = num[rows], den[rows]
        if num.numel() == 0:
            return out.sum() * 0.0
    m = den.mean()
    return (num / (den + 0.01 * m + 1e-12)).mean() * m


def teacher_branch_fn(teacher: PersonalizedDenoiser, *, audio: torch.Tensor, seed: torch.Tensor, style: torch.Tensor,
                      null: torch.Tensor):
    """The frozen teacher's batched ``branch_fn(x (3B, 34, 126), t (3B,)) -> [ε0; ε1; ε2]`` for a batch
    (:meth:`PersonalizedDenoiser.branch_fn`, the one builder of them, with the style modulation and the
    audio features computed once).  ``style: (B, 256)``; ``null: (B,)`` bool: those examples' ε2 takes
    the null style s∅ too (so ε2 = ε1).  Call it under ``torch.no_grad()``."""
    b = audio.shape[0]
    dev = teacher.adapter.null_style.device
    drop = torch.cat([torch.ones(2 * b, dtype=torch.bool, device=dev), null.to(dev)])
    mod = teacher.style_modulation(torch.cat([style] * 3), 3 * b, drop_style=drop)
    return PersonalizedDenoiser.branch_fn(teacher.prior, audio_feat=teacher.encode_audio(audio), seed=seed,
                                          style_mod=mod)


def teacher_branches(teacher: PersonalizedDenoiser, x_t: torch.Tensor, t: torch.Tensor, *, audio: torch.Tensor,
                     seed: torch.Tensor, style: torch.Tensor, null: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """The frozen teacher's ``(ε0, ε1, ε2)``, each ``(B, 34, 126)``, its raw outputs (no gradient): one
    batched call of :func:`teacher_branch_fn` (its arguments)."""
    with torch.no_grad():
        fn = teacher_branch_fn(teacher, audio=audio, seed=seed, style=style, null=null)
        t3 = torch.as_tensor(t, device=x_t.device)
        return tuple(fn(torch.cat([x_t] * 3), t3.repeat(3) if t3.ndim == 1 else t3).chunk(3))


def teacher_composite(teacher: PersonalizedDenoiser, x_t: torch.Tensor, t: torch.Tensor, *, audio: torch.Tensor,
                      seed: torch.Tensor, style: torch.Tensor, null: torch.Tensor, g_a: torch.Tensor,
                      g_s: torch.Tensor) -> torch.Tensor:
    """The frozen teacher's ε0 + g_a(ε1 − ε0) + g_s(ε2 − ε1) for a batch (its raw output, no gradient);
    arguments as :func:`teacher_branches`, ``g_a``, ``g_s``: ``(B,)``."""
    e0, e1, e2 = teacher_branches(teacher, x_t, t, audio=audio, seed=seed, style=style, null=null)
    c = lambda g: g.reshape(-1, 1, 1).to(e0)  # noqa: E731
    return e0 + c(g_a) * (e1 - e0) + c(g_s) * (e2 - e1)


def guided_jump(teacher: PersonalizedDenoiser, schedule: NoiseSchedule, x0: torch.Tensor, t: torch.Tensor,
                jump: int, *, noise: torch.Tensor, audio: torch.Tensor, seed: torch.Tensor, style: torch.Tensor,
                null: torch.Tensor, g_a: torch.Tensor, g_s: torch.Tensor) -> torch.Tensor:
    """``x_t (B, 34, 126)`` on the teacher's own guided trajectory (no gradient): ``x0`` noised with
    ``noise`` to t' = min(t + ``jump``, T − 1), then one deterministic DDIM step of the teacher's composite
    at each example's (g_a, g_s) from t' down to t: x_t = √ᾱ_t x̂0 + √(1 − ᾱ_t) ε̂.  Noised data
    x_t ~ q(x_t | x0) is not where a guided sampler goes (guidance sharpens x̂0), and the student is
    evaluated along the guided path; ``jump`` 0 (or t = T − 1) returns q's sample itself."""
    t_hi = (t + int(jump)).clamp(max=schedule.steps - 1)
    x_hi = schedule.q_sample(x0, t_hi, noise)
    param = teacher.prior.parameterization
    with torch.no_grad():
        out = teacher_composite(teacher, x_hi, t_hi, audio=audio, seed=seed, style=style, null=null, g_a=g_a,
                                g_s=g_s)
        x0_hat, eps = param.to_x0(schedule, out, x_hi, t_hi), param.to_eps(schedule, out, x_hi, t_hi)
        return torch.where((t_hi == t).reshape(-1, 1, 1), x_hi, schedule.q_sample(x0_hat, t, eps))


def guidance_loss(teacher: PersonalizedDenoiser, schedule: NoiseSchedule, dc: DistillConfig, *, g_a: float,
                  g_s: float, weight: torch.Tensor | None = None) -> LossFn:
    """``loss_fn(distilled_model, batch, generator)`` of stage 1 (module doc).  Draws from the generator,
    in order: t, ε, then :func:`draw_conditions`.  Scalars: ``null_style_frac``, ``g_s_mean``; a "heads"
    student also ``loss_main``, ``loss_da``, ``loss_ds``, ``loss_composite`` (unweighted MSEs) and
    ``rel_da``, ``rel_ds`` (the Δ MSEs over the targets' mean squares)."""
    w_a, w_s = dc.delta_weight * (g_a - 1) ** 2, dc.delta_weight * (g_s - 1) ** 2

    def loss_fn(model: nn.Module, batch: dict, generator: torch.Generator):
        x0, seed, audio = batch["motion"], batch["seed"], batch["audio"]
        b = x0.shape[0]
        s = reference_styles(model.encoder, batch)
        t = schedule.sample_timesteps(b, generator, device=x0.device)
        x_t = _draw_xt(schedule, x0, t, generator)
        ga, gs, null = draw_conditions(b, generator, dc, g_a, g_s, x0.device)
        if dc.trajectory_share > 0:  # drawn after everything else: share 0 keeps the draws of a run without it
            on = (torch.rand(b, generator=generator, device=generator.device) < dc.trajectory_share).to(x0.device)
            noise = torch.randn(x0.shape, generator=generator, device=generator.device, dtype=x0.dtype).to(x0.device)
            jumped = guided_jump(teacher, schedule, x0, t, dc.trajectory_jump, noise=noise, audio=audio, seed=seed,
                                 style=s, null=null, g_a=ga, g_s=gs)
            x_t = torch.where(on.reshape(-1, 1, 1), jumped, x_t)
        e0, e1, e2 = teacher_branches(teacher, x_t, t, audio=audio, seed=seed, style=s, null=null)
        c = lambda g: g.reshape(-1, 1, 1).to(e0)  # noqa: E731
        target = e0 + c(ga) * (e1 - e0) + c(gs) * (e2 - e1)
        student: GuidedStudent = model.denoiser
        cond = student.condition(s, ga, gs, b, null=null)
        scal = {"null_style_frac": null.float().mean(), "g_s_mean": gs.mean()}
        if student.design == "embedding":
            out = student(x_t, t, audio=audio, seed=seed, cond=cond)
            return _weighted_mse(out, target, weight), scal
        main, d_a, d_s = student.components(x_t, t, cond=cond, audio=audio, seed=seed)
        styled = (~null).to(e0).reshape(-1, 1, 1)  # Δs is not used (nor supervised) with the null style
        da_t, ds_t = e1 - e0, e2 - e1
        l_main = _weighted_mse(main, e2, weight)
        l_da = _weighted_mse(d_a, da_t, weight)
        l_ds = _weighted_mse(styled * d_s, styled * ds_t, weight)
        out = main + cond.coef_a * d_a + cond.coef_s * d_s
        l_comp = _weighted_mse(out, target, weight)
        if dc.delta_norm == "example":
            fit_da, fit_ds = _balanced_mse(d_a, da_t, weight), _balanced_mse(d_s, ds_t, weight, rows=~null)
        else:
            fit_da, fit_ds = l_da, l_ds
        loss = l_main + w_a * fit_da + w_s * fit_ds + (dc.composite_weight * l_comp if dc.composite_weight else 0.0)
        with torch.no_grad():
            rel_da = l_da / _weighted_mse(da_t, torch.zeros_like(da_t), weight).clamp_min(1e-12)
            rel_ds = l_ds / _weighted_mse(styled * ds_t, torch.zeros_like(ds_t), weight).clamp_min(1e-12)
        scal.update(loss_main=l_main.detach(), loss_da=l_da.detach(), loss_ds=l_ds.detach(),
                    loss_composite=l_comp.detach(), rel_da=rel_da, rel_ds=rel_ds)
        return loss, scal

    loss_fn.teacher = teacher  # type: ignore[attr-defined]  # (tests: frozen, bit-identical)
    return loss_fn


def distilled_extra(tinfo, *, steps: int, stage: str, parent: str | None, dataset: ReferenceWindowDataset,
                    design: str) -> dict:
    """The ``extra`` of a ``"distilled"`` checkpoint: the teacher's path and fingerprint, its g_a/g_s,
    the sampler steps this student is for, the stage and its parent's fingerprint, and the student
    ``design`` (``"student"``: what :func:`cospeech.checkpoint.load` rebuilds)."""
    d = tinfo.config.diffusion
    return {"teacher": str(tinfo.path), "teacher_fingerprint": tinfo.fingerprint, "g_a": d.g_a, "g_s": d.g_s,
            "steps": int(steps), "stage": stage, "parent_fingerprint": parent, "student": design,
            "corpus": str(dataset.base.corpus.path), "windows": len(dataset)}


def _teacher(teacher) -> tuple[PersonalizedModel, object]:
    model, info = ckpt.load(teacher, kinds=("personalized",))
    if isinstance(model, DistilledModel):  # pragma: no cover - kinds excludes it
        raise UserError(f"{info.path}: the teacher must be a personalized (not distilled) run")
    if not np.array_equal(info.mean_dir_vec, MEAN_DIR_VEC):
        raise UserError(f"{info.path}: the teacher was trained with another normaliser (mean_dir_vec)")
    if info.config.diffusion.guidance_lowpass:  # the stages distil the plain composite guidance
        raise UserError(f"{info.path}: the teacher's diffusion.guidance_lowpass "
                        f"({info.config.diffusion.guidance_lowpass:g}) is not distilled; distil a teacher with 0")
    return frozen(model), info


def _head_lr(cfg: Config, student: GuidedStudent) -> dict:
    """``Recipe.lr_scale`` of a stage: the Δ heads of a "heads" student at ``distill.head_lr_scale`` x lr."""
    f = cfg.distill.head_lr_scale
    return {"denoiser.heads.": f} if student.design in HEAD_DESIGNS and f != 1.0 else {}


def _weight(cfg: Config) -> torch.Tensor | None:
    return None if cfg.refine.arm_weight == 1.0 else arm_feature_weight(cfg.refine.arm_weight)


def teacher_dataset(cfg: Config, corpus, tinfo) -> ReferenceWindowDataset:
    """The teacher's refinement windows (its splits, without its validation people) of ``corpus``, or of
    the corpus the teacher records (``corpus`` None)."""
    corpus = corpus if corpus is not None else tinfo.extra.get("corpus")
    if corpus is None:
        raise UserError(f"{tinfo.path} records no corpus: pass one")
    return distill_dataset(corpus, split=tuple(tinfo.extra.get("split", SPLITS)),
                           exclude=tinfo.extra.get("val_speakers") or (), ref_windows=cfg.refine.ref_windows)


def guidance_recipe(cfg: Config, corpus, *, teacher, dataset: ReferenceWindowDataset | None = None) -> Recipe:
    """Stage 1 (kind ``"distilled"``, ``extra["steps"] = distill.start_steps``): the student
    (``distill.student``) from the teacher's weights, trainable prior + adapter + guidance heads (or
    embedding); E_φ and the teacher frozen.
    ``cfg``: the teacher's config with the run's ``distill`` section; ``corpus`` None: the teacher's
    (``extra["corpus"]``)."""
    tmodel, tinfo = _teacher(teacher)
    if dataset is None:
        dataset = teacher_dataset(cfg, corpus, tinfo)
    seed_everything(cfg.train.seed)  # the guidance parts' first layers: initialised from the seed only
    student = GuidedStudent.from_teacher(tmodel.denoiser, design=cfg.distill.student)
    model = DistilledModel(denoiser=student, encoder=frozen(tmodel.encoder))
    d = tinfo.config.diffusion
    loss_fn = guidance_loss(tmodel.denoiser, schedule_of(cfg), cfg.distill, g_a=d.g_a, g_s=d.g_s, weight=_weight(cfg))
    trainable = [k for k, _ in model.named_parameters() if k.startswith("denoiser.")]
    extra = distilled_extra(tinfo, steps=cfg.distill.start_steps, stage="guidance", parent=tinfo.fingerprint,
                            dataset=dataset, design=student.design)
    return Recipe(name=GUIDANCE, kind="distilled", model=model, loss_fn=loss_fn, dataset=dataset,
                  trainable=trainable, extra=extra, lr_scale=_head_lr(cfg, student),
                  ignores=(MATCH_KEYS,))
