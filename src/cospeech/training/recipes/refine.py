"""Recipe: joint refinement of E_φ and the style adapter under the diffusion loss (paper §IV-C).

Model: a :class:`~cospeech.models.PersonalizedModel` whose prior ε_θ is
loaded from a ``prior`` run and frozen (``requires_grad=False``, eval mode:
no dropout), whose zero-initialised adapter makes it *exactly* the prior at
step 0, and whose encoder E_φ comes from the CE warm-up (``encoder`` run),
or is built from scratch (deterministic or VAE; the ablations "joint det.,
scratch" / "joint VAE, scratch").  E_φ and the adapter train together
(``freeze_encoder``: only the adapter, the "frozen CE encoder" ablation,
with E_φ kept in eval mode).

Data: the windows of :data:`SPLITS` -- the prior speakers *and* the
encoder's identities.  The adapter has to map style embeddings of people it
never saw; learned from the 8 prior speakers of the tiny world alone it
maps unseen embeddings many-to-one (the 7 unseen mocap speakers' styles
landed on 4 judge identities, two of them swapped: SRA 28.6 %, and the
wrong-embedding control 43 % *target* rate because the swaps lined up with
the derangement).  With the 48 identities of both splits the same test gave
42.9 % SRA, 0 % wrong-target and 42.9 % owner rate (quest: 50 %, 5.3 %, 50 %).
``refine.val_speakers = k`` leaves k identities of the ``encoder`` split out
(:func:`cospeech.data.holdout.validation_speakers`, recorded in
``extra["val_speakers"]``) so that ``cospeech tune-guidance`` can choose g_s
on people the adapter never saw.

Loss, per target window ``x0: (B, 34, 126)``::

    s   = mean_r E_φ(R_r)                  R: (B, r, 34, 126) reference windows
    t ~ U{0..T−1}, ε ~ N(0, I), x_t = √ᾱ_t x0 + √(1−ᾱ_t) ε
    L   = ‖ε − ε_θ(x_t, t, a; b(s), γ_ℓ(s), β_ℓ(s))‖²  (+ kl_weight · KL for a VAE E_φ)
          (+ λ_v ‖Δx̂0 − Δx0‖², λ_v = refine.velocity_weight, or the prior's diffusion.velocity_weight)

with the whole audio/seed context a replaced by the learned null context on
``cfg.diffusion.null_context_prob`` of the examples and s by the learned
null style s∅ on ``cfg.adapter.null_style_prob`` (independent draws; t, ε,
context drop and style drop come from the loop's generator in that order).
The target is the prior's own: ε above, x0 for a prior trained with
``diffusion.prediction = "x0"`` (:func:`~cospeech.diffusion.diffusion_loss`).

**Reference windows.**  s must *not* be computed from the target window
itself: E_φ would learn to pass the target motion through to the adapter
(the diffusion loss rewards copying) instead of summarising style.
:class:`ReferenceWindowDataset` gives every target window a reference of
``cfg.refine.ref_windows`` (12) consecutive windows, stride 10 -- one
144-frame segment, exactly what enrollment averages over -- cut at a random
frame of a random *other* clip of the same speaker (uniform over all valid
segment starts of those clips, so longer clips weigh more).  Cross-recording
references make s carry what is stable across a person's recordings, which
is what deployment needs (enroll once, generate for any later speech).  A
speaker with a single usable clip falls back to a segment of the same clip
that does not overlap the target window; target windows with no valid
reference at all are left out (counted in the checkpoint's ``extra``).
The reference is drawn afresh at every visit with torch's global RNG
(checkpointed by the loop: exact resume with ``train.num_workers = 0``;
with workers it is deterministic per epoch but a mid-epoch resume draws
other references).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import torch
from torch import nn
from torch.utils.data import Dataset

from ... import checkpoint as ckpt
from ...config import Config
from ...data.holdout import validation_speakers
from ...data.windows import WindowDataset
from ...diffusion import NoiseSchedule, Parameterization, diffusion_loss, schedule_of
from ...errors import UserError
from ...models import PersonalizedModel, build_personalized
from ...models.denoiser import parameterization_of
from ...skeleton import ARM_COLUMNS, DIM, MEAN_DIR_VEC
from ...timebase import motion_windows
from ..loop import DISTILL_KEYS, LossFn, Recipe
from ..state import seed_everything
from .fgd import parse_splits
from .prior import prior_dataset

NAME = "refine"
#: the splits whose identities the adapter learns from: the prior speakers and the encoder's identities
SPLITS = ("prior", "encoder")
#: ``--encoder`` value for a randomly initialised E_φ.
SCRATCH = "scratch"


def _load_kind(path, kind: str, role: str):
    info = ckpt.read_info(path)
    if info.kind != kind:
        raise UserError(f"{info.path}: the {role} must be a {kind!r} checkpoint, this one is {info.kind!r}")
    return info


def with_prior_sections(cfg: Config, prior_cfg: Config) -> Config:
    """``cfg`` with the prior's architecture (``audio``, ``denoiser``), noise schedule
    (``diffusion.steps``, ``beta_start``, ``beta_end``) and objective (``prediction``,
    ``sigma_data``, ``velocity_weight``); guidance and drop rates stay ``cfg``'s."""
    d = prior_cfg.diffusion
    return replace(cfg, audio=prior_cfg.audio, denoiser=prior_cfg.denoiser,
                   diffusion=replace(cfg.diffusion, steps=d.steps, beta_start=d.beta_start, beta_end=d.beta_end,
                                     prediction=d.prediction, sigma_data=d.sigma_data,
                                     velocity_weight=d.velocity_weight))


