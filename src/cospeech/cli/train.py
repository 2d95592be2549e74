"""``cospeech train RECIPE ...``: train a model into a run directory.

``cospeech train prior --data CORPUS --out RUN [--preset tiny|paper]
[--config F] [--set k=v ...] [--epochs N] [--resume] [--device auto|cpu|cuda]
[--quiet]`` trains the diffusion prior on the corpus split ``prior`` and
writes ``RUN/model.safetensors`` (checkpoint kind ``"prior"``), plus
``state.pt`` (resume), ``scalars.jsonl`` and ``config.json``.  Under
``torchrun --nproc_per_node K`` the same command trains with DDP.

``cospeech train encoder --data CORPUS --out RUN [--kind attention|gru|tcn]
[--variational]`` runs the CE speaker-classification warm-up of E_φ over
the identities of the splits ``encoder`` + ``prior`` (kind ``"encoder"``;
validation accuracy per epoch in ``RUN/validation.jsonl``).
``cospeech train refine --prior PRIOR_RUN --encoder ENCODER_RUN|scratch
--data CORPUS --out RUN [--freeze-encoder] [--kind K] [--variational]``
jointly refines E_φ and the style adapter with the prior frozen (kind
``"personalized"``; 20 epochs by default, ``refine.epochs``).
``cospeech train lora --prior PRIOR_RUN --data CORPUS --speaker ID --out RUN
[--rank r]`` trains the per-user LoRA baseline (kind ``"lora"``; 60 epochs,
``lora.epochs``).  For these three, ``--epochs`` overrides the recipe's own
epoch count (``warmup``/``refine``/``lora.epochs``), not ``train.epochs``.
``cospeech train fgd --data CORPUS --out RUN [--split encoder,prior]``
trains the FGD motion autoencoder on real motion (kind ``"fgd"``);
``cospeech train judge --data CORPUS --out RUN [--space human|robot]
[--kind K]`` trains an SRA judge on the held-in identities (kind
``"judge"``).  Both: 30 epochs unless ``--epochs``.

``cospeech train distill --model RUN --out RUN2 [--steps 4] [--data CORPUS]``
distils a personalized run: guidance folded into one forward, then progressive
step distillation (kind ``"distilled"``; stages in ``RUN2/guidance``,
``RUN2/round_N``; command lines and times in ``RUN2/manifest.log``).

Each recipe is one ``_register_<name>(sub)`` function listed in
:data:`RECIPES`; its handler calls the recipe's function in
:mod:`cospeech.training.runs` with the options every recipe shares
(:func:`run_options`).
"""

from __future__ import annotations

import argparse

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
    p.add_argument("--snapshot-every", type=int, default=0, metavar="N",
                   help="keep the model of every N-th step in RUN/snapshots/ for learning curves (default 0 = none)")
    p.add_argument("--log-every", type=int, default=10, metavar="N", help="steps per scalars.jsonl line (default 10)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    p.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"),
                   help="training device (default: cuda if available, else cpu)")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")


def run_options(args):
    """The :class:`~cospeech.training.runs.RunOptions` of the shared flags of ``args``."""
    from ..training.runs import RunOptions

    return RunOptions(resume=args.resume, device=args.device, quiet=args.quiet,
                      checkpoint_every=args.checkpoint_every, log_every=args.log_every,
                      max_steps=args.max_steps, snapshot_every=args.snapshot_every)


# ----------------------------------------------------------------------------- recipes

def _register_prior(sub) -> None:
    p = sub.add_parser("prior", help="the audio-conditioned diffusion prior",
                       description="Train the diffusion prior on the 'prior' split of a corpus "
                                   "(ε-prediction as in the paper, or x0 for the tiny preset: diffusion.prediction; "
                                   "4 seed frames, 10% null context).")
    p.add_argument("--data", required=True, metavar="CORPUS", help="corpus directory")
    p.add_argument("--split", default="prior", help="corpus split to train on (default: prior)")
    add_run_args(p)
    p.set_defaults(func=cmd_prior)


def cmd_prior(args) -> int:
    from ..training.runs import train_prior

    train_prior(config_from_args(args), args.data, args.out, split=args.split, epochs=args.epochs,
                opts=run_options(args))
    return 0


def _add_encoder_choice(p) -> None:
    p.add_argument("--kind", default=None, choices=("attention", "gru", "tcn"),
                   help="style encoder architecture (default: style.kind, attention)")
    p.add_argument("--variational", action="store_true", default=None,
                   help="VAE head (KL weight: warmup.kl_weight / refine.kl_weight)")


