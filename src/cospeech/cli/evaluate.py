"""``cospeech evaluate``: the paper's evaluation protocol (§V) on any corpus with test speakers.

Writes ``OUT/metrics.json``, ``OUT/report.md``, ``OUT/report.html`` and
``OUT/figures/`` (see :mod:`cospeech.eval.report`).  Models come from flags
or from ``--models-dir DIR`` in the layout of
:meth:`cospeech.eval.protocol.EvalModels.from_dir` (flags win).
"""

from __future__ import annotations

import sys
from pathlib import Path

from ..config import parse_number_list
from ..errors import UserError
from .common import (add_g_s_max_t_arg, add_lowpass_arg, lowpass_from_args, add_sampling_args, add_smooth_arg, g_s_max_t_from_args, model_sampling,
                     output_dir, sampling_from_args, smooth_from_args)


def _mapping(values: list[str] | None, flag: str) -> dict[str, str]:
    """``["tcn=RUN,gru=RUN", "attention=RUN"]`` -> {"tcn": "RUN", ...}; UserError when malformed."""
    out: dict[str, str] = {}
    for item in (x for v in values or [] for x in v.split(",") if x.strip()):
        name, sep, path = item.partition("=")
        name, path = name.strip(), path.strip()
        if not sep or not name or not path:
            raise UserError(f"{flag}: expected NAME=RUN, got {item!r}")
        if name in out:
            raise UserError(f"{flag}: {name} given twice")
        if not Path(path).exists():
            raise UserError(f"{flag} {name}: no such run or checkpoint: {path}")
        out[name] = path
    return out