def refine_config(cfg: Config, *, prior, encoder=SCRATCH, kind: str | None = None,
                  variational: bool | None = None, epochs: int | None = None) -> Config:
    """The config of a refinement run (reads checkpoint headers only).

    Architecture and schedule from ``prior`` (a ``prior`` run); ``style``
    from ``encoder`` (an ``encoder`` run), or for ``encoder="scratch"``
    ``cfg.style`` with ``kind``/``variational`` applied (both are errors with a
    trained encoder, whose own settings rule); ``train.epochs = epochs``
    (default ``cfg.refine.epochs``, paper 20).
    """
    cfg = with_prior_sections(cfg, _load_kind(prior, "prior", "prior").config)
    if str(encoder) == SCRATCH:
        style = replace(cfg.style, **({"kind": kind} if kind is not None else {}),
                        **({"variational": bool(variational)} if variational is not None else {}))
    else:
        if kind is not None or variational is not None:
            raise UserError("--kind/--variational choose a scratch encoder; a trained --encoder keeps its own")
        style = _load_kind(encoder, "encoder", "encoder").config.style
    n = cfg.refine.epochs if epochs is None else int(epochs)
    return replace(cfg, style=style, train=replace(cfg.train, epochs=n))


@dataclass(frozen=True)
class _Plan:
    """Valid reference-segment starts: clip ``cids[k]`` frames ``lo[k] .. lo[k] + count[k] − 1``."""
    cids: tuple[str, ...]
    lo: np.ndarray
    cum: np.ndarray  # cumulative counts, cum[-1] = total

    def draw(self) -> tuple[str, int]:
        u = int(torch.randint(int(self.cum[-1]), ()))
        k = int(np.searchsorted(self.cum, u, side="right"))
        return self.cids[k], int(self.lo[k] + u - (self.cum[k - 1] if k else 0))


def _plan(ranges: list[tuple[str, int, int]]) -> _Plan | None:
    ranges = [(c, lo, hi) for c, lo, hi in ranges if hi >= lo]
    if not ranges:
        return None
    return _Plan(tuple(c for c, _, _ in ranges), np.array([lo for _, lo, _ in ranges], np.int64),
                 np.cumsum([hi - lo + 1 for _, lo, hi in ranges]))


