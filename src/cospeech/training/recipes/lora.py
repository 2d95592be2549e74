"""Recipe: the per-user LoRA baseline (paper §V-F, "Per-user LoRA (60 ep.)").

Instead of a style embedding, the prior ε_θ itself is adapted to one person:
every block's attention (``attn.qkv``, ``attn.out``) and MLP (``ff.fc1``,
``ff.fc2``) Linear layers get a rank-r update ``W x + (α/r)·B A x``
(:func:`~cospeech.models.lora.apply_lora`; B = 0 at start, so the model is
exactly the prior at step 0), and only the factors A, B train, with the
prior's own diffusion loss (:func:`~.prior.prior_loss`: ε or x0 prediction,
the window's 4 seed frames, 10 % null context).  The base network keeps
its dropout in training mode (standard fine-tuning; it regularises the
tiny per-user set).

Data: the person's *enrollment* motion, the same budget the embedding
methods get -- the first ``cfg.lora.frames`` frames (144 = 9.6 s = the 12
enrollment windows, stride 10) of the speaker's clips in corpus order, cut
into 34-frame windows with their audio.  A larger ``frames`` continues into
the following clips (e.g. 2,700 = 3 minutes).  Evaluation must then use
other recordings of the person, as for the embedding methods.

``cfg.lora.epochs`` (paper 60) and ``cfg.lora.lr`` replace ``train.epochs``
and ``train.lr`` (the prior's).  The checkpoint (kind ``"lora"``) holds the
whole adapted denoiser (prior weights + factors), rebuildable from its
config (the prior's architecture) and ``extra`` (``rank``, ``alpha``,
``dropout``, ``targets``); :func:`~cospeech.models.lora.lora_state_dict`
extracts the per-user factors alone.  :func:`train_lora_speakers` trains
one run per speaker in one call.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
from torch.utils.data import Subset

from ... import checkpoint as ckpt
from ...config import Config
from ...data.windows import WindowDataset
from ...errors import UserError
from ...models.lora import DEFAULT_TARGETS, apply_lora
from ...skeleton import MEAN_DIR_VEC
from ..loop import DISTILL_KEYS, Recipe, TrainResult, train
from .prior import prior_loss_from_config
from .refine import with_prior_sections

NAME = "lora"


def lora_config(cfg: Config, *, prior, rank: int | None = None, epochs: int | None = None) -> Config:
    """``cfg`` with the prior's architecture and schedule (header read only), ``lora.rank = rank``
    when given, ``train.epochs = epochs`` (default ``cfg.lora.epochs``) and ``train.lr = cfg.lora.lr``."""
    info = ckpt.read_info(prior)
    if info.kind != "prior":
        raise UserError(f"{info.path}: the prior must be a 'prior' checkpoint, this one is {info.kind!r}")
    cfg = with_prior_sections(cfg, info.config)
    lc = cfg.lora if rank is None else replace(cfg.lora, rank=int(rank))
    n = lc.epochs if epochs is None else int(epochs)
    return replace(cfg, lora=lc, train=replace(cfg.train, epochs=n, lr=lc.lr))


def enrollment_dataset(corpus, *, speaker: str, frames: int = 144, split: str | None = None) -> Subset:
    """Windows (with audio) inside the first ``frames`` frames of ``speaker``'s clips, corpus order.

    Clip by clip, a clip contributes the windows (stride 10) that end within
    the frames still in the budget.  144 frames of one clip = 12 windows.
    UserError for an unknown speaker or a budget that holds no window.
    """
    base = WindowDataset(corpus, split=split, speakers=[speaker], with_audio=True)
    if base.n_clips == 0:
        known = base.corpus.speakers(split=split)
        raise UserError(f"{base.corpus.path}: no speaker {speaker!r}"
                        f"{f' in split {split!r}' if split else ''} (known: {', '.join(known[:8])}"
                        f"{', ...' if len(known) > 8 else ''})")
    if frames < base.window:
        raise UserError(f"lora.frames must be >= {base.window} (one window), got {frames}")
    budget: dict[str, int] = {}
    left = int(frames)
    for cid in dict.fromkeys(c for c, _ in base.window_index()):
        use = min(base.corpus.clip(cid).n_frames, left)
        budget[cid], left = use, left - use
    keep = [i for i, (c, s) in enumerate(base.window_index()) if s + base.window <= budget[c]]
    if not keep:
        raise UserError(f"{base.corpus.path}: speaker {speaker!r} has no 34-frame window in its first {frames} frames")
    return Subset(base, keep)


def lora_recipe(cfg: Config, corpus, *, prior, speaker: str, split: str | None = None) -> Recipe:
    """LoRA (``cfg.lora``: rank, alpha, dropout, frames) on ``prior`` for one ``speaker``.

    ``cfg`` from :func:`lora_config`.  Trainable: the A, B factors only.
    """
    prior_model, pinfo = ckpt.load(prior)
    if pinfo.kind != "prior":
        raise UserError(f"{pinfo.path}: the prior must be a 'prior' checkpoint, this one is {pinfo.kind!r}")
    if not np.array_equal(pinfo.mean_dir_vec, MEAN_DIR_VEC):
        raise UserError(f"{pinfo.path}: the prior was trained with another normaliser (mean_dir_vec)")
    ours = with_prior_sections(cfg, pinfo.config)
    if (ours.audio, ours.denoiser, ours.diffusion) != (cfg.audio, cfg.denoiser, cfg.diffusion):
        raise UserError("the config's architecture differs from the prior's (build it with lora_config)")
    lc = cfg.lora
    if lc.rank < 1 or lc.alpha < 0 or not 0.0 <= lc.dropout < 1.0:
        raise UserError(f"lora needs rank >= 1, alpha >= 0 and dropout in [0, 1), got {lc.rank}, {lc.alpha}, "
                        f"{lc.dropout}")
    dataset = enrollment_dataset(corpus, speaker=speaker, frames=lc.frames, split=split)
    alpha = lc.alpha if lc.alpha > 0 else None
    model = apply_lora(prior_model, lc.rank, alpha=alpha, dropout=lc.dropout, targets=DEFAULT_TARGETS)
    trainable = [k for k, _ in model.named_parameters() if k.endswith((".lora_a", ".lora_b"))]
    loss_fn = prior_loss_from_config(cfg)
    extra = {"rank": lc.rank, "alpha": alpha, "dropout": lc.dropout, "targets": list(DEFAULT_TARGETS),
             "speaker": speaker, "frames": lc.frames, "windows": len(dataset), "split": split,
             "prior": str(pinfo.path), "prior_fingerprint": pinfo.fingerprint,
             "corpus": str(dataset.dataset.corpus.path)}
    return Recipe(name=NAME, kind="lora", model=model, loss_fn=loss_fn, dataset=dataset,
                  trainable=trainable, extra=extra, ignores=(DISTILL_KEYS,))


def _run_name(speaker: str) -> str:
    if not speaker or speaker in (".", "..") or any(ch in speaker for ch in "/\\\0"):
        raise UserError(f"speaker {speaker!r} cannot name a run directory")
    return speaker


def train_lora_speakers(cfg: Config, corpus, *, prior, speakers, out, split: str | None = None,
                        device: str | None = None, resume: bool = False,
                        progress: bool = False) -> dict[str, TrainResult]:
    """Train one LoRA run per speaker into ``out/<speaker>/`` (e.g. the 7 unseen test speakers).

    ``cfg`` from :func:`lora_config`; every run starts from the same prior
    and seed.  ``resume`` continues (or skips, when finished) runs already in
    ``out``.  Returns ``{speaker: TrainResult}``; load a result with
    ``cospeech.checkpoint.load(out / speaker)``.
    """
    out = Path(out)
    results = {}
    for sp in dict.fromkeys(speakers):
        recipe = lora_recipe(cfg, corpus, prior=prior, speaker=sp, split=split)
        results[sp] = train(recipe, cfg=cfg, run_dir=out / _run_name(sp), resume=resume, device=device,
                            progress=progress)
    return results
