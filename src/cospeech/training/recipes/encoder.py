"""Recipe: the cross-entropy warm-up of the style encoder E_φ (paper §IV-B, "Style Encoder").

E_φ maps a motion window ``X: (34, 126)`` (model space: dirvec − mean) to a
style embedding ``s = E_φ(X) ∈ R^256``; a cosine
:class:`~cospeech.models.style_encoder.SpeakerClassifier` turns ``s`` into
logits over every identity of the corpus splits ``encoder`` and ``prior``
(the paper's 1,190 TED + 24 BEAT = 1,214 identities; in the synthetic world
the ``video`` identities plus the prior speakers' short clips and their
``prior`` clips).  Loss: cross-entropy on the speaker label, plus
``cfg.warmup.kl_weight · KL`` for a VAE head (``--variational``).

Validation: for each speaker, the last ``round(val_fraction · n)`` of its
``n`` windows -- the tail of its *last* clip -- are held out, and training
windows of that clip that overlap a held-out frame are dropped, so no
validation frame is ever seen in training (same speaker, unseen frames).
Accuracy on them is logged at every epoch end to ``RUN/validation.jsonl``
(by :class:`ValidationLog`).  Generalisation to *unseen people* is measured
separately by :func:`prototype_identification`.

The checkpoint (kind ``"encoder"``) holds the whole classifier: the encoder
weights under ``encoder.*`` and the class vectors ``weight (C, 256)``; its
``extra`` carries ``n_speakers``, ``scale`` and the speaker names (label
order), and the config's ``style`` section the encoder kind, sizes and head.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.data import DataLoader, Subset

from ...config import Config
from ...data.corpus import Corpus
from ...data.windows import WindowDataset, enrollment_segments
from ...errors import UserError
from ...enrollment import embed_recording, enrollment_windows
from ...models.style_encoder import SpeakerClassifier, StyleEncoder, build_style_encoder
from ...skeleton import MEAN_DIR_VEC
from ..loop import DISTILL_KEYS, LossFn, Recipe, StepInfo
from ..state import seed_everything

NAME = "encoder"
#: Corpus splits whose identities the warm-up classifies.
SPLITS = ("encoder", "prior")
VALIDATION_FILE = "validation.jsonl"


def encoder_config(cfg: Config, *, kind: str | None = None, variational: bool | None = None,
                   epochs: int | None = None) -> Config:
    """``cfg`` for the warm-up: ``style.kind``/``style.variational`` overridden when given, and
    ``train.epochs = epochs`` (default ``cfg.warmup.epochs``; ``train.epochs`` is the prior's)."""
    style = replace(cfg.style, **({"kind": kind} if kind is not None else {}),
                    **({"variational": bool(variational)} if variational is not None else {}))
    n = cfg.warmup.epochs if epochs is None else int(epochs)
    return replace(cfg, style=style, train=replace(cfg.train, epochs=n))


@dataclass(frozen=True, kw_only=True)
class SpeakerWindows:
    """Labelled windows for the warm-up: ``base`` (all windows; labels index ``speakers``),
    ``train`` and ``val`` (disjoint frame sets, see the module doc)."""

    base: WindowDataset
    train: Subset
    val: Subset
    speakers: list[str]


def _holdout(starts: list[int], clip_of: list[str], want: int, window: int) -> tuple[list[int], list[int]]:
    """Positions (into one speaker's window list) for train and val; val = ``want`` tail windows of the last clip."""
    last = clip_of[-1]
    tail = [k for k in range(len(starts)) if clip_of[k] == last]
    for v in range(min(want, len(tail)), 0, -1):
        val = tail[-v:]
        cut = starts[val[0]]
        train = [k for k in range(len(starts)) if clip_of[k] != last or starts[k] + window <= cut]
        if train:
            return train, val
    return list(range(len(starts))), []


def speaker_windows(corpus, *, splits=SPLITS, val_fraction: float = 0.1) -> SpeakerWindows:
    """Windows (no audio) of every speaker of ``splits``, split into train / validation.

    ``val_fraction`` in [0, 1): 0 = no validation.  A speaker keeps at least
    one training window (it then may get fewer validation windows, or none).
    """
    if not 0.0 <= val_fraction < 1.0:
        raise UserError(f"warmup.val_fraction must be in [0, 1), got {val_fraction}")
    splits = [splits] if isinstance(splits, str) else list(splits)
    base = WindowDataset(corpus, split=splits, with_audio=False)
    if len(base) == 0:
        raise UserError(f"{base.corpus.path}: no 34-frame windows in splits {', '.join(splits)}")
    if len(base.speakers) < 2:
        raise UserError(f"{base.corpus.path}: speaker classification needs >= 2 speakers in splits "
                        f"{', '.join(splits)}, found {len(base.speakers)}")
    index, labels = base.window_index(), base.labels()
    per: dict[int, list[int]] = defaultdict(list)
    for i, lab in enumerate(labels):
        per[int(lab)].append(i)
    train, val = [], []
    for items in per.values():
        want = max(1, round(val_fraction * len(items))) if val_fraction > 0 else 0
        tr, va = _holdout([index[i][1] for i in items], [index[i][0] for i in items], want, base.window)
        train += [items[k] for k in tr]
        val += [items[k] for k in va]
    return SpeakerWindows(base=base, train=Subset(base, sorted(train)), val=Subset(base, sorted(val)),
                          speakers=list(base.speakers))


def encoder_loss(*, kl_weight: float) -> LossFn:
    """``loss_fn(classifier, batch, generator)``: CE over speakers (+ ``kl_weight``·KL for a VAE head).

    ``batch``: ``motion (B, 34, 126)``, ``speaker (B,)`` int labels.
    Scalars: ``ce``, ``acc`` (training-batch accuracy) and, for a VAE head, ``kl``
    (mean per-example KL(N(μ, σ²) ‖ N(0, I)), nats).
    """
    if kl_weight < 0 or not math.isfinite(kl_weight):
        raise UserError(f"warmup.kl_weight must be a finite number >= 0, got {kl_weight}")

    def loss_fn(model: nn.Module, batch: dict, generator: torch.Generator):
        logits, enc = model(batch["motion"])
        labels = torch.as_tensor(batch["speaker"], device=logits.device)
        ce = F.cross_entropy(logits, labels)
        scalars = {"ce": ce.detach(), "acc": (logits.argmax(-1) == labels).float().mean()}
        loss = ce
        if enc.logvar is not None:
            kl = enc.kl.mean()
            loss = loss + kl_weight * kl
            scalars["kl"] = kl.detach()
        return loss, scalars

    return loss_fn


def encoder_recipe(cfg: Config, corpus=None, *, splits=SPLITS, data: SpeakerWindows | None = None) -> Recipe:
    """A fresh E_φ (``cfg.style``) + cosine classifier over the speakers of ``splits``, initialised
    from ``cfg.train.seed``.  Pass ``data`` (from :func:`speaker_windows`) to reuse a built split."""
    if data is None:
        if corpus is None:
            raise ValueError("encoder_recipe needs a corpus or data")
        data = speaker_windows(corpus, splits=splits, val_fraction=cfg.warmup.val_fraction)
    seed_everything(cfg.train.seed)
    model = SpeakerClassifier(build_style_encoder(cfg.style), len(data.speakers))
    extra = {"n_speakers": len(data.speakers), "scale": model.scale, "speakers": data.speakers,
             "splits": list(splits), "corpus": str(data.base.corpus.path), "windows": len(data.train),
             "val_windows": len(data.val)}
    return Recipe(name=NAME, kind="encoder", model=model, dataset=data.train,
                  loss_fn=encoder_loss(kl_weight=cfg.warmup.kl_weight), extra=extra, ignores=(DISTILL_KEYS,))


def _loader(dataset, batch_size: int) -> DataLoader:
    return DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=0)


