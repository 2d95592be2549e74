"""Training throughput of every recipe's loss on random batches (windows per second).

For each recipe of :mod:`cospeech.training.recipes` the benchmark builds
the recipe's model exactly as the recipe does (from the ``tiny`` preset,
random weights), its ``loss_fn(model, batch, generator)``, and one random
batch of the shapes its dataset yields; one *step* is what the training
loop does per batch: forward, backward, gradient-norm clipping at
``train.grad_clip`` and an Adam step over the recipe's trainable
parameters.  ``windows_per_s = batch / median step time``, after one
untimed step.  No files are needed (no corpus, no checkpoints): the
refinement's frozen prior and the LoRA's base network are random, which
changes no shape and so no time.

Batch shapes (B = ``batch``; model-space windows of 34 frames at 15 Hz)::

    prior, lora     motion (B, 34, 126), seed (B, 4, 126), audio (B, 36267) @ 16 kHz
    refine          + ref (B, 12, 34, 126): E_φ runs on 12·B reference windows
    encoder, judge  motion (B, 34, 126), speaker (B,) int64
    judge_robot     motion (B, 34, 8) NAO arm angles (rad), speaker (B,)
    fgd             motion (B, 34, 126)

``lora`` trains on one person's 12 enrollment windows, so its batch is at
most 12 whatever ``batch`` is.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import nn

from ..config import Config, preset
from ..skeleton import DIM
from ..timebase import AUDIO_WINDOW, SEED_FRAMES, WINDOW, window_starts
from .settings import RECIPES
from .timing import measure


def _held_in_speakers() -> int:
    """Identities the tiny world's encoder warm-up and judges classify (video + prior speakers)."""
    from ..data.world.build import WORLD_PRESETS

    w = WORLD_PRESETS["tiny"]
    return int(w.encoder_video + w.prior_speakers)


@dataclass
class _Case:
    """A recipe's model, loss, trainable parameter names (None = all) and batch."""

    model: nn.Module
    loss_fn: Callable
    batch: dict
    trainable: set[str] | None = None


def _diffusion_batch(b: int, g: torch.Generator) -> dict:
    motion = 0.3 * torch.randn(b, WINDOW, DIM, generator=g)
    return {"motion": motion, "seed": motion[:, :SEED_FRAMES].clone(),
            "audio": 0.1 * torch.randn(b, AUDIO_WINDOW, generator=g)}


def _id_batch(b: int, dim: int, n: int, g: torch.Generator) -> dict:
    return {"motion": 0.3 * torch.randn(b, WINDOW, dim, generator=g),
            "speaker": torch.randint(0, n, (b,), generator=g)}


def lora_batch_limit(cfg: Config) -> int:
    """Windows in one person's LoRA training data (``cfg.lora.frames`` = 144 frames: 12)."""
    return max(1, len(window_starts(cfg.lora.frames)))


