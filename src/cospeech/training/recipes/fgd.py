"""Recipe: the motion autoencoder whose encoder defines the FGD feature space (paper §V-A).

Data: every 34-frame window (stride 10) of *real* motion in the corpus
splits ``splits`` (default :data:`SPLITS`: the held-in ``encoder`` + ``prior``
splits, every domain: mocap and video), in model space
``x = dirvec − mean_dir_vec``, ``(B, 34, 126)``.  No audio is read.

Loss (reconstruction, as the FGD autoencoder of Yoon et al. 2020 plus a
velocity term that keeps the latent sensitive to dynamics):
``L = mean |x̂ − x| + velocity_weight · mean |Δx̂ − Δx|`` with ``Δ`` the
frame-to-frame difference (dirvec units; per frame), ``velocity_weight`` 1.
No randomness: the loop's generator is unused.

The checkpoint (kind ``"fgd"``) holds the whole autoencoder; ``extra["ae"]``
its architecture (:meth:`MotionAutoencoder.arch`), ``extra["splits"]`` the
splits it saw.  :class:`cospeech.eval.scorers.FGDScorer` loads it.
``train.epochs`` is replaced by :data:`EPOCHS` unless given.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import torch
from torch import nn
from torch.utils.data import Dataset

from ...config import Config
from ...data.windows import WindowDataset
from ...errors import UserError
from ...models.motion_ae import build_motion_ae
from ...skeleton import MEAN_DIR_VEC
from ..loop import DISTILL_KEYS, LossFn, Recipe
from ..state import seed_everything

NAME = "fgd"
#: Held-in splits the FGD autoencoder trains on by default (never the test speakers).
SPLITS = ("encoder", "prior")
#: Default epochs (replaces ``train.epochs``, which is the prior's).
EPOCHS = 30
VELOCITY_WEIGHT = 1.0
#: Selections of up to this many frames (~1 GB of float32 dirvecs) are held in memory for training.
CACHE_FRAMES = 2_000_000


def fgd_config(cfg: Config, *, epochs: int | None = None) -> Config:
    """``cfg`` with ``train.epochs = epochs`` (default :data:`EPOCHS`)."""
    n = EPOCHS if epochs is None else int(epochs)
    return replace(cfg, train=replace(cfg.train, epochs=n))


def parse_splits(value) -> tuple[str, ...]:
    """``"prior,encoder"`` / ``["prior", "encoder,video"]`` / None -> a tuple of split names (None = :data:`SPLITS`)."""
    if value is None:
        return SPLITS
    items = [value] if isinstance(value, str) else list(value)
    out = tuple(dict.fromkeys(s.strip() for item in items for s in str(item).split(",") if s.strip()))
    if not out:
        raise UserError("--split needs at least one split name")
    return out


def fgd_loss(*, velocity_weight: float = VELOCITY_WEIGHT) -> LossFn:
    """``loss_fn(ae, batch, generator)``: L1 reconstruction + ``velocity_weight`` · L1 on Δ.

    ``batch["motion"]``: ``(B, 34, 126)`` model space.  Scalars: ``recon``
    (mean |x̂ − x|), ``vel`` (mean |Δx̂ − Δx|) and ``mse`` (mean (x̂ − x)²).
    """
    if velocity_weight < 0 or not math.isfinite(velocity_weight):
        raise UserError(f"velocity_weight must be a finite number >= 0, got {velocity_weight}")

    def loss_fn(model: nn.Module, batch: dict, generator: torch.Generator):
        x = batch["motion"]
        recon, _ = model(x)
        l1 = (recon - x).abs().mean()
        vel = (recon.diff(dim=1) - x.diff(dim=1)).abs().mean()
        loss = l1 + velocity_weight * vel
        return loss, {"recon": l1.detach(), "vel": vel.detach(), "mse": (recon - x).pow(2).mean().detach()}

    return loss_fn


def fgd_dataset(corpus, *, splits=SPLITS) -> WindowDataset:
    """Motion-only windows of ``splits``; UserError when there are fewer than 2 (BatchNorm needs 2)."""
    splits = list(parse_splits(splits))
    ds = WindowDataset(corpus, split=splits, with_audio=False)
    if len(ds) < 2:
        raise UserError(f"{ds.corpus.path}: fewer than 2 34-frame windows in splits {', '.join(splits)} "
                        f"(splits: {', '.join(sorted({e['split'] for e in ds.corpus.entries})) or 'none'})")
    return ds


class CachedWindows(Dataset):
    """The windows of ``base`` read from in-memory copies of its clips (each clip read and checked once).

    Item ``i``: ``{"motion": (34, 126) float32 model space, "speaker": int}`` --
    the same window (clip, start, label) as ``base[i]``, without the corpus
    read per item (which validates every window again and dominates a small
    model's step time).
    """

    def __init__(self, base: WindowDataset) -> None:
        self.window = base.window
        self.index = base.window_index()
        self._labels = base.labels()
        ids = dict.fromkeys(c for c, _ in self.index)
        self.clips = {cid: np.asarray(base.corpus.clip(cid).dirvec, dtype=np.float32) - MEAN_DIR_VEC for cid in ids}

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict:
        clip, s = self.index[i]
        return {"motion": torch.from_numpy(self.clips[clip][s:s + self.window]), "speaker": int(self._labels[i])}


def window_source(base: WindowDataset, *, max_frames: int = CACHE_FRAMES) -> Dataset:
    """``base`` as a :class:`CachedWindows` when its clips hold at most ``max_frames`` frames, else ``base``."""
    frames = sum(base.corpus.clip(cid).n_frames for cid in dict.fromkeys(c for c, _ in base.window_index()))
    return CachedWindows(base) if frames <= max_frames else base


def _motion_only(items: list[dict]) -> dict:
    """Collate just the motion: ``{"motion": (B, 34, 126)}`` (no speaker names or clip ids to move around)."""
    return {"motion": torch.stack([it["motion"] for it in items])}


def fgd_recipe(cfg: Config, corpus, *, splits=SPLITS, arch: dict | None = None) -> Recipe:
    """A fresh :class:`~cospeech.models.motion_ae.MotionAutoencoder` (``arch`` keywords; default sizes)
    initialised from ``cfg.train.seed``, and its reconstruction loss on ``splits``."""
    splits = parse_splits(splits)
    base = fgd_dataset(corpus, splits=splits)
    dataset = window_source(base)
    seed_everything(cfg.train.seed)
    model = build_motion_ae(arch)
    extra = {"ae": model.arch(), "splits": list(splits), "corpus": str(base.corpus.path),
             "windows": len(dataset), "velocity_weight": VELOCITY_WEIGHT}
    return Recipe(name=NAME, kind="fgd", model=model, loss_fn=fgd_loss(), dataset=dataset,
                  collate_fn=_motion_only, extra=extra, drop_last=len(dataset) > cfg.train.batch_size,
                  ignores=(DISTILL_KEYS,))


@torch.no_grad()
def reconstruction_error(model: nn.Module, dataset, *, batch_size: int = 256) -> dict:
    """Eval-mode mean L1 and MSE of ``model`` on the windows of ``dataset`` (mode restored).

    Returns ``{"l1", "mse", "windows"}`` (NaN for an empty dataset).
    """
    n = len(dataset)
    if n == 0:
        return {"l1": float("nan"), "mse": float("nan"), "windows": 0}
    device = next(model.parameters()).device
    was = model.training
    model.eval()
    l1 = mse = 0.0
    try:
        for i in range(0, n, batch_size):
            x = torch.stack([dataset[j]["motion"] for j in range(i, min(n, i + batch_size))]).to(device)
            r, _ = model(x)
            l1 += float((r - x).abs().mean(dim=(1, 2)).sum())
            mse += float((r - x).pow(2).mean(dim=(1, 2)).sum())
    finally:
        model.train(was)
    return {"l1": l1 / n, "mse": mse / n, "windows": n}
