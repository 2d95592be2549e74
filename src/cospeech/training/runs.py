"""Train one recipe into a run directory: the functions behind ``cospeech train``.

Each ``train_<recipe>`` function takes the base config (preset, file and
``--set`` overrides already applied), the recipe's own choices and the
shared :class:`RunOptions`, builds the :class:`~cospeech.training.Recipe`
and trains it with :func:`~cospeech.training.train`.  ``epochs`` is the
recipe's own epoch count (``train.epochs`` for prior / fgd; the recipe's
``warmup`` / ``refine`` / ``lora`` / judge epochs for the others), None for
the config's.  The CLI (:mod:`cospeech.cli.train`) and the demo pipeline
(:mod:`cospeech.pipeline.demo`) both call these, so a run trained either
way is the same run.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, replace

from ..config import Config
from ..errors import UserError
from .loop import TrainResult, train


@dataclass(frozen=True, kw_only=True)
class RunOptions:
    """Options every recipe shares (the ``cospeech train`` flags of the same names).

    ``max_steps``: stop after that many optimizer steps in total (None: the
    epochs); ``checkpoint_every`` / ``snapshot_every`` / ``log_every``: in
    steps (0 = only at epoch ends / none); ``device``: "auto", "cpu" or
    "cuda"; ``quiet``: no progress bar and no summary.
    """

    resume: bool = False
    device: str = "auto"
    quiet: bool = False
    checkpoint_every: int = 500
    log_every: int = 10
    max_steps: int | None = None
    snapshot_every: int = 0

    def check(self) -> None:
        """UserError for a negative step count or ``log_every`` < 1."""
        for name in ("max_steps", "checkpoint_every", "log_every", "snapshot_every"):
            v = getattr(self, name)
            if v is not None and v < (1 if name == "log_every" else 0):
                raise UserError(f"--{name.replace('_', '-')} must be {'positive' if name == 'log_every' else '>= 0'}")


def train_run(recipe, cfg: Config, out, opts: RunOptions, *, on_step=None) -> TrainResult:
    """Train ``recipe`` into ``out`` with ``opts``; print a one-line summary (stderr) unless quiet."""
    opts.check()
    res = train(recipe, cfg=cfg, run_dir=out, resume=opts.resume, device=opts.device,
                progress=not opts.quiet, checkpoint_every=opts.checkpoint_every, log_every=opts.log_every,
                max_steps=opts.max_steps, on_step=on_step, snapshot_every=opts.snapshot_every)
    if res.model_path is not None and not opts.quiet:
        loss = res.last.get("loss")
        print(f"trained {recipe.name}: {res.steps} steps ({res.steps_this_call} now, "
              f"{res.windows_per_s:.1f} windows/s), "
              f"loss {'-' if loss is None else f'{loss:.4f}'} -> {res.model_path}", file=sys.stderr)
    return res


def with_epochs(cfg: Config, epochs: int | None) -> Config:
    """``cfg`` with ``train.epochs`` replaced (unchanged for None)."""
    return cfg if epochs is None else replace(cfg, train=replace(cfg.train, epochs=epochs))


def train_prior(cfg: Config, data, out, *, split: str = "prior", epochs: int | None = None,
                opts: RunOptions = RunOptions()) -> TrainResult:
    """The audio-conditioned diffusion prior on ``split`` of the corpus ``data`` (kind "prior")."""
    from .recipes.prior import prior_recipe

    cfg = with_epochs(cfg, epochs)
    return train_run(prior_recipe(cfg, data, split=split), cfg, out, opts)


def _last_step(run_dir) -> int:
    from ..checkpoint import read_info
    return int(read_info(run_dir).state.get("step", 0))


def _validate_last(val, data, out, opts: RunOptions, what: str) -> None:
    """Score the held-out windows at the final step too (if not yet), then report the accuracy."""
    if len(data.val) and (val.last is None or val.last["step"] != _last_step(out)):
        val.run(step=_last_step(out), epoch=-1)
    if val.last is not None and not opts.quiet:
        print(f"{what}: accuracy {val.last['val_acc']:.3f} on {val.last['windows']} held-out windows of "
              f"{len(data.speakers)} speakers (chance {1 / len(data.speakers):.3f})", file=sys.stderr)


def train_encoder(cfg: Config, data, out, *, splits=None, kind: str | None = None,
                  variational: bool | None = None, epochs: int | None = None,
                  opts: RunOptions = RunOptions()) -> TrainResult:
    """CE speaker-classification warm-up of E_φ over the speakers of ``splits`` (kind "encoder").

    The accuracy on each speaker's held-out tail is logged per epoch to
    ``out/validation.jsonl`` (and once more at the last step).
    """
    from .recipes.encoder import SPLITS, ValidationLog, encoder_config, encoder_recipe, speaker_windows

    cfg = encoder_config(cfg, kind=kind, variational=variational, epochs=epochs)
    splits = tuple(splits or SPLITS)
    windows = speaker_windows(data, splits=splits, val_fraction=cfg.warmup.val_fraction)
    recipe = encoder_recipe(cfg, splits=splits, data=windows)
    val = ValidationLog(recipe.model, windows.val, out)
    res = train_run(recipe, cfg, out, opts, on_step=val)
    _validate_last(val, windows, out, opts, "validation")
    return res


def train_refine(cfg: Config, data, out, *, prior, encoder, split: str = "prior,encoder",
                 freeze_encoder: bool = False, kind: str | None = None, variational: bool | None = None,
                 epochs: int | None = None, domain: str | None = None, opts: RunOptions = RunOptions()) -> TrainResult:
    """Joint refinement of E_φ and the style adapter, prior frozen (kind "personalized").

    ``prior``: a prior run; ``encoder``: a CE warm-up run or "scratch".
    """
    from .recipes.refine import refine_config, refine_recipe

    cfg = refine_config(cfg, prior=prior, encoder=encoder, kind=kind, variational=variational, epochs=epochs)
    recipe = refine_recipe(cfg, data, prior=prior, encoder=encoder, freeze_encoder=freeze_encoder, split=split,
                           domain=domain)
    return train_run(recipe, cfg, out, opts)


def train_lora(cfg: Config, data, out, *, prior, speaker: str, split: str | None = None,
               rank: int | None = None, epochs: int | None = None,
               opts: RunOptions = RunOptions()) -> TrainResult:
    """The per-user LoRA baseline on ``speaker``'s enrollment motion (kind "lora")."""
    from .recipes.lora import lora_config, lora_recipe

    cfg = lora_config(cfg, prior=prior, rank=rank, epochs=epochs)
    return train_run(lora_recipe(cfg, data, prior=prior, speaker=speaker, split=split), cfg, out, opts)