class ReferenceWindowDataset(Dataset):
    """The windows of ``base``, each with a same-speaker style reference (see the module doc).

    Item: ``base``'s item (``motion (34, 126)``, ``seed (4, 126)``, ``audio``,
    ``speaker``, ...) plus ``ref: (ref_windows, 34, 126)`` float32 model-space
    windows (stride ``base.stride``) and ``ref_clip``/``ref_start`` (where
    the reference segment was cut).  ``dropped``: target windows left out
    for lack of a valid reference.
    """

    def __init__(self, base: WindowDataset, *, ref_windows: int = 12) -> None:
        if ref_windows < 1:
            raise UserError(f"refine.ref_windows must be >= 1, got {ref_windows}")
        self.base, self.ref_windows = base, int(ref_windows)
        self.ref_frames = (self.ref_windows - 1) * base.stride + base.window
        corpus, index = base.corpus, base.window_index()
        n_frames = {c: corpus.clip(c).n_frames for c in dict.fromkeys(c for c, _ in index)}
        speaker = {c: corpus.clip(c).speaker for c in n_frames}
        usable: dict[str, list[str]] = {}
        for c in n_frames:
            if n_frames[c] >= self.ref_frames:
                usable.setdefault(speaker[c], []).append(c)
        top = {c: n_frames[c] - self.ref_frames for c in n_frames}  # last valid segment start
        other: dict[str, _Plan | None] = {c: _plan([(o, 0, top[o]) for o in usable.get(speaker[c], []) if o != c])
                                          for c in n_frames}
        self._plans: list[_Plan] = []
        plan_id: dict[str, int] = {}
        keep, plan_of = [], []
        for i, (c, t) in enumerate(index):
            p = other[c]
            if p is not None:
                if c not in plan_id:
                    plan_id[c] = len(self._plans)
                    self._plans.append(p)
                k = plan_id[c]
            else:  # same clip, not overlapping the target frames [t, t + window)
                p = _plan([(c, 0, min(t - self.ref_frames, top[c])), (c, t + base.window, top[c])])
                if p is None:
                    continue
                k = len(self._plans)
                self._plans.append(p)
            keep.append(i)
            plan_of.append(k)
        self._keep = np.asarray(keep, np.int64)
        self._plan_of = np.asarray(plan_of, np.int64)
        self.dropped = len(index) - len(keep)

    def __len__(self) -> int:
        return len(self._keep)

    def window_index(self) -> list[tuple[str, int]]:
        """``(clip id, start frame)`` of every item, in item order."""
        index = self.base.window_index()
        return [index[int(j)] for j in self._keep]

    def window_item(self, i: int) -> dict:
        """Item ``i``'s target window alone (``base``'s item: no reference is drawn)."""
        return self.base[int(self._keep[i])]

    def __getitem__(self, i: int) -> dict:
        item = self.window_item(i)
        cid, start = self._plans[int(self._plan_of[i])].draw()
        seg = np.asarray(self.base.corpus.clip(cid).motion(start, start + self.ref_frames), np.float32)
        ref = motion_windows(seg - MEAN_DIR_VEC, self.base.window, self.base.stride)
        item.update(ref=torch.from_numpy(np.ascontiguousarray(ref, np.float32)), ref_clip=cid, ref_start=start)
        return item


def arm_feature_weight(arm_weight: float) -> torch.Tensor:
    """``(126,)`` loss weights: ``arm_weight`` on the upper-arm and forearm bones (4 bones, 12 floats:
    all a NAO's arms can show), 1 elsewhere, scaled to mean 1 (the loss keeps its size)."""
    w = torch.ones(DIM)
    w[torch.from_numpy(ARM_COLUMNS)] = arm_weight
    return w / w.mean()


def perturb_style(s: torch.Tensor, sigma: float, generator: torch.Generator) -> torch.Tensor:
    """``s: (B, D)`` plus Gaussian noise of std ``sigma`` × RMS of each row (gradients flow through s)."""
    z = torch.randn(s.shape, generator=generator, device=generator.device, dtype=s.dtype).to(s.device)
    return s + sigma * s.detach().pow(2).mean(dim=-1, keepdim=True).sqrt() * z