def _register_encoder(sub) -> None:
    p = sub.add_parser("encoder", help="CE speaker-classification warm-up of the style encoder",
                       description="Train the style encoder E_phi with a cosine speaker classifier (cross-entropy) "
                                   "over every identity of the given splits; the tail of each speaker's last clip "
                                   "is held out and its accuracy logged per epoch to RUN/validation.jsonl.")
    p.add_argument("--data", required=True, metavar="CORPUS", help="corpus directory")
    p.add_argument("--split", dest="splits", action="append", default=None, metavar="SPLIT",
                   help="corpus split whose speakers are classified (repeatable; default: encoder and prior)")
    _add_encoder_choice(p)
    add_run_args(p)
    p.set_defaults(func=cmd_encoder)


def cmd_encoder(args) -> int:
    from ..training.runs import train_encoder

    train_encoder(config_from_args(args), args.data, args.out, splits=args.splits, kind=args.kind,
                  variational=args.variational, epochs=args.epochs, opts=run_options(args))
    return 0


def _register_refine(sub) -> None:
    p = sub.add_parser("refine", help="joint refinement of style encoder + adapter (prior frozen)",
                       description="Train the style encoder and the zero-initialised style adapter with the "
                                   "diffusion loss on the identities of the 'prior' and 'encoder' splits while "
                                   "every prior weight stays frozen; "
                                   "each window's style comes from another recording of the same speaker.")
    p.add_argument("--prior", required=True, metavar="PRIOR_RUN", help="prior run directory or checkpoint")
    p.add_argument("--encoder", required=True, metavar="ENCODER_RUN",
                   help="CE warm-up run (cospeech train encoder), or 'scratch' for a random encoder")
    p.add_argument("--data", required=True, metavar="CORPUS", help="corpus directory")
    p.add_argument("--split", default="prior,encoder", metavar="SPLIT[,SPLIT]",
                   help="corpus split(s) to train on (default: prior,encoder)")
    p.add_argument("--domain", default=None, metavar="DOMAIN",
                   help="only the clips of this capture domain, e.g. mocap (the paper's clean identities; "
                        "default: every domain)")
    p.add_argument("--freeze-encoder", action="store_true",
                   help="train the adapter only (the 'frozen CE encoder' ablation)")
    _add_encoder_choice(p)
    add_run_args(p)
    p.set_defaults(func=cmd_refine)


def cmd_refine(args) -> int:
    from ..training.runs import train_refine

    train_refine(config_from_args(args), args.data, args.out, prior=args.prior, encoder=args.encoder,
                 split=args.split, freeze_encoder=args.freeze_encoder, kind=args.kind,
                 variational=args.variational, epochs=args.epochs, domain=args.domain, opts=run_options(args))
    return 0


def _register_lora(sub) -> None:
    p = sub.add_parser("lora", help="per-user LoRA baseline on the prior",
                       description="Fine-tune LoRA factors on the prior's attention/MLP layers with the diffusion "
                                   "loss on one person's enrollment motion (the first lora.frames = 144 frames).")
    p.add_argument("--prior", required=True, metavar="PRIOR_RUN", help="prior run directory or checkpoint")
    p.add_argument("--data", required=True, metavar="CORPUS", help="corpus directory")
    p.add_argument("--speaker", required=True, metavar="ID", help="the person (a corpus speaker id)")
    p.add_argument("--split", default=None, help="look for the speaker in this split only (default: any)")
    p.add_argument("--rank", type=int, default=None, metavar="R", help="LoRA rank (default: lora.rank, 8)")
    add_run_args(p)
    p.set_defaults(func=cmd_lora)


def cmd_lora(args) -> int:
    from ..training.runs import train_lora

    train_lora(config_from_args(args), args.data, args.out, prior=args.prior, speaker=args.speaker,
               split=args.split, rank=args.rank, epochs=args.epochs, opts=run_options(args))
    return 0


def _register_fgd(sub) -> None:
    p = sub.add_parser("fgd", help="motion autoencoder for the FGD metric",
                       description="Train the FGD motion autoencoder (34x126 -> 128-D latent, L1 reconstruction) on "
                                   "real motion of the held-in splits (kind 'fgd'; 30 epochs unless --epochs).")
    p.add_argument("--data", required=True, metavar="CORPUS", help="corpus directory")
    p.add_argument("--split", dest="splits", action="append", default=None, metavar="SPLIT[,SPLIT]",
                   help="corpus splits to train on (comma list or repeated; default: encoder,prior)")
    add_run_args(p)
    p.set_defaults(func=cmd_fgd)


def cmd_fgd(args) -> int:
    from ..training.runs import train_fgd

    train_fgd(config_from_args(args), args.data, args.out, splits=args.splits, epochs=args.epochs,
              opts=run_options(args))
    return 0