def train_fgd(cfg: Config, data, out, *, splits=None, epochs: int | None = None,
              opts: RunOptions = RunOptions()) -> TrainResult:
    """The FGD motion autoencoder on real motion of ``splits`` (a comma list or a list; kind "fgd")."""
    from .recipes.fgd import fgd_config, fgd_recipe, parse_splits

    cfg = fgd_config(cfg, epochs=epochs)
    return train_run(fgd_recipe(cfg, data, splits=parse_splits(splits)), cfg, out, opts)


def train_judge(cfg: Config, data, out, *, space: str = "human", kind: str | None = None, splits=None,
                epochs: int | None = None, opts: RunOptions = RunOptions()) -> TrainResult:
    """An SRA judge on the held-in identities, in the ``space`` "human" (dirvecs) or "robot" (NAO angles)."""
    from .recipes.encoder import ValidationLog
    from .recipes.fgd import parse_splits
    from .recipes.judge import SPLITS, judge_config, judge_recipe, judge_windows

    cfg = judge_config(cfg, space=space, kind=kind, epochs=epochs)
    splits = parse_splits(splits) if splits else SPLITS
    windows = judge_windows(data, space=space, splits=splits, val_fraction=cfg.warmup.val_fraction,
                            progress=not opts.quiet)
    recipe = judge_recipe(cfg, space=space, data=windows)
    val = ValidationLog(recipe.model, windows.val, out)
    res = train_run(recipe, cfg, out, opts, on_step=val)
    _validate_last(val, windows, out, opts, f"validation ({space} judge)")
    return res


#: the run log of ``cospeech train distill``: the exact command lines, with start and end times
MANIFEST = "manifest.log"


def _stamp() -> str:
    import datetime
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def _append(path, line: str) -> None:
    with open(path, "a", encoding="utf-8") as f:
        f.write(line.rstrip("\n") + "\n")


def _pool_progress(done: int, total: int) -> None:
    print(f"distill match: teacher DDPM-500 pool {done}/{total}", file=sys.stderr, flush=True)


def distill_stages(dc) -> list[tuple[str, int]]:
    """``[(stage directory, sampler steps)]`` of a distillation: ``("guidance", N0)``, then one
    ``("round_n", n)`` per progressive round (:meth:`~cospeech.config.DistillConfig.rounds`), then
    ``("match_n", n)`` where ``distill.match_steps`` > 0 (the distributional stage)."""
    match = [(f"match_{dc.steps}", dc.steps)] if dc.match_steps > 0 else []
    return [("guidance", dc.start_steps)] + [(f"round_{n}", n) for n in dc.rounds()] + match