def refine_loss(schedule: NoiseSchedule, *, null_context_prob: float, null_style_prob: float,
                kl_weight: float = 0.0, freeze_encoder: bool = False,
                param: Parameterization = Parameterization(), velocity_weight: float = 0.0,
                share_refs: bool = False, style_noise: float = 0.0, arm_weight: float = 1.0) -> LossFn:
    """``loss_fn(personalized_model, batch, generator)`` (see the module doc).

    ``batch``: ``motion (B, 34, 126)``, ``seed (B, 4, 126)``, ``audio (B, 36267)``,
    ``ref (B, r, 34, 126)`` (and ``clip``, ``ref_clip`` lists).  Scalars: ``diff``
    (the diffusion MSE), ``null_frac``, ``null_style_frac``, ``ref_sets`` (reference
    segments encoded) and, for a trainable VAE encoder, ``kl``.

    ``share_refs``: target windows of the same clip whose references come from
    another clip (the usual case) all use the first one's reference -- the same
    distribution, one draw -- so E_φ runs on one 12-window segment per target
    clip in the batch instead of one per window (16× less encoder work for
    the tiny world at batch 128).

    ``style_noise``: σ of Gaussian noise added to each s, in units of that
    s's RMS over its D dimensions (drawn after the context/style drops, from
    the same generator).  An identity with few recordings yields nearly one
    s, so without it the adapter sees a few dozen isolated points and has
    to extrapolate between them for a new person.
    """
    for name, p in (("diffusion.null_context_prob", null_context_prob), ("adapter.null_style_prob", null_style_prob)):
        if not 0.0 <= p <= 1.0:
            raise UserError(f"{name} must be in [0, 1], got {p}")
    if arm_weight <= 0 or not math.isfinite(arm_weight):
        raise UserError(f"refine.arm_weight must be a finite number > 0, got {arm_weight}")
    weight = None if arm_weight == 1.0 else arm_feature_weight(arm_weight)
    if style_noise < 0 or not math.isfinite(style_noise):
        raise UserError(f"refine.style_noise must be a finite number >= 0, got {style_noise}")
    if kl_weight < 0 or not math.isfinite(kl_weight):
        raise UserError(f"refine.kl_weight must be a finite number >= 0, got {kl_weight}")

    def loss_fn(model: nn.Module, batch: dict, generator: torch.Generator):
        x0, seed, audio, ref = batch["motion"], batch["seed"], batch["audio"], batch["ref"]
        b, r = ref.shape[:2]
        inverse = None
        if share_refs:
            first: dict[str, int] = {}
            rep = [first.setdefault(c, i) if rc != c else i
                   for i, (c, rc) in enumerate(zip(batch["clip"], batch["ref_clip"]))]
            uniq = sorted(set(rep))
            pos = {k: j for j, k in enumerate(uniq)}
            inverse = torch.tensor([pos[k] for k in rep], device=ref.device)
            ref = ref[torch.tensor(uniq, device=ref.device)]
        n_sets = ref.shape[0]
        flat = ref.reshape(n_sets * r, *ref.shape[2:])
        if freeze_encoder:
            model.encoder.eval()
            with torch.no_grad():
                enc = model.encoder.encode(flat)
        else:
            enc = model.encoder.encode(flat)
        s = enc.s.reshape(n_sets, r, -1).mean(dim=1)  # mean over the reference windows, as at enrollment
        if inverse is not None:
            s = s[inverse]  # (B, 256)
        t = schedule.sample_timesteps(b, generator, device=x0.device)
        noise = torch.randn(x0.shape, generator=generator, device=generator.device, dtype=x0.dtype).to(x0.device)
        drop_ctx = (torch.rand(b, generator=generator, device=generator.device) < null_context_prob).to(x0.device)
        drop_style = (torch.rand(b, generator=generator, device=generator.device) < null_style_prob).to(x0.device)
        if style_noise > 0:
            s = perturb_style(s, style_noise, generator)

        def net_fn(x_t: torch.Tensor, tt: torch.Tensor) -> torch.Tensor:
            return model.denoiser(x_t, tt, style=s, audio=audio, seed=seed, drop_context=drop_ctx,
                                  drop_style=drop_style)

        diff = diffusion_loss(schedule, net_fn, x0, t, noise, param=param, velocity_weight=velocity_weight,
                              feature_weight=weight)
        scalars = {"diff": diff.detach(), "null_frac": drop_ctx.float().mean(),
                   "null_style_frac": drop_style.float().mean(), "ref_sets": torch.tensor(float(n_sets))}
        loss = diff
        if enc.logvar is not None and not freeze_encoder:
            kl = enc.kl.mean()
            loss = loss + kl_weight * kl
            scalars["kl"] = kl.detach()
        return loss, scalars

    return loss_fn


def refine_velocity_weight(cfg: Config) -> float:
    """λ of the refinement's x̂0 frame-difference term: ``refine.velocity_weight``, or the prior's
    ``diffusion.velocity_weight`` when that is None (the objective the adapter then inherits)."""
    v = cfg.refine.velocity_weight
    return cfg.diffusion.velocity_weight if v is None else float(v)


def _check_same(cfg: Config, other: Config, sections: tuple[str, ...], what: str) -> None:
    bad = [s for s in sections if getattr(cfg, s) != getattr(other, s)]
    if bad:
        raise UserError(f"the config's {', '.join(bad)} differ from the {what}'s (build it with refine_config)")


