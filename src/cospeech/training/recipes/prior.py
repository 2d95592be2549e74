"""Recipe: the audio-conditioned diffusion prior ε_θ (paper §IV-C, DiffGesture training).

Data: every 34-frame window (stride 10) of the corpus split ``"prior"``
(:class:`~cospeech.data.windows.WindowDataset`): motion ``x0: (B, 34, 126)``
in model space (dirvec − mean), its first 4 frames as the seed/prefix
``(B, 4, 126)`` -- DiffGesture conditions on the first 4 frames of the
target window itself -- and the window's 16 kHz audio ``(B, 36267)``.

Loss (:func:`~cospeech.diffusion.diffusion_loss`): t ~ U{0..T−1},
ε ~ N(0, I), x_t = q_sample(x0, t, ε), with probability
``cfg.diffusion.null_context_prob`` (0.1) an example's *whole* context
(seed, flag and audio) is replaced by the learned null context;
loss = mean ‖target − f_θ(x_t, t, context)‖² where the target is ε for
``cfg.diffusion.prediction = "eps"`` (the paper's noise prediction) and x0
for ``"x0"``, plus ``velocity_weight`` × the x̂0 frame-difference error.
t, ε and the drop mask are drawn in that order from the loop's generator.

Why the ``tiny`` preset predicts x0 (measured on the tiny world, width 128,
batch 128, 2 CPU threads): after 400 steps an ε-model's DDPM-500 samples are
noise (per-frame speed 14× real, the same for speech and silence), because
at t = 499 x̂0 = (x_t − 0.997 ε̂)/0.082 amplifies every ε error 12-fold.
The same network and budget predicting x0 gives samples with the real
amplitude (std 0.40 vs 0.38) that move 4× more for speech than for silence.
"""

from __future__ import annotations

import torch
from torch import nn

from ...config import Config
from ...data.windows import WindowDataset
from ...diffusion import NoiseSchedule, Parameterization, diffusion_loss, schedule_of
from ...errors import UserError
from ...models.denoiser import build_denoiser, parameterization_of
from ..loop import DISTILL_KEYS, LossFn, Recipe
from ..state import seed_everything

NAME = "prior"
SPLIT = "prior"


def prior_loss(schedule: NoiseSchedule, *, null_context_prob: float,
               param: Parameterization = Parameterization(), velocity_weight: float = 0.0) -> LossFn:
    """``loss_fn(denoiser, batch, generator)`` for batches of :class:`WindowDataset` items.

    ``batch``: ``motion (B, 34, 126)``, ``seed (B, 4, 126)``, ``audio (B, 36267)``.
    Scalars: ``loss`` (added by the loop) and ``null_frac`` (fraction of
    examples that got the null context).
    """
    if not 0.0 <= null_context_prob <= 1.0:
        raise UserError(f"diffusion.null_context_prob must be in [0, 1], got {null_context_prob}")

    def loss_fn(model: nn.Module, batch: dict, generator: torch.Generator):
        x0, seed, audio = batch["motion"], batch["seed"], batch["audio"]
        b = x0.shape[0]
        t = schedule.sample_timesteps(b, generator, device=x0.device)
        noise = torch.randn(x0.shape, generator=generator, device=generator.device, dtype=x0.dtype).to(x0.device)
        drop = (torch.rand(b, generator=generator, device=generator.device) < null_context_prob).to(x0.device)

        def net_fn(x_t: torch.Tensor, tt: torch.Tensor) -> torch.Tensor:
            return model(x_t, tt, audio=audio, seed=seed, drop_context=drop)

        loss = diffusion_loss(schedule, net_fn, x0, t, noise, param=param, velocity_weight=velocity_weight)
        return loss, {"null_frac": drop.float().mean()}

    return loss_fn


def prior_loss_from_config(cfg: Config) -> LossFn:
    """:func:`prior_loss` with ``cfg.diffusion``'s schedule, null-context rate, prediction and velocity weight."""
    d = cfg.diffusion
    return prior_loss(schedule_of(cfg), null_context_prob=d.null_context_prob,
                      param=parameterization_of(cfg), velocity_weight=d.velocity_weight)


def prior_dataset(corpus, *, split: str | tuple[str, ...] = SPLIT, domain: str | None = None) -> WindowDataset:
    """Windows of ``split`` (of capture ``domain`` only, if given) with audio; UserError when there are none."""
    ds = WindowDataset(corpus, split=split, domain=domain, with_audio=True)
    if len(ds) == 0:
        which = repr(split) if isinstance(split, str) else ", ".join(map(repr, split))
        which += "" if domain is None else f" of domain {domain!r}"
        raise UserError(f"{ds.corpus.path}: no 34-frame windows in split {which} "
                        f"(splits: {', '.join(sorted({e['split'] for e in ds.corpus.entries})) or 'none'})")
    return ds


def prior_recipe(cfg: Config, corpus, *, split: str = SPLIT) -> Recipe:
    """A fresh prior (``build_denoiser(cfg)``, initialised from ``cfg.train.seed``) and its loss on ``split``."""
    dataset = prior_dataset(corpus, split=split)
    seed_everything(cfg.train.seed)  # the initial weights depend on the seed only
    model = build_denoiser(cfg)
    loss_fn = prior_loss_from_config(cfg)
    return Recipe(name=NAME, kind="prior", model=model, loss_fn=loss_fn, dataset=dataset,
                  extra={"split": split, "corpus": str(dataset.corpus.path), "windows": len(dataset)},
                  ignores=(DISTILL_KEYS,))
