"""Recipe: the SRA judges -- speaker classifiers independent of the style encoder (paper §V-A, "SRA").

A judge is the architecture of the style encoder (``cfg.style``: attention
by default, ``--kind`` for GRU / TCN) with a cosine
:class:`~cospeech.models.style_encoder.SpeakerClassifier` head, trained by
cross-entropy on the identities of the held-in splits only (:data:`SPLITS`
= ``encoder`` + ``prior``; a split named ``test`` is refused).  Its weights
are independent of E_φ: a different seed (``train.seed`` +
:data:`SEED_OFFSET` of the space, which changes the initial weights, the
data order and dropout) and its own run.  Two spaces:

* ``human``: windows ``(34, 126)`` of model-space motion, dirvec −
  ``mean_dir_vec`` (the checkpoint's normaliser).
* ``robot``: each clip is retargeted once to NAO's 8 arm joints with the
  deployment retargeting (:func:`cospeech.robot.retarget`, ``check=False``,
  exactly as the evaluation's ``to_robot``), cut into the same windows
  ``(34, 8)`` radians, and normalised by subtracting the per-joint mean
  angle over the training windows (``extra["mean"]``, 8 floats, rad).  No
  scaling: the first convolution + LayerNorm of the encoder absorbs scale.
  The trajectories are computed once and kept in memory (8 floats/frame);
  human windows are read into memory too (:func:`.fgd.window_source`, up
  to 2 M frames).

Validation: the tail of each speaker's last clip (``warmup.val_fraction``),
with no training window overlapping it (the split of
:func:`.encoder.speaker_windows`); accuracy per epoch in
``RUN/validation.jsonl``.  :func:`judge_identification` measures the
real-motion ceiling on *unseen* people (nearest cosine prototype).

Checkpoint kind ``"judge"``; ``extra``: ``space``, ``n_speakers``,
``speakers`` (label order), ``scale``, ``in_dim`` (126 / 8), ``mean`` (robot
only), ``splits``, ``windows``, ``val_windows``.  Load with
:class:`cospeech.eval.scorers.Judge`.  ``train.epochs`` is replaced by
:data:`EPOCHS` unless given.
"""

from __future__ import annotations

import sys
from collections import defaultdict
from dataclasses import dataclass, replace

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import Dataset, Subset

from ...config import Config
from ...data.corpus import Corpus
from ...data.windows import WindowDataset
from ...errors import UserError
from ...models.style_encoder import SpeakerClassifier, build_style_encoder
from ...skeleton import DIM, MEAN_DIR_VEC
from ...timebase import STRIDE, WINDOW, window_starts
from ..loop import DISTILL_KEYS, Recipe
from ..state import seed_everything
from .encoder import encoder_loss, speaker_windows
from .fgd import window_source

NAME = "judge"
SPLITS = ("encoder", "prior")
SPACES = ("human", "robot")
#: Input width of each space's windows.
IN_DIM = {"human": DIM, "robot": 8}
#: Default epochs (replaces ``train.epochs``).
EPOCHS = 30
#: Added to ``train.seed`` so that a judge never shares initial weights or data order with E_φ.
SEED_OFFSET = {"human": 1_000_003, "robot": 2_000_003}


def _check_space(space: str) -> str:
    if space not in SPACES:
        raise UserError(f"judge space must be one of {', '.join(SPACES)}, got {space!r}")
    return space


def judge_config(cfg: Config, *, space: str = "human", kind: str | None = None,
                 epochs: int | None = None) -> Config:
    """``cfg`` for a judge: ``style.kind`` (when given), a deterministic head, ``train.epochs``
    (default :data:`EPOCHS`) and ``train.seed + SEED_OFFSET[space]``."""
    _check_space(space)
    style = replace(cfg.style, variational=False, **({"kind": kind} if kind is not None else {}))
    n = EPOCHS if epochs is None else int(epochs)
    return replace(cfg, style=style, train=replace(cfg.train, epochs=n, seed=cfg.train.seed + SEED_OFFSET[space]))


def held_in_splits(splits=None) -> tuple[str, ...]:
    """The splits a judge may see (default :data:`SPLITS`); UserError for ``test`` and ``val``."""
    out = tuple(dict.fromkeys(splits or SPLITS))
    for held_out in ("test", "val"):
        if held_out in out:
            raise UserError(f"a judge trains on held-in identities only; the {held_out!r} split is refused")
    return out