def _register_judge(sub) -> None:
    p = sub.add_parser("judge", help="SRA judge: speaker classifier on held-in identities (human or robot space)",
                       description="Train an SRA judge (style-encoder architecture + cosine speaker head, its own "
                                   "seed) on the identities of the held-in splits; --space robot trains on the NAO "
                                   "8-joint trajectories retargeted from them (kind 'judge'; 30 epochs unless "
                                   "--epochs; validation accuracy per epoch in RUN/validation.jsonl).")
    p.add_argument("--data", required=True, metavar="CORPUS", help="corpus directory")
    p.add_argument("--space", default="human", choices=("human", "robot"),
                   help="human: 126-D dirvec windows (default); robot: NAO arm angles (8 joints, rad)")
    p.add_argument("--kind", default=None, choices=("attention", "gru", "tcn"),
                   help="encoder architecture (default: style.kind, attention)")
    p.add_argument("--split", dest="splits", action="append", default=None, metavar="SPLIT[,SPLIT]",
                   help="held-in splits whose speakers are classified (default: encoder,prior; 'test' is refused)")
    add_run_args(p)
    p.set_defaults(func=cmd_judge)


def cmd_judge(args) -> int:
    from ..training.runs import train_judge

    train_judge(config_from_args(args), args.data, args.out, space=args.space, kind=args.kind,
                splits=args.splits, epochs=args.epochs, opts=run_options(args))
    return 0


def _register_distill(sub) -> None:
    p = sub.add_parser("distill", help="guidance + step distillation of a personalized run (one forward per step)",
                       description="Distil a personalized run into a student that gives the composite guidance "
                                   "eps0 + g_a(eps1 - eps0) + g_s(eps2 - eps1) in ONE forward (g_a, g_s and the "
                                   "style stay inputs), then halve its deterministic DDIM steps by progressive "
                                   "distillation from distill.start_steps (default 16) to --steps, then train the "
                                   "student's whole 4-step chain on a pool of the teacher's DDPM-500 samples "
                                   "(distill.match_steps; 0 = no such stage).  The result has kind 'distilled' "
                                   "and its default sampler is 'distilled' at that step count.  Without --set the "
                                   "recipe is the shipped student's.  Stages train into RUN/guidance, "
                                   "RUN/round_8, ..., RUN/match_4; the command lines go to RUN/manifest.log.  The "
                                   "training settings (EMA, seed) are the teacher's: --set train.* is refused.")
    p.add_argument("--model", default=None, metavar="RUN",
                   help="the personalized teacher (run or checkpoint; default: the shipped 'model')")
    p.add_argument("--data", default=None, metavar="CORPUS",
                   help="corpus to distil on (default: the teacher's training corpus; the shipped model's is "
                        "'cospeech world make --preset demo --seed 0 --out CORPUS')")
    p.add_argument("--steps", type=int, default=None, metavar="N",
                   help="sampler steps of the result (default distill.steps = 4; distill.start_steps halved "
                        "a whole number of times, or any count below it with a match stage)")
    add_run_args(p)
    p.set_defaults(func=cmd_distill)


def cmd_distill(args) -> int:
    import shlex

    from ..checkpoint import read_info
    from ..errors import UserError
    from ..pretrained import resolve
    from ..training.runs import train_distill

    if args.epochs is not None:
        raise UserError("train distill counts optimizer steps per stage: use --max-steps N or "
                        "--set distill.guidance_steps=N / distill.round_steps=N, not --epochs")
    cfg, model = config_from_args(args), resolve(args.model)
    # the stages train with the teacher's training settings (and distill.lr): refuse a --set train.* that
    # would be silently ignored
    teacher = read_info(model).config.train
    for key in dict.fromkeys(o.split("=", 1)[0].strip() for o in args.overrides or ()):
        name = key.split(".", 1)[1] if key.startswith("train.") else None
        if name is not None and getattr(cfg.train, name) != (cfg.distill.lr if name == "lr" else getattr(teacher, name)):
            used = "distill.lr" if name == "lr" else f"the teacher's {key} = {getattr(teacher, name)}"
            raise UserError(f"train distill trains with the teacher's training settings: --set {key} would be "
                            f"ignored ({used} is used)")
    command = shlex.join(["cospeech", *getattr(args, "argv", [])])
    train_distill(cfg, args.out, model=model, data=args.data, steps=args.steps,
                  opts=run_options(args), command=command)
    return 0


#: One registration function per recipe, in help order.
RECIPES = (_register_prior, _register_encoder, _register_refine, _register_lora, _register_fgd, _register_judge,
           _register_distill)


def register(subparsers) -> None:
    p = subparsers.add_parser("train", help="train models (prior, encoder, refine, lora, fgd, judge, distill)",
                              description="Train a model into a run directory (resumable; DDP under torchrun).")
    sub = p.add_subparsers(dest="recipe", metavar="RECIPE", parser_class=type(p))
    sub.required = True
    for reg in RECIPES:
        reg(sub)