def train_distill(cfg: Config, out, *, model, data=None, steps: int | None = None,
                  opts: RunOptions = RunOptions(), command: str | None = None, on_step=None) -> TrainResult:
    """Distil the personalized run ``model`` into ``out`` (kind "distilled"): guidance, then progressive rounds,
    then (``distill.match_steps`` > 0) the distributional stage against the teacher's DDPM-500.

    ``cfg``: its ``distill`` section is used (the architecture, schedule and guidance come from the
    teacher); ``steps``: the final sampler steps (default ``distill.steps``); ``data``: the corpus
    (default: the teacher's, ``extra["corpus"]``).  Stages train into ``out/guidance``,
    ``out/round_16``, ... (each a resumable run of :func:`~cospeech.training.train`; a finished
    stage is skipped on ``--resume``); the last one is written as ``out/model.safetensors``.
    ``opts.max_steps``: the optimizer steps of EVERY stage (default ``distill.guidance_steps`` /
    ``distill.round_steps`` / ``distill.match_steps``).  ``command`` is appended to ``out/manifest.log`` with times.
    ``on_step(stage, step_info)``: after every optimizer step (tests; an exception aborts like a kill).
    Every input is checked (one-line :class:`UserError`) before anything is written.
    """
    import time
    from pathlib import Path

    from .. import checkpoint as ckpt
    from .recipes.distill import SPLITS, distill_dataset, guidance_recipe
    from .recipes.distill_progressive import progressive_recipe
    from .recipes.distill_match import match_batch_size, match_recipe

    opts.check()
    tinfo = ckpt.read_info(model)
    if tinfo.kind != "personalized":
        raise UserError(f"{tinfo.path} is a {tinfo.kind!r} checkpoint; distillation needs a personalized run "
                        "(cospeech train refine)")
    dc = cfg.distill if steps is None else replace(cfg.distill, steps=int(steps))
    dc.rounds(what="--steps")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} exists and is not a directory")
    if not out.parent.is_dir():
        raise UserError(f"output directory does not exist: {out.parent}")
    if out.is_dir() and any(out.iterdir()) and not opts.resume:
        raise UserError(f"{out} already holds a run (pass --resume to continue it, or choose another --out)")
    data = data if data is not None else tinfo.extra.get("corpus")
    if data is None or not Path(data).is_dir():
        raise UserError(f"no corpus {data!r} to distil on (the teacher records none that exists): pass --data CORPUS")
    stage_cfg = replace(tinfo.config, distill=dc, train=replace(tinfo.config.train, lr=dc.lr, epochs=10 ** 6))
    dataset = distill_dataset(data, split=tuple(tinfo.extra.get("split", SPLITS)),
                              exclude=tinfo.extra.get("val_speakers") or (), ref_windows=stage_cfg.refine.ref_windows)
    out.mkdir(exist_ok=True)
    _append(out / MANIFEST, f"[start {_stamp()}] {command or 'train_distill'}")
    t0 = time.perf_counter()
    parent, res, record = None, None, []
    for name, n in distill_stages(dc):
        n_opt = opts.max_steps if opts.max_steps is not None else (
            dc.guidance_steps if name == "guidance" else dc.match_steps if name.startswith("match_") else dc.round_steps)
        run_cfg = stage_cfg
        if parent is None:
            recipe = guidance_recipe(stage_cfg, data, teacher=tinfo.path, dataset=dataset)
        elif name.startswith("match_"):
            recipe = match_recipe(stage_cfg, data, teacher=tinfo.path, parent=parent, steps=n, dataset=dataset,
                                  pool_path=out / f"{name}_pool.safetensors",
                                  progress=None if opts.quiet else _pool_progress)
            run_cfg = replace(stage_cfg, train=replace(stage_cfg.train, batch_size=match_batch_size(dc)))
        else:
            recipe = progressive_recipe(stage_cfg, data, teacher=tinfo.path, parent=parent, n=n, dataset=dataset)
        hook = None if on_step is None else (lambda info, _name=name: on_step(_name, info))
        res = train_run(recipe, run_cfg, out / name, replace(opts, max_steps=n_opt), on_step=hook)
        parent = out / name
        info = ckpt.read_info(parent)
        record.append({"stage": name, "steps": n, "optimizer_steps": res.steps, "fingerprint": info.fingerprint})
    sd, last = ckpt.load_state(parent)
    ckpt.save(out / ckpt.RUN_MODEL, sd, kind="distilled", cfg=last.config, state=last.state,
              extra={**last.extra, "stages": record})
    _append(out / MANIFEST, f"[done  {_stamp()}] {time.perf_counter() - t0:.0f} s this call: "
            + ", ".join(f"{r['stage']} {r['optimizer_steps']} steps" for r in record) + f" -> {out / ckpt.RUN_MODEL}")
    return res


__all__ = ["RunOptions", "train_distill", "distill_stages", "train_encoder", "train_fgd", "train_judge", "train_lora", "train_prior",
           "train_refine", "train_run", "with_epochs"]