def retarget_clips(corpus: Corpus, clip_ids, *, progress: bool = False) -> dict[str, np.ndarray]:
    """``{clip id: (T, 8) float32 NAO arm angles, rad}``, one :func:`cospeech.robot.retarget` per clip."""
    from ...robot import retarget

    ids = list(dict.fromkeys(clip_ids))
    out = {}
    for k, cid in enumerate(ids):
        dirvec = np.asarray(corpus.clip(cid).dirvec, dtype=np.float32)
        out[cid] = retarget(dirvec, check=False).angles.astype(np.float32)
        if progress and (k + 1) % 50 == 0:
            print(f"retargeted {k + 1}/{len(ids)} clips", file=sys.stderr)
    return out


class RobotWindows(Dataset):
    """Window ``i`` of ``base`` (same clip, start and speaker label) as NAO arm angles.

    Item: ``{"motion": (34, 8) float32 rad − mean, "speaker": int}``.
    ``angles``: precomputed ``{clip id: (T, 8)}`` (default: retarget every clip
    of ``base`` now); ``mean``: (8,) rad subtracted from every frame.
    """

    def __init__(self, base: WindowDataset, *, angles: dict[str, np.ndarray] | None = None,
                 mean: np.ndarray | None = None, progress: bool = False) -> None:
        self.base, self.window = base, base.window
        self.index = base.window_index()
        self._labels = base.labels()
        self.angles = angles if angles is not None else retarget_clips(base.corpus, [c for c, _ in self.index],
                                                                       progress=progress)
        self.mean = np.zeros(8, np.float32) if mean is None else np.asarray(mean, np.float32).reshape(8)

    def __len__(self) -> int:
        return len(self.index)

    def raw(self, i: int) -> np.ndarray:
        """(34, 8) float32 angles of window ``i``, not mean-subtracted."""
        clip, s = self.index[i]
        return self.angles[clip][s:s + self.window]

    def __getitem__(self, i: int) -> dict:
        return {"motion": torch.from_numpy(self.raw(i) - self.mean), "speaker": int(self._labels[i])}


@dataclass(frozen=True, kw_only=True)
class JudgeData:
    """Labelled judge windows of one space: ``train`` / ``val`` (disjoint frames), the
    ``speakers`` (label order), the ``splits`` and the robot normaliser ``mean`` (None for human)."""

    space: str
    train: Subset
    val: Subset
    speakers: list[str]
    splits: tuple[str, ...]
    mean: np.ndarray | None = None


def judge_windows(corpus, *, space: str = "human", splits=None, val_fraction: float = 0.1,
                  progress: bool = False) -> JudgeData:
    """Train / validation windows of every speaker of the held-in ``splits`` in ``space``."""
    _check_space(space)
    splits = held_in_splits(splits)
    sw = speaker_windows(corpus, splits=splits, val_fraction=val_fraction)
    tr, va = list(sw.train.indices), list(sw.val.indices)
    if space == "human":
        ds = window_source(sw.base)
        return JudgeData(space=space, train=Subset(ds, tr), val=Subset(ds, va), speakers=sw.speakers, splits=splits)
    ds = RobotWindows(sw.base, progress=progress)
    mean = np.mean([ds.raw(i).mean(0) for i in tr], axis=0).astype(np.float32)
    ds.mean = mean
    return JudgeData(space=space, train=Subset(ds, tr), val=Subset(ds, va), speakers=sw.speakers, splits=splits,
                     mean=mean)


def build_judge(cfg: Config, *, space: str, n_speakers: int, scale: float | None = None) -> SpeakerClassifier:
    """The judge network: ``build_style_encoder(cfg.style, in_dim=IN_DIM[space])`` + cosine head."""
    return SpeakerClassifier(build_style_encoder(cfg.style, in_dim=IN_DIM[_check_space(space)]), int(n_speakers),
                             scale=scale)


def _collate(items: list[dict]) -> dict:
    return {"motion": torch.stack([it["motion"] for it in items]),
            "speaker": torch.tensor([it["speaker"] for it in items], dtype=torch.long)}


def judge_recipe(cfg: Config, corpus=None, *, space: str = "human", splits=None,
                 data: JudgeData | None = None) -> Recipe:
    """A fresh judge over the speakers of the held-in ``splits`` in ``space``, initialised from
    ``cfg.train.seed`` (pass a :func:`judge_config` config).  ``data``: a built :func:`judge_windows`."""
    if data is None:
        if corpus is None:
            raise ValueError("judge_recipe needs a corpus or data")
        data = judge_windows(corpus, space=space, splits=splits, val_fraction=cfg.warmup.val_fraction)
    if data.space != space:
        raise ValueError(f"judge data are {data.space}-space, the recipe is {space}-space")
    seed_everything(cfg.train.seed)
    model = build_judge(cfg, space=space, n_speakers=len(data.speakers))
    model.input_mean = None if data.mean is None else data.mean.copy()  # read by eval.scorers.Judge
    extra = {"space": space, "n_speakers": len(data.speakers), "speakers": list(data.speakers),
             "scale": model.scale, "in_dim": IN_DIM[space], "splits": list(data.splits),
             "mean": None if data.mean is None else [float(v) for v in data.mean],
             "windows": len(data.train), "val_windows": len(data.val)}
    return Recipe(name=NAME, kind="judge", model=model, dataset=data.train, collate_fn=_collate,
                  loss_fn=encoder_loss(kl_weight=0.0), extra=extra, ignores=(DISTILL_KEYS,))


