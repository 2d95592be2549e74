"""Recipe: the distributional stage of a distillation -- the n-step student matched to its teacher's DDPM-500.

Why a third stage (issue #20, docs/shipped/distill/match/README.md): guidance and progressive
distillation (:mod:`.distill`, :mod:`.distill_progressive`) both aim at the teacher's deterministic
DDIM ODE, and the teacher's own ODE does not reproduce its DDPM-500 samples: on the validation people the undistilled teacher
under 16 and 64 deterministic steps moves 1.21-1.22x the arm amplitude of its DDPM-500 and has 0.68-0.74x
its FGD.  A perfect ODE student would miss the two-sided bar by as much.  This stage trains the
n-step student (the last progressive round, frozen copy = its start) on samples of the frozen
teacher's DDPM-500 itself, with a proper scoring rule, so that it learns that sampler's
conditional distribution, not the ODE's map.

The targets are a pool (:func:`build_pool`, made once at the stage's start and kept in its run
directory, so a resumed stage reads it back): ``distill.match_pool`` training windows (audio a,
seed frames, a same-speaker reference whose frozen-E_φ embedding is s), each with scales (g_a, g_s)
drawn as in :func:`.distill.draw_conditions` (``distill.match_default_share`` of them at the run's
own scales) and ONE sample of the frozen teacher's DDPM-500 (500 steps x 3 branches: far too
dear to draw afresh at every step on a CPU).  Per step, for B pool entries:

    z   = the entry's DDPM-500 sample of ε0 + g_a(ε1 − ε0) + g_s(ε2 − ε1)
    y_j = distilled_chain(student, x_T^j),  j = 1..m = ``distill.match_samples``  (n steps, backpropagated)

    L = mean_B [ (1/m) Σ_j ‖φ(y_j) − φ(z)‖ − 1/(2m(m−1)) Σ_{j≠k} ‖φ(y_j) − φ(y_k)‖ ]

the energy score (Gneiting & Raftery 2007), strictly proper: its expectation over z is minimised
only by the student's conditional distribution equal to the teacher's.  The features φ(x)
(:func:`match_features`) are, per bone (``distill.match_space`` "bones", the default), the bone's
trajectory w ⊙ x ``(34, 3)`` and its frame differences λ w ⊙ Δx ``(33, 3)``, and L is the mean of
the 42 bones' scores: each bone's motion distribution is matched.  "window" is one score over the
whole window (φ of 8442 dimensions); on the validation people both gave the same excess amplitude
(docs/shipped/distill/match/README.md).  ``w`` is the square root of the refinement's arm weighting,
λ = ``distill.match_velocity`` × the batch's rms(x)/rms(Δx) of the targets (no gradient), so poses
and velocities count alike at 1 (speed and jitter are bar metrics).
Norms are taken as √(‖·‖² + 1e-8).  Audio and window geometry are the training windows', the seed
frames the teacher's own as it streams (:func:`build_pool`), so seed-frame conditioning and
window-after-window streaming are unchanged.

``distill.match_rollout`` trains on the student's own streams instead (:func:`match_loss`): whole pool
chains, each student sample's window j + 1 seeded with its own window j.  On the validation people it
removed the excess drift of the posture between windows (1.04x the teacher's, against 1.42x without)
but not the excess movement within them (1.26x): docs/shipped/distill/match/README.md, try 6.
``distill.match_repel`` (ρ < 1) weighs the spread term down, a knob against that over-dispersion (try 7).
Optional extra terms, each an energy score with the same ρ and added with its weight (0 = off):
``distill.match_speed`` on each window's per-frame arm speed (:func:`speed_score`), ``distill.match_style``
on each stream's frozen-E_φ style (:func:`style_score`) and ``distill.match_posture`` on each stream's mean
arm pose (:func:`posture_score`).  None gave back the SRA the rounds lose (README, session 13).
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import replace

import torch
from safetensors.torch import load_file, save_file
from torch import nn
from torch.utils.data import Dataset, default_collate

from ... import checkpoint as ckpt
from ...config import Config
from ...diffusion import as_eps_model, composite_guidance, ddpm_sample, distilled_chain, schedule_of
from ...errors import UserError
from ...models import PersonalizedDenoiser
from ...models.denoiser import parameterization_of
from ...models.student import GuidedStudent
from ...skeleton import DIM
from ...timebase import HOP, SEED_FRAMES, WINDOW
from ..loop import LossFn, Recipe
from .distill_scores import (MATCH_SPACES, _score, arm_speed, energy_score, match_features, posture_score,
                             speed_score, style_score)
from .distill import (_teacher, _weight, distilled_extra, draw_conditions, frozen, reference_styles,
                      teacher_branch_fn, teacher_dataset)

MATCH = "distill_match"

__all__ = ["MATCH", "MATCH_SPACES", "energy_score", "match_features", "arm_speed", "speed_score", "style_score",
           "posture_score", "teacher_ddpm", "PoolDataset", "ChainPoolDataset",
           "build_pool", "match_loss", "match_batch_size", "match_recipe"]


def teacher_ddpm(teacher: PersonalizedDenoiser, schedule, param, *, audio: torch.Tensor, seed: torch.Tensor,
                 style: torch.Tensor, null: torch.Tensor, g_a: torch.Tensor, g_s: torch.Tensor,
                 generator: torch.Generator) -> torch.Tensor:
    """One DDPM-500 sample ``(B, 34, 126)`` of the frozen teacher's composite guidance per example (the
    sampler and guidance of generation: :func:`~cospeech.diffusion.ddpm_sample` over
    :func:`~cospeech.diffusion.composite_guidance` of :func:`.distill.teacher_branch_fn`);
    ``x_T`` and the ancestral noise from ``generator``.  ``null: (B,)``: those rows use s∅ (ε2 = ε1)."""
    with torch.no_grad():
        branches = teacher_branch_fn(teacher, audio=audio, seed=seed, style=style, null=null)
        fn = as_eps_model(composite_guidance(branches, g_a, g_s), schedule, param)
        x_T = torch.randn((audio.shape[0], WINDOW, DIM), generator=generator, device=generator.device).to(audio.device)
        return ddpm_sample(fn, schedule, x_T, generator=generator)


class PoolDataset(Dataset):
    """The pool's entries: the training window's item (its ``audio``, ...; no ``ref``) with the pool's
    ``seed (4, 126)`` (the teacher's own frames, as in streaming) plus ``style (256,)``, ``g_a``, ``g_s`` (floats), ``null`` (bool) and ``target (34, 126)``."""

    def __init__(self, base: Dataset, pool: dict) -> None:
        self.base, self.pool = base, pool

    def __len__(self) -> int:
        return int(self.pool["index"].shape[0])

    def __getitem__(self, i: int) -> dict:
        item = self.base.window_item(int(self.pool["index"][i]))
        item.update(seed=self.pool["seed"][i], style=self.pool["style"][i], g_a=self.pool["g_a"][i], g_s=self.pool["g_s"][i],
                    null=self.pool["null"][i], target=self.pool["target"][i])
        return item


class ChainPoolDataset(Dataset):
    """The pool's whole chains (``distill.match_rollout``): chain c = entries c·k .. c·k + k − 1 (:func:`build_pool`'s
    order; a last, partial chain is left out).  An item: the window-0 entry's item (its ``seed``: the
    mean pose; ``style``, ``g_a``, ``g_s``, ``null``) with ``audio`` and ``target`` stacked over the
    chain's k windows: ``(k, ...)`` and ``(k, 34, 126)``."""

    def __init__(self, base: Dataset, pool: dict, k: int) -> None:
        self.entries, self.k = PoolDataset(base, pool), int(k)

    def __len__(self) -> int:
        return len(self.entries) // self.k

    def __getitem__(self, c: int) -> dict:
        if not 0 <= c < len(self):
            raise IndexError(c)
        items = [self.entries[c * self.k + j] for j in range(self.k)]
        first = dict(items[0])
        first["audio"] = torch.stack([torch.as_tensor(it["audio"]) for it in items])
        first["target"] = torch.stack([it["target"] for it in items])
        return first


def _chains(dataset, n: int, k: int, generator: torch.Generator) -> torch.Tensor:
    """``(n, k)`` dataset indices: n chains of k consecutive generation windows (clip frames 0, HOP, ..,
    (k − 1)·HOP) of distinct clips drawn from ``generator`` (clips repeat only when there are fewer than n)."""
    where = {key: i for i, key in enumerate(dataset.window_index())}
    clips = sorted({c for c, t in where if t == 0 and all((c, HOP * j) in where for j in range(k))})
    if not clips:
        raise UserError(f"no clip of the corpus holds {k} consecutive windows ({(k - 1) * HOP + WINDOW} frames)")
    pick = (torch.randperm(len(clips), generator=generator)[:n] if n <= len(clips)
            else torch.randint(len(clips), (n,), generator=generator))
    return torch.tensor([[where[(clips[int(c)], HOP * j)] for j in range(k)] for c in pick])


def build_pool(teacher_model, dataset, dc, *, g_a: float, g_s: float, schedule, param, size: int, seed: int,
               chunk: int = 128, progress: Callable[[int, int], None] | None = None) -> dict:
    """``size`` pool entries (module doc) as a dict of tensors: ``index (P,)`` (into ``dataset``: the
    window's audio), ``seed (P, 4, 126)``, ``style (P, 256)``, ``g_a``, ``g_s (P,)``, ``null (P,)`` bool and
    ``target (P, 34, 126)``.

    The teacher STREAMS, as generation does (:mod:`cospeech.generation.stream`): the entries are chains of
    ``distill.match_chain`` consecutive windows of one clip, window 0 seeded with the mean pose (zeros)
    and window j + 1 with the last frames ``[HOP:]`` of the teacher's window j, each chain with one
    style (its first window's reference) and one (g_a, g_s).  So the student learns the teacher's
    answer to the teacher's own seeds, which is what it meets when it streams (a pool with the data's
    real seed frames was tried first: 1.6x the teacher's amplitude when streaming, against 1.25-1.3x
    with this one; docs/shipped/distill/match/README.md).
    Deterministic in ``seed`` (the clips, the references, the scales and the DDPM noise); ``chunk``
    chains per batched DDPM call; ``progress(done, size)`` after each window of a chunk."""
    k = dc.match_chain
    g = torch.Generator().manual_seed(int(seed))
    n_chains = -(-size // k)
    chains = _chains(dataset, n_chains, k, g)
    dc_pool = replace(dc, default_share=dc.match_default_share)
    out: dict[str, list] = {key: [[] for _ in range(k)] for key in ("seed", "style", "g_a", "g_s", "null", "target")}
    with torch.random.fork_rng(devices=[]):  # the reference segments' draws use torch's global generator
        torch.manual_seed(int(seed))
        done = 0
        for lo in range(0, n_chains, chunk):
            rows = chains[lo:lo + chunk]
            first = default_collate([dataset[int(i)] for i in rows[:, 0]])
            s = reference_styles(teacher_model.encoder, first)
            ga, gs, null = draw_conditions(len(rows), g, dc_pool, g_a, g_s, s.device)
            sd = torch.zeros((len(rows), SEED_FRAMES, DIM), device=s.device)
            for j in range(k):
                audio = first["audio"] if j == 0 else torch.stack([dataset.window_item(int(i))["audio"]
                                                                   for i in rows[:, j]]).to(s.device)
                z = teacher_ddpm(teacher_model.denoiser, schedule, param, audio=audio, seed=sd, style=s, null=null,
                                 g_a=ga, g_s=gs, generator=g)
                for key, v in zip(("seed", "style", "g_a", "g_s", "null", "target"), (sd, s, ga, gs, null, z)):
                    out[key][j].append(v)
                sd = z[:, HOP:]
                done += len(rows)
                if progress is not None:
                    progress(min(done, n_chains * k), n_chains * k)
    # entry order: chain-major (chain c's windows at c·k .. c·k + k − 1), then the first ``size``
    cat = {key: torch.stack([torch.cat(v[j]) for j in range(k)], dim=1).flatten(0, 1) for key, v in out.items()}
    return {"index": chains.flatten()[:size], **{key: v[:size] for key, v in cat.items()}}


def _velocity_factor(dc, z: torch.Tensor) -> torch.Tensor:
    """λ = ``distill.match_velocity`` x rms(z) / rms(Δz) over the targets ``z (..., 34, 126)`` (no gradient)."""
    with torch.no_grad():
        dz = z[..., 1:, :] - z[..., :-1, :]
        return dc.match_velocity * z.pow(2).mean().sqrt() / dz.pow(2).mean().sqrt().clamp_min(1e-8)


def match_loss(student_schedule, n: int, dc, *, param, weight: torch.Tensor | None = None) -> LossFn:
    """``loss_fn(distilled_model, batch, generator)`` of the distributional stage (module doc) on
    :class:`PoolDataset` batches (one window per entry, seeded with the pool's seed), or with
    ``distill.match_rollout`` on :class:`ChainPoolDataset` batches of B chains of k windows.

    Each of the m samples of a chain streams as generation does: window 0 from the chain's pool seed
    (the mean pose), window j + 1 seeded with THAT sample's own window j (frames [HOP:], no gradient:
    the seed is an input, as it is at generation).  L is the mean over the k windows of the energy
    score of window j's m samples at the teacher's window j; a :class:`PoolDataset` batch is the case
    k = 1.  Why the rollout: trained on the teacher's seeds alone, the student met its own seeds first
    when it streamed, and there moved 1.25-1.6x the teacher's amplitude
    (docs/shipped/distill/match/README.md).  Window j of the teacher's chain and window j of a
    student's stream are both draws of that window given the chain's audio, style, scales and window-0
    seed, so the score stays proper for each window's law.  Draws the student's m·B starting noises
    per window.  Scalars: ``attract`` (mean feature distance of the student's samples to the target)
    and ``spread`` (between them)."""
    schedule, m = student_schedule, dc.match_samples

    def loss_fn(model: nn.Module, batch: dict, generator: torch.Generator):
        audio, z = batch["audio"], batch["target"]
        if not dc.match_rollout:  # one window per entry: a chain of k = 1
            audio, z = audio[:, None], z[:, None]
        b, k, dev = z.shape[0], z.shape[1], z.device  # (B, k, ...), (B, k, 34, 126)
        student: GuidedStudent = model.denoiser
        rep = lambda v: v.repeat_interleave(m, dim=0)  # noqa: E731  (example-major: rows i·m .. i·m + m − 1)
        cond = student.condition(rep(batch["style"]), rep(batch["g_a"].float()), rep(batch["g_s"].float()), b * m,
                                 null=rep(batch["null"]))
        lam = _velocity_factor(dc, z)
        sd = rep(batch["seed"])
        losses, attract, spread, speed, ys = [], [], [], [], []
        for j in range(k):
            af = student.encode_audio(rep(audio[:, j]))
            fn = as_eps_model(lambda x, t, af=af, sd=sd: student(x, t, audio_feat=af, seed=sd, cond=cond), schedule,
                              param)
            x_T = torch.randn((b * m, WINDOW, DIM), generator=generator, device=generator.device).to(dev)
            y = distilled_chain(fn, schedule, x_T, steps=n)
            loss, a, sp = _score(y, z[:, j], b, m, weight, lam, dc.match_space, dc.match_repel)
            if dc.match_speed > 0:
                speed.append(speed_score(y, z[:, j], b, m, dc.match_repel))
                loss = loss + dc.match_speed * speed[-1]
            losses.append(loss)
            attract.append(a)
            spread.append(sp)
            ys.append(y)
            sd = y[:, HOP:].detach()
        scalars = {"attract": torch.stack(attract).mean(), "spread": torch.stack(spread).mean()}
        if speed:
            scalars["speed_score"] = torch.stack(speed).mean().detach()
        loss = torch.stack(losses).mean()
        if dc.match_posture > 0:
            po = posture_score(ys, [z[:, j] for j in range(k)], b, m, dc.match_repel)
            scalars["posture_score"] = po.detach()
            loss = loss + dc.match_posture * po
        if dc.match_style > 0:
            st = style_score(model.encoder, ys, [z[:, j] for j in range(k)], b, m, dc.match_repel)
            scalars["style_score"] = st.detach()
            loss = loss + dc.match_style * st
        return loss, scalars

    return loss_fn


def match_batch_size(dc) -> int:
    """Dataset items per optimizer step of the match stage: ``distill.match_batch`` pool entries, i.e.
    ``match_batch / match_chain`` whole chains with ``distill.match_rollout``."""
    return dc.match_batch // dc.match_chain if dc.match_rollout else dc.match_batch


def match_recipe(cfg: Config, corpus, *, teacher, parent, pool_path, steps: int | None = None, dataset=None,
                 progress: Callable[[int, int], None] | None = None) -> Recipe:
    """The distributional stage (kind ``"distilled"``, ``extra["stage"] = "match_n"``): ``parent`` (the
    last progressive round's run, an n'-step student) copied as the student of an n-step chain (``steps``,
    n <= n'; None: n = n'), trained on the pool of the
    frozen personalized ``teacher``'s DDPM-500 samples at ``pool_path`` (built there first if absent:
    :func:`build_pool`, ``distill.match_pool`` entries, seeded by ``train.seed``).  ``cfg``: the
    teacher's config with the run's ``distill`` section; batch ``distill.match_batch`` entries."""
    from pathlib import Path

    tmodel, tinfo = _teacher(teacher)
    prev, pinfo = ckpt.load(parent, kinds=("distilled",))
    if pinfo.extra["teacher_fingerprint"] != tinfo.fingerprint:
        raise UserError(f"{pinfo.path} was distilled from another teacher than {tinfo.path}")
    n = int(pinfo.extra["steps"]) if steps is None else int(steps)
    if not 1 <= n <= int(pinfo.extra["steps"]):
        raise UserError(f"a match stage to {n} steps needs a parent for at least as many; {pinfo.path} is for "
                        f"{pinfo.extra['steps']}")
    if dataset is None:
        dataset = teacher_dataset(cfg, corpus, tinfo)
    schedule, param = schedule_of(cfg), parameterization_of(cfg)
    pool_path = Path(pool_path)
    if pool_path.is_file():
        pool = load_file(str(pool_path))
        if pool["index"].shape[0] != cfg.distill.match_pool:
            raise UserError(f"{pool_path} holds {pool['index'].shape[0]} targets, not distill.match_pool "
                            f"{cfg.distill.match_pool}: remove it or set the pool size it was made with")
    else:
        d = tinfo.config.diffusion
        pool = build_pool(tmodel, dataset, cfg.distill, g_a=d.g_a, g_s=d.g_s, schedule=schedule, param=param,
                          size=cfg.distill.match_pool, seed=cfg.train.seed, progress=progress)
        pool_path.parent.mkdir(parents=True, exist_ok=True)
        tmp = pool_path.with_suffix(".tmp")
        save_file({k: v.contiguous() for k, v in pool.items()}, str(tmp))
        tmp.replace(pool_path)  # never a partial pool
    model = copy.deepcopy(prev)
    model.encoder.requires_grad_(False)
    model.denoiser.requires_grad_(True)
    loss_fn = match_loss(schedule, n, cfg.distill, param=param, weight=_weight(cfg))
    loss_fn.teacher = frozen(tmodel.denoiser)  # type: ignore[attr-defined]  # (tests: frozen, bit-identical)
    trainable = [k for k, _ in model.named_parameters() if k.startswith("denoiser.")]
    extra = distilled_extra(tinfo, steps=n, stage=f"match_{n}", parent=pinfo.fingerprint, dataset=dataset,
                            design=model.denoiser.design)
    extra["pool"] = int(pool["index"].shape[0])
    data = ChainPoolDataset(dataset, pool, cfg.distill.match_chain) if cfg.distill.match_rollout else PoolDataset(dataset, pool)
    return Recipe(name=MATCH, kind="distilled", model=model, loss_fn=loss_fn, dataset=data,
                  trainable=trainable, extra=extra, drop_last=True)