def register(sub) -> None:
    p = sub.add_parser("evaluate", help="SRA / FGD evaluation and report (paper §V)",
                       description="Evaluate a personalized model on the unseen test speakers of a corpus: "
                                   "chance, real-motion ceiling, frozen prior, wrong style embedding and ours "
                                   "(own-voice and TTS speech), the g_s sweep, NAO robot space, encoder "
                                   "selection and ablations. Writes metrics.json, report.md, report.html, figures/.")
    p.add_argument("--model", metavar="RUN", help="personalized run (ours); without it and --models-dir: the models "
                                                  "shipped with cospeech")
    p.add_argument("--prior", metavar="PRIOR_RUN", help="prior run (default: the frozen prior inside --model)")
    p.add_argument("--fgd", metavar="FGD_RUN", help="FGD motion-autoencoder run")
    p.add_argument("--judge", metavar="JUDGE_RUN", help="human-space SRA judge run")
    p.add_argument("--robot-judge", metavar="RJUDGE_RUN", help="robot-space (NAO 8-joint) SRA judge run")
    p.add_argument("--models-dir", metavar="DIR",
                   help="runs in the layout DIR/{model,prior,fgd,judge,judge_robot,encoder,encoders/NAME,"
                        "ablation/NAME,ablation/lora/SPEAKER}; explicit flags override")
    p.add_argument("--encoders", action="append", metavar="NAME=RUN,...",
                   help="encoder-selection runs, e.g. tcn=RUN,gru=RUN,attention=RUN")
    p.add_argument("--ablation", action="append", metavar="NAME=RUN,...",
                   help="ablation runs: frozen_ce, vae_scratch, det_scratch, ours = personalized runs; "
                        "lora = a directory of per-user LoRA runs named by speaker")
    p.add_argument("--data", required=True, metavar="CORPUS", help="corpus directory with test speakers")
    p.add_argument("--out", required=True, metavar="REPORT", help="report directory (created or updated)")
    p.add_argument("--seeds", type=int, default=5, metavar="N", help="generation seeds 0..N-1 (default 5)")
    p.add_argument("--only", metavar="LIST",
                   help="sections: main,tts,sweep,robot,encoders,ablation (default: main,tts,sweep,robot, "
                        "plus encoders/ablation when their runs are given)")
    add_sampling_args(p)
    add_smooth_arg(p)
    p.add_argument("--gs", type=float, default=None, help="style guidance of ours (default: the model's)")
    p.add_argument("--ga", type=float, default=None, help="audio guidance (default: the model's)")
    add_g_s_max_t_arg(p, "--gs-max-t")
    add_lowpass_arg(p)
    p.add_argument("--sweep", default="4,5,6,7", metavar="G,G,...", help="g_s values of the sweep (default 4,5,6,7)")
    p.add_argument("--split", default="test", help="corpus split of the test speakers (default test)")
    p.add_argument("--primary", default="mocap", help="test set of the TTS/robot/ablation/encoder numbers")
    p.add_argument("--max-eval-seconds", type=float, default=None, metavar="S",
                   help="cap each speaker's evaluation speech (default: all of it)")
    p.add_argument("--tts-sentences", type=int, default=3, metavar="N", help="sentences of TTS speech (default 3)")
    p.add_argument("--device", default="cpu", help="torch device (default cpu)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..eval.protocol import EvalConfig, EvalModels
    from ..eval.report import write_report
    from ..eval.runner import run_evaluation, resolve_sections

    if args.seeds < 1:
        raise UserError(f"--seeds must be >= 1, got {args.seeds}")
    sampler, steps, eta = sampling_from_args(args)
    out = output_dir(args.out)
    if not Path(args.data).is_dir():
        raise UserError(f"--data: no such corpus directory: {args.data}")
    from ..pretrained import is_name

    if args.models_dir:
        models = EvalModels.from_dir(args.models_dir)
    elif args.model is None:
        models = EvalModels.shipped()
    else:
        models = EvalModels()
    for key in ("model", "prior", "fgd", "judge", "robot_judge"):
        val = getattr(args, key)
        if val is not None:
            if not Path(val).exists() and not is_name(val):
                raise UserError(f"--{key.replace('_', '-')}: no such run or checkpoint: {val}")
            setattr(models, key, val)
    models.encoders = {**models.encoders, **_mapping(args.encoders, "--encoders")}
    models.ablation = {**models.ablation, **_mapping(args.ablation, "--ablation")}
    resolve_sections(args.only, models)  # reject unknown sections before any work
    if isinstance(models.model, (str, Path)):  # no --sampler: the run's own (a distilled run's: distilled)
        from ..checkpoint import read_info
        sampler, steps = model_sampling(read_info(models.model), sampler, steps)
    else:
        sampler, steps = model_sampling(None, sampler, steps)
    domains = tuple(dict.fromkeys(("mocap", "quest", args.primary)))
    cfg = EvalConfig(seeds=tuple(range(args.seeds)), sampler=sampler, steps=steps, eta=eta, g_a=args.ga, g_s=args.gs,
                     g_s_max_t=g_s_max_t_from_args(args).get("g_s_max_t", "model"), **smooth_from_args(args),
                     **lowpass_from_args(args),
                     sweep=parse_number_list(args.sweep, "--sweep"), split=args.split, domains=domains, primary=args.primary,
                     max_eval_seconds=args.max_eval_seconds, tts_sentences=args.tts_sentences, device=args.device)
    metrics = run_evaluation(models, args.data, only=args.only, config=cfg, progress=not args.quiet)
    write_report(metrics, out)
    _summary(metrics, out)
    return 0


def _summary(m: dict, out: Path) -> None:
    from ..eval.sra import mean_sd

    P = m["config"]["primary"]
    lines = [f"report: {out / 'report.html'}"]
    main = m.get("main", {}).get(P)
    if main:
        for c in ("prior", "wrong", "ours"):
            mu, sd = mean_sd(main[c]["sra"])
            f, _ = mean_sd(main[c]["fgd"])
            lines.append(f"{P} {c:5s}: SRA {100 * mu:5.1f} ± {100 * sd if sd == sd else 0:4.1f} %  FGD {f:.3g}")
    print("\n".join(lines), file=sys.stdout)
