"""``cospeech train RECIPE ...``: train a model into a run directory.

``cospeech train prior --data CORPUS --out RUN [--preset tiny|paper]
[--config F] [--set k=v ...] [--epochs N] [--resume] [--device auto|cpu|cuda]
[--quiet]`` trains the diffusion prior on the corpus split ``prior`` and
writes ``RUN/model.safetensors`` (checkpoint kind ``"prior"``), plus
``state.pt`` (resume), ``scalars.jsonl`` and ``config.json``.  Under
``torchrun --nproc_per_node K`` the same command trains with DDP.

Each recipe is one ``_register_<name>(sub)`` function listed in
:data:`RECIPES`; its handler builds a :class:`~cospeech.training.Recipe`
and calls :func:`run_recipe`, which holds the options every recipe shares.
"""

from __future__ import annotations

import argparse
import sys

from .common import add_config_args, config_from_args


def add_run_args(p: argparse.ArgumentParser) -> None:
    """Options shared by every ``train`` recipe."""
    p.add_argument("--out", required=True, metavar="RUN", help="run directory (created; holds checkpoints and logs)")
    add_config_args(p)
    p.add_argument("--epochs", type=int, default=None, metavar="N", help="override train.epochs")
    p.add_argument("--max-steps", type=int, default=None, metavar="N",
                   help="stop after N optimizer steps in total (smoke tests, benchmarks)")
    p.add_argument("--checkpoint-every", type=int, default=500, metavar="N",
                   help="also checkpoint every N steps (default 500; 0 = only at epoch ends)")
    p.add_argument("--log-every", type=int, default=10, metavar="N", help="steps per scalars.jsonl line (default 10)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    p.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"),
                   help="training device (default: cuda if available, else cpu)")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")


def run_config(args):
    """The config of ``args`` (preset, file, ``--set``) with ``--epochs`` applied last."""
    from dataclasses import replace

    cfg = config_from_args(args)
    return cfg if args.epochs is None else replace(cfg, train=replace(cfg.train, epochs=args.epochs))


def run_recipe(args, recipe, cfg) -> int:
    """Train ``recipe`` with the shared options of ``args``; print a summary on rank 0."""
    from ..errors import UserError
    from ..training import train

    for name in ("max_steps", "checkpoint_every", "log_every"):
        v = getattr(args, name)
        if v is not None and v < (1 if name == "log_every" else 0):
            raise UserError(f"--{name.replace('_', '-')} must be {'positive' if name == 'log_every' else '>= 0'}")
    res = train(recipe, cfg=cfg, run_dir=args.out, resume=args.resume, device=args.device,
                progress=not args.quiet, checkpoint_every=args.checkpoint_every, log_every=args.log_every,
                max_steps=args.max_steps)
    if res.model_path is not None and not args.quiet:
        loss = res.last.get("loss")
        print(f"trained {recipe.name}: {res.steps} steps ({res.steps_this_call} now, "
              f"{res.windows_per_s:.1f} windows/s), "
              f"loss {'-' if loss is None else f'{loss:.4f}'} -> {res.model_path}", file=sys.stderr)
    return 0


# ----------------------------------------------------------------------------- recipes

def _register_prior(sub) -> None:
    p = sub.add_parser("prior", help="the audio-conditioned diffusion prior",
                       description="Train the diffusion prior on the 'prior' split of a corpus "
                                   "(noise prediction, 4 seed frames, 10% null context).")
    p.add_argument("--data", required=True, metavar="CORPUS", help="corpus directory")
    p.add_argument("--split", default="prior", help="corpus split to train on (default: prior)")
    add_run_args(p)
    p.set_defaults(func=cmd_prior)


def cmd_prior(args) -> int:
    from ..training.recipes.prior import prior_recipe

    cfg = run_config(args)
    return run_recipe(args, prior_recipe(cfg, args.data, split=args.split), cfg)


#: One registration function per recipe, in help order.
RECIPES = (_register_prior,)


def register(subparsers) -> None:
    p = subparsers.add_parser("train", help="train models (prior, ...)",
                              description="Train a model into a run directory (resumable; DDP under torchrun).")
    sub = p.add_subparsers(dest="recipe", metavar="RECIPE", parser_class=type(p))
    sub.required = True
    for reg in RECIPES:
        reg(sub)
