"""The one training loop every recipe shares (prior, encoder warm-up, refinement, FGD AE, judges).

A :class:`Recipe` says *what* to train: the model, its trainable parameters,
``loss_fn(model, batch, generator) -> (loss, scalars)``, the dataset and the
checkpoint kind of the result.  :func:`train` does the rest:

* Adam (``cfg.train.lr``, ``cfg.train.betas``; with ``cfg.train.cooldown_steps``
  the rate falls linearly to 0 over the run's last steps, :func:`lr_factor`), gradient-norm clipping at
  ``cfg.train.grad_clip`` (0 = off), EMA of the trainable weights when
  ``cfg.train.ema > 0``; parameters not listed as trainable are frozen
  (``requires_grad=False``) for the run.
* data order from :class:`~.sampler.EpochBatchSampler` (per-epoch
  permutation seeded by (seed, epoch)); ``cfg.train.batch_size`` is the
  *global* batch, split evenly over DDP ranks.
* all randomness of the loss (timesteps, noise, condition drop) must come
  from the ``generator`` handed to ``loss_fn`` (a ``torch.Generator`` on the
  training device); dropout uses torch's global RNG.  Both are checkpointed.
* run directory (written by rank 0 only)::

      RUN/config.json        recipe, kind, full config, version, world size (at start)
      RUN/state.pt           resume state (torch.save; atomic)
      RUN/model.safetensors  the model (EMA weights when EMA is on), a cospeech.checkpoint
      RUN/scalars.jsonl      one JSON line per log step
      RUN/snapshots/step_NNNNNNN.safetensors
                             the model at every ``snapshot_every`` steps (learning curves), if asked
      RUN/snapshots/raw/step_NNNNNNN.safetensors
                             with EMA on, the raw weights of the same steps too: the averaged
                             weights lag the raw ones, and either may be the one to ship
      RUN/tensorboard/       event files, only if the tensorboard package is importable

* checkpoints after every ``checkpoint_every`` steps, at each epoch end and
  at the end; both files are replaced atomically, so a kill at any moment
  leaves the previous checkpoint intact.
* **exact resume**: ``state.pt`` holds model, optimizer, EMA, the RNG
  states of every rank (torch CPU/CUDA, numpy, python, loss generator),
  epoch, batch position within the epoch and step.  Resuming rebuilds the
  epoch's permutation, skips the consumed batches and restores every RNG,
  so a killed-and-resumed run ends bit-identical to an uninterrupted one
  (same seed, device, world size and thread count).
* DDP under torchrun: the loss computation is wrapped in one module
  (``model`` + ``loss_fn``) inside ``DistributedDataParallel``, so any use of
  the model in ``loss_fn`` is synchronised.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset

from .. import __version__
from .. import checkpoint as ckpt
from ..config import Config
from ..errors import UserError
from ..io import atomic_write
from . import distributed as D
from .sampler import EpochBatchSampler, derive_seed
from .state import EMA, ScalarLog, capture_rng, restore_rng, seed_everything

STATE_FILE = "state.pt"
CONFIG_FILE = "config.json"
SNAPSHOT_DIR = "snapshots"
#: under SNAPSHOT_DIR: the raw weights of an EMA run's snapshots
RAW_SNAPSHOT_DIR = "raw"
STATE_VERSION = 1
#: Config fields that may differ between a run and its resumption (how long it trains, not what).
RESUMABLE_CHANGES = ("train.epochs", "train.num_workers", "distill.guidance_steps", "distill.round_steps")
#: Keys whose default changed after they were added: a saved config without the key ran at the value it had
#: then (its first default), not at today's.  (The match stage's became the shipped student's recipe.)
FIRST_DEFAULTS = {"distill.match_rollout": False, "distill.match_repel": 1.0, "distill.match_speed": 0.0}

#: ``loss_fn(model, batch, generator) -> (scalar loss tensor, {name: scalar tensor or float})``.
LossFn = Callable[[nn.Module, dict, torch.Generator], tuple[torch.Tensor, dict]]


@dataclass(frozen=True, kw_only=True)
class Recipe:
    """What to train.

    ``name``: recipe name (logged); ``kind``: checkpoint kind of the result
    (:data:`cospeech.checkpoint.BUILDERS`); ``model``: the full model saved
    in the checkpoint; ``trainable``: the parameter names to optimise (None =
    every parameter with ``requires_grad``); ``loss_fn``: see :data:`LossFn`
    (batch tensors are already on the device); ``dataset``: map-style
    dataset of dict items; ``collate_fn``: None = torch's default;
    ``extra``: JSON-able dict stored in the checkpoint (builder arguments);
    ``drop_last``: drop a short final batch each epoch; ``find_unused_parameters``:
    passed to DDP (set it when some trainable parameters get no gradient in a step);
    ``lr_scale``: learning-rate multipliers by parameter-name prefix.
    """

    name: str
    kind: str
    model: nn.Module
    loss_fn: LossFn
    dataset: Dataset
    trainable: Sequence[str] | None = None
    collate_fn: Callable | None = None
    extra: dict = field(default_factory=dict)
    drop_last: bool = False
    find_unused_parameters: bool = False
    #: ``{name prefix: lr multiplier}``: those trainable parameters get ``train.lr`` times it (their own
    #: Adam parameter group, after the rest); the first matching prefix counts
    lr_scale: dict = field(default_factory=dict)
    #: config-key prefixes that may also differ on resume, because this recipe does not read them (e.g. the
    #: guidance stage of a distillation and the later stage's ``distill.match_`` settings)
    ignores: tuple[str, ...] = ()


@dataclass(frozen=True, kw_only=True)
class StepInfo:
    """Handed to ``on_step`` after every optimizer step (after any checkpoint of that step)."""

    step: int
    epoch: int
    batch: int  # batches of ``epoch`` consumed (0 after an epoch ends: epoch already advanced)
    loss: torch.Tensor
    checkpointed: bool


@dataclass(frozen=True, kw_only=True)
class TrainResult:
    """``steps``: optimizer steps in the whole run (incl. before a resume); ``steps_this_call``;
    ``seconds`` and ``windows_per_s`` (items per second, all ranks) of this call's steps;
    ``last``: the last logged scalars; ``model_path``: the checkpoint (None on ranks > 0)."""

    run_dir: Path
    steps: int
    epochs_done: int
    steps_this_call: int
    seconds: float
    windows_per_s: float
    last: dict
    model_path: Path | None


class _LossModule(nn.Module):
    """``model`` + ``loss_fn`` as one module, so DDP sees the whole loss computation as ``forward``."""

    def __init__(self, model: nn.Module, loss_fn: LossFn) -> None:
        super().__init__()
        self.model = model
        self.loss_fn = loss_fn

    def forward(self, batch: dict, generator: torch.Generator):
        return self.loss_fn(self.model, batch, generator)


def _to_device(batch, device: torch.device):
    if isinstance(batch, torch.Tensor):
        return batch.to(device, non_blocking=True)
    if isinstance(batch, dict):
        return {k: _to_device(v, device) for k, v in batch.items()}
    if isinstance(batch, (list, tuple)):
        return type(batch)(_to_device(v, device) for v in batch)
    return batch


def _batch_len(batch) -> int:
    if isinstance(batch, torch.Tensor):
        return int(batch.shape[0]) if batch.ndim else 1
    if isinstance(batch, dict):
        batch = list(batch.values())
    if isinstance(batch, (list, tuple)) and batch:
        return _batch_len(batch[0]) if isinstance(batch[0], (torch.Tensor, dict, list, tuple)) else len(batch)
    return 0


#: The ``distill`` section: every recipe but a student's ignores it on resume (it does not read it).
DISTILL_KEYS = "distill."
#: Checked on its own (:func:`_check_cooldown`): a constant-rate run may branch into a cooldown.
COOLDOWN_KEY = "train.cooldown_steps"


def lr_factor(step: int, total: int, cooldown: int) -> float:
    """The learning-rate multiplier of the update that makes step ``step + 1`` of a ``total``-step run:
    1 before the last ``cooldown`` steps, then ``(total − step) / cooldown`` (1 → 1/cooldown, linear)."""
    if cooldown <= 0 or step < total - cooldown:
        return 1.0
    return max(total - step, 0) / cooldown


def _check_cooldown(saved: dict, cfg: Config, step: int, total: int, state_path: Path,
                    saved_total: int | None = None) -> None:
    """A resume may change ``train.cooldown_steps`` only from 0 (constant rate) and only where the new
    cooldown starts at or after the saved step: then the run is exactly the one trained with it throughout.
    Nor may a run already inside its cooldown change its length (``saved_total``, the steps it was
    going to: its rate would jump back up)."""
    old = int(saved.get("train", {}).get("cooldown_steps", 0))
    new = cfg.train.cooldown_steps
    if old == new:
        if new and saved_total is not None and saved_total != total and step > min(saved_total, total) - new:
            raise UserError(f"{state_path}: the checkpoint at step {step} is inside the run's {new}-step cooldown "
                            f"to step {saved_total}; cannot resume it as a run of {total} steps")
        return
    if old != 0:
        raise UserError(f"{state_path}: the run cools down over its last {old} steps; cannot resume with "
                        f"train.cooldown_steps={new}")
    if step > total - new:
        raise UserError(f"{state_path}: the checkpoint is at step {step}, after the start of a {new}-step cooldown "
                        f"ending at step {total} (start it at step {total - new} or later)")


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        out.update(_flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
    return out


def _check_resumable(saved: dict, cfg: Config, run_dir: Path, ignores: tuple[str, ...] = ()) -> None:
    a, b = (_flat(json.loads(json.dumps(d))) for d in (saved, cfg.to_dict()))  # tuples == lists
    # a config section added to cospeech after the run started (e.g. ``distill``) is not a change, nor
    # is a key added to a section since, where this config leaves it at the default it had when it was
    # added (the run had it so)
    new_sections = {k.split(".")[0] for k in b} - {k.split(".")[0] for k in a}
    defaults = _flat(json.loads(json.dumps(Config().to_dict())))
    a.update({k: v for k, v in b.items() if k not in a and k in defaults
              and v == FIRST_DEFAULTS.get(k, defaults[k])})
    diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k) and k not in RESUMABLE_CHANGES
                  and k.split(".")[0] not in new_sections and not k.startswith(tuple(ignores)))
    if diff:
        raise UserError(f"{run_dir}: cannot resume with a different config ({', '.join(diff[:6])} differ); "
                        "use the run's config or a new --out")


def _param_groups(params: dict[str, nn.Parameter], lr: float, scale: dict) -> list[dict]:
    """Adam groups: every parameter at ``lr``, then one group per prefix of ``scale`` at ``lr`` times it."""
    def group(name: str):
        return next((k for k in scale if name.startswith(k)), None)
    groups = [{"params": [p for k, p in params.items() if group(k) is None], "lr": lr}]
    groups += [{"params": [p for k, p in params.items() if group(k) == pre], "lr": lr * float(f)}
               for pre, f in scale.items()]
    return [g for g in groups if g["params"]]


def _select_trainable(model: nn.Module, names: Sequence[str] | None) -> dict[str, nn.Parameter]:
    named = dict(model.named_parameters())
    if names is None:
        chosen = {k: p for k, p in named.items() if p.requires_grad}
    else:
        unknown = [n for n in names if n not in named]
        if unknown:
            raise ValueError(f"trainable names not in the model: {', '.join(unknown[:5])}")
        chosen = {k: named[k] for k in names}
    if not chosen:
        raise ValueError("the recipe has no trainable parameters")
    for k, p in named.items():
        p.requires_grad_(k in chosen)
    return chosen


def train(recipe: Recipe, *, cfg: Config, run_dir: str | Path, resume: bool = False, device: str | None = None,
          progress: bool = True, checkpoint_every: int = 0, log_every: int = 10, max_steps: int | None = None,
          on_step: Callable[[StepInfo], None] | None = None, snapshot_every: int = 0) -> TrainResult:
    """Train ``recipe`` for ``cfg.train.epochs`` epochs (or ``max_steps`` steps) into ``run_dir``.

    ``resume``: continue the run in ``run_dir`` from its ``state.pt`` (a
    fresh start when there is none); without it an existing run there is an
    error.  ``device``: "auto" (None), "cpu" or "cuda".  ``progress``: tqdm
    bar on stderr (rank 0).  ``checkpoint_every``: also checkpoint every N
    steps (0 = only at epoch ends and at the end).  ``log_every``: steps per
    ``scalars.jsonl`` line (the mean since the previous line, over all ranks;
    also written at every checkpoint, and a non-finite value stops the run
    before it is checkpointed).
    ``max_steps``: stop after this many steps in total (counting steps done
    before a resume).  ``on_step``: called after every step (tests,
    callbacks); an exception from it aborts the run, like a kill.
    ``snapshot_every``: also keep the model of every N-th step as
    ``RUN/snapshots/step_NNNNNNN.safetensors`` (a checkpoint is taken there
    too; 0 = none), for learning curves over training length; with EMA on,
    also the raw weights as ``RUN/snapshots/raw/step_NNNNNNN.safetensors``.
    """
    tc = cfg.train
    if tc.epochs < 0 or tc.batch_size <= 0 or log_every <= 0 or checkpoint_every < 0 or snapshot_every < 0:
        raise UserError("train.epochs must be >= 0, train.batch_size > 0, log_every > 0, checkpoint_every >= 0, "
                        "snapshot_every >= 0")
    info = D.setup(device)
    res = _train(recipe, cfg, Path(run_dir), info, resume, progress, checkpoint_every, log_every, max_steps, on_step,
                 snapshot_every)
    D.teardown(info)  # not after an exception: the other ranks may be inside a collective
    return res


def _train(recipe, cfg, run_dir, info, resume, progress, checkpoint_every, log_every, max_steps, on_step,
           snapshot_every=0):
    tc, dev = cfg.train, info.device
    if tc.batch_size % info.world_size:
        raise UserError(f"train.batch_size {tc.batch_size} is not divisible by the {info.world_size} processes")
    if len(recipe.dataset) == 0:
        raise UserError(f"recipe {recipe.name!r}: the dataset is empty")
    state_path = run_dir / STATE_FILE
    if run_dir.exists() and not run_dir.is_dir():
        raise UserError(f"{run_dir} exists and is not a directory")
    if state_path.exists() and not resume:
        raise UserError(f"{run_dir} already holds a run (pass --resume to continue it, or choose another --out)")
    if info.is_main:
        run_dir.mkdir(parents=True, exist_ok=True)
    D.barrier(info)
    state = torch.load(state_path, map_location="cpu", weights_only=True) if resume and state_path.exists() else None
    if state is not None:
        if state.get("version") != STATE_VERSION or state.get("recipe") != recipe.name:
            raise UserError(f"{state_path}: not a {recipe.name!r} training state of this cospeech")
        _check_resumable(state["config"], cfg, run_dir, (*recipe.ignores, COOLDOWN_KEY))
    elif resume and info.is_main and progress:
        print(f"cospeech: no checkpoint in {run_dir}; starting a new run", file=sys.stderr)

    model = recipe.model.to(dev)
    params = _select_trainable(model, recipe.trainable)
    groups = _param_groups(params, tc.lr, recipe.lr_scale)
    base_lr = [g["lr"] for g in groups]  # before a resume's optimizer state (which holds the last scaled rates)
    opt = torch.optim.Adam(groups, lr=tc.lr, betas=tuple(tc.betas))
    ema = EMA(params, decay=tc.ema) if tc.ema > 0 else None
    gen = torch.Generator(device=dev)
    sampler = EpochBatchSampler(len(recipe.dataset), batch_size=tc.batch_size // info.world_size, seed=tc.seed,
                                rank=info.rank, world_size=info.world_size, drop_last=recipe.drop_last)
    if state is None:
        step, epoch, batch_pos = 0, 0, 0
        seed_everything(derive_seed(tc.seed, "rank", info.rank))
        gen.manual_seed(derive_seed(tc.seed, "loss", info.rank))
        if info.is_main:
            with atomic_write(run_dir / CONFIG_FILE, "w") as f:
                json.dump({"recipe": recipe.name, "kind": recipe.kind, "cospeech_version": __version__,
                           "world_size": info.world_size, "device": str(dev), "config": cfg.to_dict()}, f, indent=2)
    else:
        step, epoch, batch_pos = int(state["step"]), int(state["epoch"]), int(state["batch"])
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        if ema is not None:
            if state.get("ema") is None:
                raise UserError(f"{state_path}: the run had no EMA; cannot resume with train.ema > 0")
            ema.load_state_dict(state["ema"])
        rngs = state["rng"]
        if len(rngs) == info.world_size:
            restore_rng(rngs[info.rank], gen)
        else:  # valid continuation, but not bit-exact
            if info.is_main:
                print(f"cospeech: run was on {len(rngs)} processes, now {info.world_size}: resume is not "
                      "bit-exact", file=sys.stderr)
            seed_everything(derive_seed(tc.seed, "rank", info.rank, "step", step))
            gen.manual_seed(derive_seed(tc.seed, "loss", info.rank, "step", step))
    nb = sampler.batches_per_epoch
    if batch_pos >= nb:  # only after a resume on a different number of processes
        epoch, batch_pos = epoch + 1, 0
    total = tc.epochs * nb if max_steps is None else min(tc.epochs * nb, int(max_steps))
    if state is not None:
        _check_cooldown(state["config"], cfg, step, total, state_path, state.get("total"))

    wrapped: nn.Module = _LossModule(model, recipe.loss_fn)
    if info.distributed:
        from torch.nn.parallel import DistributedDataParallel
        wrapped = DistributedDataParallel(wrapped, device_ids=[dev.index] if dev.type == "cuda" else None,
                                          find_unused_parameters=recipe.find_unused_parameters)
    log = ScalarLog(run_dir, enabled=info.is_main, resume_step=step if state is not None else None)
    bar = None
    if progress and info.is_main:
        from tqdm import tqdm
        bar = tqdm(total=total, initial=step, desc=f"train {recipe.name}", unit="step", file=sys.stderr,
                   dynamic_ncols=True)

    def save() -> None:
        rng = D.gather_to_main(capture_rng(gen), info)
        if info.is_main:
            _write_checkpoint(rng)
        D.barrier(info)  # no rank runs ahead of (or reads) a checkpoint still being written

    def _write_checkpoint(rng: list) -> None:
        pos = {"epoch": epoch, "batch": batch_pos, "step": step}
        with atomic_write(state_path) as f:
            torch.save({"version": STATE_VERSION, "recipe": recipe.name, "config": cfg.to_dict(), **pos,
                        "model": model.state_dict(), "optimizer": opt.state_dict(),
                        "ema": None if ema is None else ema.state_dict(), "rng": rng,
                        "world_size": info.world_size, "total": total}, f)
        weights = ema.averaged_state(model) if ema is not None else model.state_dict()
        meta = dict(kind=recipe.kind, cfg=cfg, state=pos,
                    extra={**recipe.extra, "recipe": recipe.name, "weights": "ema" if ema else "raw"})
        ckpt.save(run_dir / ckpt.RUN_MODEL, weights, **meta)
        if snapshot_every and step % snapshot_every == 0 and step > 0:
            (run_dir / SNAPSHOT_DIR).mkdir(exist_ok=True)
            ckpt.save(run_dir / SNAPSHOT_DIR / f"step_{step:07d}.safetensors", weights, **meta)
            if ema is not None:
                (run_dir / SNAPSHOT_DIR / RAW_SNAPSHOT_DIR).mkdir(exist_ok=True)
                ckpt.save(run_dir / SNAPSHOT_DIR / RAW_SNAPSHOT_DIR / f"step_{step:07d}.safetensors",
                          model.state_dict(), **{**meta, "extra": {**meta["extra"], "weights": "raw"}})

    sums: dict[str, torch.Tensor] = {}
    n_acc, n_items, last, t_start, step0 = 0, 0, {}, time.perf_counter(), step
    model.train()
    try:
        while step < total:
            sampler.set_epoch(epoch, batch_pos)
            loader = DataLoader(recipe.dataset, batch_sampler=sampler, num_workers=tc.num_workers,
                                collate_fn=recipe.collate_fn, pin_memory=dev.type == "cuda",
                                generator=torch.Generator().manual_seed(derive_seed(tc.seed, "loader", epoch)))
            for batch in loader:
                n_items += _batch_len(batch)
                loss, scalars = wrapped(_to_device(batch, dev), gen)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                factor = lr_factor(step, total, tc.cooldown_steps)
                for g, lr0 in zip(opt.param_groups, base_lr):
                    g["lr"] = lr0 * factor
                gnorm = (torch.nn.utils.clip_grad_norm_(list(params.values()), tc.grad_clip)
                         if tc.grad_clip > 0 else None)
                opt.step()
                if ema is not None:
                    ema.update()
                step, batch_pos = step + 1, batch_pos + 1
                rec = {"loss": loss.detach(), **scalars}
                if gnorm is not None:
                    rec["grad_norm"] = gnorm
                for k, v in rec.items():
                    v = torch.as_tensor(v, dtype=torch.float32).detach().to(dev)
                    sums[k] = sums[k] + v if k in sums else v
                n_acc += 1
                if batch_pos == nb:
                    epoch, batch_pos = epoch + 1, 0
                saved = (batch_pos == 0 or step == total or (checkpoint_every > 0 and step % checkpoint_every == 0)
                         or (snapshot_every > 0 and step % snapshot_every == 0))
                if step % log_every == 0 or saved:  # a checkpoint never holds weights of unchecked steps
                    keys = sorted(sums)
                    means = D.all_reduce_mean(torch.stack([sums[k] for k in keys]) / n_acc, info).tolist()
                    last = dict(zip(keys, means))
                    if not all(map(math.isfinite, means)):
                        raise FloatingPointError(f"recipe {recipe.name!r}: non-finite training scalars at step "
                                                 f"{step} ({last}); the last checkpoint is the one before")
                    log.log(step, epoch, {**last, "lr": opt.param_groups[0]["lr"]})
                    sums, n_acc = {}, 0
                    if bar is not None:
                        bar.set_postfix(loss=f"{last['loss']:.4f}", refresh=False)
                if saved:
                    save()
                if bar is not None:
                    bar.update(1)
                if on_step is not None:
                    on_step(StepInfo(step=step, epoch=epoch, batch=batch_pos, loss=loss.detach(),
                                     checkpointed=saved))
                if step >= total:
                    break
    finally:
        log.close()
        if bar is not None:
            bar.close()
    seconds = time.perf_counter() - t_start
    done = step - step0
    if done == 0 and state is None:  # nothing to train (epochs = 0): still leave a loadable model
        save()
    items = n_items * info.world_size  # every rank gets equally many, equally sized batches
    return TrainResult(run_dir=run_dir, steps=step, epochs_done=epoch, steps_this_call=done, seconds=seconds,
                       windows_per_s=items / seconds if seconds > 0 else 0.0, last=last,
                       model_path=run_dir / ckpt.RUN_MODEL if info.is_main else None)