@torch.no_grad()
def evaluate_classifier(model: SpeakerClassifier, dataset, *, batch_size: int = 256) -> dict:
    """Accuracy and mean CE of ``model`` (eval mode: s = μ) on ``dataset``'s windows.

    Returns ``{"acc", "loss", "windows"}`` (acc/loss NaN for an empty dataset);
    the model's train/eval mode is restored.
    """
    if len(dataset) == 0:
        return {"acc": float("nan"), "loss": float("nan"), "windows": 0}
    device = next(model.parameters()).device
    was = model.training
    model.eval()
    correct, loss, n = 0, 0.0, 0
    try:
        for batch in _loader(dataset, batch_size):
            logits, _ = model(batch["motion"].to(device))
            labels = torch.as_tensor(batch["speaker"], device=device)
            correct += int((logits.argmax(-1) == labels).sum())
            loss += float(F.cross_entropy(logits, labels, reduction="sum"))
            n += len(labels)
    finally:
        model.train(was)
    return {"acc": correct / n, "loss": loss / n, "windows": n}


def _is_main_process() -> bool:
    import torch.distributed as dist
    return not (dist.is_available() and dist.is_initialized()) or dist.get_rank() == 0


class ValidationLog:
    """``on_step`` callback: validation accuracy at every epoch end, one JSON line each in
    ``RUN/validation.jsonl`` (``{"step", "epoch", "val_acc", "val_loss", "windows"}``); rank 0 only.

    ``last`` holds the latest record; :meth:`run` validates now (e.g. after
    a run stopped by ``max_steps`` mid-epoch).
    """

    def __init__(self, model: SpeakerClassifier, dataset, run_dir: str | Path, *, batch_size: int = 256) -> None:
        self.model, self.dataset, self.batch_size = model, dataset, batch_size
        self.path = Path(run_dir) / VALIDATION_FILE
        self.last: dict | None = None

    def run(self, *, step: int, epoch: int) -> dict | None:
        if len(self.dataset) == 0 or not _is_main_process():
            return None
        r = evaluate_classifier(self.model, self.dataset, batch_size=self.batch_size)
        self.last = {"step": step, "epoch": epoch, "val_acc": r["acc"], "val_loss": r["loss"],
                     "windows": r["windows"]}
        with open(self.path, "a") as f:
            f.write(json.dumps(self.last) + "\n")
        return self.last

    def __call__(self, info: StepInfo) -> None:
        if info.batch == 0:  # an epoch just ended
            self.run(step=info.step, epoch=info.epoch)