def refine_recipe(cfg: Config, corpus, *, prior, encoder=SCRATCH, freeze_encoder: bool = False,
                  split: str | tuple[str, ...] = SPLITS, domain: str | None = None) -> Recipe:
    """The refinement recipe for ``cfg`` (from :func:`refine_config`) on ``split`` of ``corpus``.

    ``split``: a split name, a comma list or a tuple (default :data:`SPLITS`); ``domain``: only the
    clips of that capture domain (e.g. ``"mocap"``: the paper refines on clean motion capture), targets
    and references alike (default: every domain).

    ``prior``: a ``prior`` checkpoint or run; ``encoder``: an ``encoder``
    checkpoint or run, or ``"scratch"``; ``freeze_encoder``: train the adapter
    only (needs a trained encoder).  The adapter (and a scratch E_φ) are
    initialised from ``cfg.train.seed``.  Checkpoint kind ``"personalized"``;
    ``extra`` records both sources' paths and fingerprints.
    """
    prior_model, pinfo = ckpt.load(prior)
    if pinfo.kind != "prior":
        raise UserError(f"{pinfo.path}: the prior must be a 'prior' checkpoint, this one is {pinfo.kind!r}")
    if not np.array_equal(pinfo.mean_dir_vec, MEAN_DIR_VEC):
        raise UserError(f"{pinfo.path}: the prior was trained with another normaliser (mean_dir_vec)")
    _check_same(cfg, with_prior_sections(cfg, pinfo.config), ("audio", "denoiser", "diffusion"), "prior")
    scratch = str(encoder) == SCRATCH
    if scratch and freeze_encoder:
        raise UserError("--freeze-encoder needs a trained --encoder (a frozen random encoder carries no style)")
    split = parse_splits(split)
    base = prior_dataset(corpus, split=split, domain=domain)
    held_out = validation_speakers(base.corpus, cfg.refine.val_speakers) if cfg.refine.val_speakers else []
    if held_out:
        keep = [sp for sp in base.speakers if sp not in set(held_out)]
        if len(keep) < 2:
            raise UserError(f"refine.val_speakers={cfg.refine.val_speakers} leaves {len(keep)} identities to refine on")
        base = WindowDataset(base.corpus, split=split, domain=domain, speakers=keep, with_audio=True)
    dataset = ReferenceWindowDataset(base, ref_windows=cfg.refine.ref_windows)
    if len(dataset) == 0:
        raise UserError(f"{dataset.base.corpus.path}: no window of split(s) {', '.join(split)} has a same-speaker reference "
                        f"of {dataset.ref_frames} frames")
    seed_everything(cfg.train.seed)
    model: PersonalizedModel = build_personalized(cfg)
    model.denoiser.prior.load_state_dict(prior_model.state_dict())
    einfo = None
    if not scratch:
        classifier, einfo = ckpt.load(encoder)
        if einfo.kind != "encoder":
            raise UserError(f"{einfo.path}: the encoder must be an 'encoder' checkpoint, this one is {einfo.kind!r}")
        _check_same(cfg, einfo.config, ("style",), "encoder")
        model.encoder.load_state_dict(classifier.encoder.state_dict())
    trainable = [k for k, _ in model.named_parameters()
                 if k.startswith("denoiser.adapter.") or (k.startswith("encoder.") and not freeze_encoder)]
    loss_fn = refine_loss(schedule_of(cfg), null_context_prob=cfg.diffusion.null_context_prob,
                          null_style_prob=cfg.adapter.null_style_prob, kl_weight=cfg.refine.kl_weight,
                          freeze_encoder=freeze_encoder, param=parameterization_of(cfg),
                          velocity_weight=refine_velocity_weight(cfg), share_refs=cfg.refine.share_refs,
                          style_noise=cfg.refine.style_noise, arm_weight=cfg.refine.arm_weight)
    extra = {"prior": str(pinfo.path), "prior_fingerprint": pinfo.fingerprint,
             "encoder": SCRATCH if scratch else str(einfo.path),
             "encoder_fingerprint": None if scratch else einfo.fingerprint,
             "freeze_encoder": bool(freeze_encoder), "variational": bool(cfg.style.variational),
             "ref_windows": dataset.ref_windows, "split": list(split), "domain": domain,
             "corpus": str(dataset.base.corpus.path),
             "val_speakers": held_out,
             "windows": len(dataset), "dropped_windows": dataset.dropped}
    return Recipe(name=NAME, kind="personalized", model=model, loss_fn=loss_fn, dataset=dataset,
                  trainable=trainable, extra=extra, ignores=(DISTILL_KEYS,))