def build_case(recipe: str, cfg: Config, *, batch: int) -> _Case:
    """Model, loss and a random batch of ``batch`` windows for ``recipe`` (one of :data:`RECIPES`)."""
    from ..models.denoiser import build_denoiser, parameterization_of
    from ..training.recipes.encoder import encoder_loss
    from ..training.recipes.prior import prior_loss_from_config

    g = torch.Generator().manual_seed(0)
    torch.manual_seed(cfg.train.seed)
    n_spk = _held_in_speakers()
    if recipe == "prior":
        return _Case(build_denoiser(cfg), prior_loss_from_config(cfg), _diffusion_batch(batch, g))
    if recipe == "encoder":
        from ..models.style_encoder import SpeakerClassifier, build_style_encoder
        model = SpeakerClassifier(build_style_encoder(cfg.style), n_spk)
        return _Case(model, encoder_loss(kl_weight=cfg.warmup.kl_weight), _id_batch(batch, DIM, n_spk, g))
    if recipe == "refine":
        from ..diffusion import schedule_of
        from ..models import build_personalized
        from ..training.recipes.refine import refine_loss
        model = build_personalized(cfg)  # prior frozen, as refine_recipe
        loss = refine_loss(schedule_of(cfg), null_context_prob=cfg.diffusion.null_context_prob,
                           null_style_prob=cfg.adapter.null_style_prob, kl_weight=cfg.refine.kl_weight,
                           param=parameterization_of(cfg), velocity_weight=cfg.diffusion.velocity_weight)
        data = _diffusion_batch(batch, g)
        data["ref"] = 0.3 * torch.randn(batch, cfg.refine.ref_windows, WINDOW, DIM, generator=g)
        names = {k for k, _ in model.named_parameters() if k.startswith(("denoiser.adapter.", "encoder."))}
        return _Case(model, loss, data, names)
    if recipe == "lora":
        from ..models.lora import DEFAULT_TARGETS, apply_lora
        lc = cfg.lora
        model = apply_lora(build_denoiser(cfg), lc.rank, alpha=lc.alpha if lc.alpha > 0 else None,
                           dropout=lc.dropout, targets=DEFAULT_TARGETS)
        names = {k for k, _ in model.named_parameters() if k.endswith((".lora_a", ".lora_b"))}
        return _Case(model, prior_loss_from_config(cfg), _diffusion_batch(min(batch, lora_batch_limit(cfg)), g),
                     names)
    if recipe == "fgd":
        from ..models.motion_ae import build_motion_ae
        from ..training.recipes.fgd import fgd_loss
        return _Case(build_motion_ae(None), fgd_loss(), {"motion": 0.3 * torch.randn(batch, WINDOW, DIM, generator=g)})
    if recipe in ("judge", "judge_robot"):
        from ..training.recipes.judge import IN_DIM, build_judge
        space = "human" if recipe == "judge" else "robot"
        model = build_judge(cfg, space=space, n_speakers=n_spk)
        return _Case(model, encoder_loss(kl_weight=0.0), _id_batch(batch, IN_DIM[space], n_spk, g))
    raise ValueError(f"unknown recipe {recipe!r} (choose from {', '.join(RECIPES)})")


def _step_fn(case: _Case, cfg: Config) -> Callable[[int], None]:
    model = case.model.train()
    params = []
    for name, p in model.named_parameters():
        if case.trainable is not None:
            p.requires_grad_(name in case.trainable)
        if p.requires_grad:
            params.append(p)
    tc = cfg.train
    opt = torch.optim.Adam(params, lr=tc.lr, betas=tuple(tc.betas))
    gen = torch.Generator().manual_seed(tc.seed)

    def step(i: int) -> None:
        opt.zero_grad(set_to_none=True)
        loss, _ = case.loss_fn(model, case.batch, gen)
        loss.backward()
        if tc.grad_clip > 0:
            nn.utils.clip_grad_norm_(params, tc.grad_clip)
        opt.step()
        if not torch.isfinite(loss.detach()):
            raise RuntimeError(f"non-finite loss {float(loss)} in the benchmark step")

    return step


def training_throughput(*, batch: int | None, steps: int, say: Callable[[str], None],
                        recipes: tuple[str, ...] = RECIPES, size: str = "tiny") -> list[dict]:
    """One row per recipe: ``recipe, size, batch, windows_per_s, step_s`` (median s), ``steps``, ``trainable``.

    ``batch``: windows per step (None: the preset's ``train.batch_size``, 128);
    ``steps``: timed steps after one untimed step.
    """
    cfg = preset(size)
    b = cfg.train.batch_size if batch is None else int(batch)
    rows = []
    for name in recipes:
        case = build_case(name, cfg, batch=b)
        n = int(next(iter(case.batch.values())).shape[0])
        step = _step_fn(case, cfg)
        t = measure(step, repeats=steps, warmup=1)
        trainable = sum(p.numel() for p in case.model.parameters() if p.requires_grad)
        row = {"recipe": name, "size": size, "batch": n, "windows_per_s": n / t.median_s, "step_s": t.median_s,
               "steps": t.repeats, "trainable": int(trainable)}
        say(f"train {name:12s} batch {n:4d}: {row['windows_per_s']:9.1f} windows/s "
            f"({1000 * t.median_s:.0f} ms/step, {t.repeats} steps)")
        rows.append(row)
    return rows