@torch.no_grad()
def _embed_windows(encoder: StyleEncoder, windows: torch.Tensor, batch_size: int = 512) -> torch.Tensor:
    """``windows: (N, 34, 126)`` model space -> μ ``(N, D)`` in eval mode (mode restored)."""
    device = next(encoder.parameters()).device
    was = encoder.training
    encoder.eval()
    try:
        return torch.cat([encoder.encode(windows[i:i + batch_size].to(device)).mu.cpu()
                          for i in range(0, len(windows), batch_size)])
    finally:
        encoder.train(was)


def prototype_identification(encoder: StyleEncoder | SpeakerClassifier, corpus, *, split: str = "test",
                             domain: str | None = "mocap") -> dict:
    """Identify people E_φ never saw by the nearest speaker prototype (cosine).

    For each speaker of ``split``/``domain`` the prototype is the mean μ over
    every window of its *first* clip (corpus order); queries come only from
    its *other* clips: every single window (``window_acc``) and every
    disjoint 144-frame enrollment segment, embedded as at enrollment (mean of
    its 12 windows, ``segment_acc``).  Returns those, the counts, ``chance``
    (1 / speakers) and ``per_speaker`` window accuracy.
    """
    enc = encoder.encoder if isinstance(encoder, SpeakerClassifier) else encoder
    corpus = corpus if isinstance(corpus, Corpus) else Corpus(corpus)
    ds = WindowDataset(corpus, split=split, domain=domain, with_audio=False)
    names = ds.speakers
    clips_of: dict[str, list[str]] = defaultdict(list)
    for e in corpus.select(split=split, domain=domain):
        clips_of[e["speaker"]].append(e["id"])
    if len(names) < 2 or any(len(clips_of[n]) < 2 for n in names):
        raise UserError(f"{corpus.path}: prototype identification needs >= 2 speakers in split {split!r}, "
                        "each with >= 2 clips")
    mu = _embed_windows(enc, torch.stack([ds[i]["motion"] for i in range(len(ds))]))
    index, labels = ds.window_index(), ds.labels()
    first = np.array([clip == clips_of[names[lab]][0] for (clip, _), lab in zip(index, labels)])
    protos = torch.stack([mu[torch.from_numpy(first & (labels == k))].mean(0) for k in range(len(names))])
    protos = F.normalize(protos, dim=-1)

    def nearest(q: torch.Tensor) -> np.ndarray:
        return (F.normalize(q, dim=-1) @ protos.T).argmax(-1).numpy()

    q = ~first
    hit = nearest(mu[torch.from_numpy(q)]) == labels[q]
    seg_hit = []
    for k, name in enumerate(names):
        for cid in clips_of[name][1:]:
            for seg in enrollment_segments(corpus.clip(cid)):
                w = enrollment_windows(seg.dirvec) - MEAN_DIR_VEC
                w = torch.from_numpy(np.ascontiguousarray(w, dtype=np.float32))
                s = embed_recording(enc, w.to(next(enc.parameters()).device)).cpu()
                seg_hit.append(int(nearest(s[None])[0]) == k)
    per = {name: float(hit[labels[q] == k].mean()) for k, name in enumerate(names)}
    return {"speakers": len(names), "chance": 1.0 / len(names), "window_acc": float(hit.mean()),
            "windows": int(q.sum()), "segment_acc": float(np.mean(seg_hit)) if seg_hit else float("nan"),
            "segments": len(seg_hit), "per_speaker": per}