def judge_inputs(dirvec: np.ndarray, *, space: str, mean: np.ndarray | None = None,
                 stride: int = STRIDE) -> np.ndarray:
    """A clip's judge-input windows ``(N, 34, D)`` float32 (N = its full windows, stride ``stride``).

    ``dirvec``: (T, 126) unit dirvecs.  human: windows − ``mean`` (default the
    package ``MEAN_DIR_VEC``, D = 126); robot: the clip retargeted as a whole,
    windowed, − ``mean`` (8 rad, default zeros; D = 8).
    """
    from ...robot import retarget

    x = np.asarray(dirvec, dtype=np.float32)
    if _check_space(space) == "robot":
        x = retarget(x, check=False).angles.astype(np.float32)
    m = (MEAN_DIR_VEC if space == "human" else np.zeros(8)) if mean is None else mean
    starts = window_starts(len(x), WINDOW, stride)
    if len(starts) == 0:
        return np.zeros((0, WINDOW, x.shape[1]), np.float32)
    return np.stack([x[s:s + WINDOW] for s in starts]) - np.asarray(m, np.float32).reshape(1, 1, -1)


@torch.no_grad()
def _embed(model: SpeakerClassifier, x: np.ndarray, batch_size: int = 512) -> torch.Tensor:
    enc = model.encoder
    device = next(enc.parameters()).device
    was = enc.training
    enc.eval()
    try:
        out = [enc.encode(torch.from_numpy(x[i:i + batch_size]).to(device)).mu.cpu()
               for i in range(0, len(x), batch_size)]
    finally:
        enc.train(was)
    return F.normalize(torch.cat(out), dim=-1)


def judge_identification(model: SpeakerClassifier, corpus, *, space: str, mean: np.ndarray | None = None,
                         split: str = "test", domain: str | None = "mocap") -> dict:
    """Real-motion ceiling: identify people the judge never saw by the nearest cosine prototype.

    For each speaker of ``split``/``domain`` the prototype is the mean unit
    embedding of every window of its *first* clip (corpus order); every
    window of its other clips is a query (so prototype and query windows are
    disjoint).  ``mean``: the judge's input normaliser (human: its
    checkpoint's ``mean_dir_vec``; robot: ``extra["mean"]``).  Returns
    ``window_acc``, ``windows``, ``speakers``, ``chance`` (1 / speakers) and
    ``per_speaker`` accuracy.
    """
    corpus = corpus if isinstance(corpus, Corpus) else Corpus(corpus)
    clips_of: dict[str, list[str]] = defaultdict(list)
    for e in corpus.select(split=split, domain=domain):
        if e["n_frames"] >= WINDOW:
            clips_of[e["speaker"]].append(e["id"])
    names = sorted(clips_of)
    if len(names) < 2 or any(len(clips_of[n]) < 2 for n in names):
        where = f"split {split!r}" + ("" if domain is None else f" / domain {domain!r}")
        raise UserError(f"{corpus.path}: judge identification needs >= 2 speakers in {where}, "
                        f"each with >= 2 clips of >= {WINDOW} frames")
    protos, queries, labels = [], [], []
    for k, name in enumerate(names):
        embs = [_embed(model, judge_inputs(corpus.clip(cid).dirvec, space=space, mean=mean)) for cid in clips_of[name]]
        protos.append(F.normalize(embs[0].mean(0), dim=-1))
        q = torch.cat(embs[1:])
        queries.append(q)
        labels.append(torch.full((len(q),), k))
    q, lab = torch.cat(queries), torch.cat(labels)
    hit = ((q @ torch.stack(protos).T).argmax(-1) == lab).numpy()
    lab = lab.numpy()
    return {"speakers": len(names), "chance": 1.0 / len(names), "window_acc": float(hit.mean()),
            "windows": int(len(hit)), "per_speaker": {n: float(hit[lab == k].mean()) for k, n in enumerate(names)}}
