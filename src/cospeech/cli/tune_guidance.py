"""``cospeech tune-guidance``: choose the style-guidance operating point g_s on held-out people.

    cospeech tune-guidance --model runs/refined --data world --fgd runs/fgd \\
        --judge runs/judge --robot-judge runs/judge_robot --out runs/model

The validation people are the corpus's ``val`` split (``mocap`` people held
out of every training split); for a corpus without one, the personalized
run must have been refined with ``refine.val_speakers >= 2`` (those
identities of the held-in ``encoder`` split were left out of refinement).
The ``test`` split is never read.  For each g_s of ``--grid`` (and the prior, g_s = 0) the
validation people's speech is generated ``--seeds`` times and scored; the
paper's rule picks g_s (:mod:`cospeech.eval.operating_point`), and ``--out``
becomes a copy of the run with that g_s as its default
(:mod:`cospeech.eval.tuned_run`), plus ``guidance.json`` and ``guidance.png``.
``--g-a-grid`` chooses the audio guidance g_a with g_s (every pair is tried);
``--scale-tolerance τ`` admits only points whose arm amplitude and speed lie
within ±τ of the validation people's real motion, ``--coupling-floor κ``
only points whose speech-motion correlation is at least κ × theirs, and ``--jitter-ceiling ν`` only
points whose jitter share is at most ν × theirs.
``--also-data`` adds the ``val`` people of other worlds: a point must then
pass every bound in every world, and the rule scores the mean over worlds.
"""

from __future__ import annotations

import sys
from pathlib import Path

from .. import pretrained
from ..errors import UserError
from .common import add_lowpass_arg, add_sampling_args, lowpass_from_args, model_sampling, output_dir, sampling_from_args

DESCRIPTION = ("Choose the style-guidance scale g_s of a personalized run on validation people (the corpus's 'val' "
               "split; else identities that refinement left out, refine.val_speakers), and write a copy of the "
               "run with that g_s as its default.")


def register(subparsers) -> None:
    p = subparsers.add_parser("tune-guidance", help="choose g_s on held-out identities; write the tuned run",
                              description=DESCRIPTION)
    p.add_argument("--model", required=True, metavar="RUN", help="personalized run (refined with val_speakers)")
    p.add_argument("--data", required=True, metavar="CORPUS", help="the corpus the run was refined on")
    p.add_argument("--also-data", action="append", default=[], metavar="CORPUS",
                   help="another corpus (world) whose 'val' people join the choice; repeatable")
    p.add_argument("--fgd", required=True, metavar="FGD_RUN",
                   help="FGD motion-autoencoder run (or a shipped model's name: fgd)")
    p.add_argument("--judge", required=True, metavar="JUDGE_RUN", help="human-space SRA judge run (or: judge)")
    p.add_argument("--robot-judge", metavar="RJUDGE_RUN",
                   help="robot-space SRA judge run, recommended (or: judge_robot)")
    p.add_argument("--out", required=True, metavar="RUN", help="tuned run directory to write (replaced if present)")
    p.add_argument("--grid", default="1,2,3,4,5,6,7", metavar="G,G,...", help="g_s values (default 1..7)")
    p.add_argument("--g-a-grid", default=None, metavar="A,A,...",
                   help="also choose the audio guidance g_a from these values (default: keep the run's g_a)")
    p.add_argument("--scale-tolerance", type=float, default=None, metavar="TAU",
                   help="only points whose arm amplitude and speed are within +-TAU x real's (e.g. 0.25)")
    p.add_argument("--coupling-floor", type=float, default=None, metavar="KAPPA",
                   help="only points whose speech-motion correlation is >= KAPPA x real's (e.g. 0.7)")
    p.add_argument("--jitter-ceiling", type=float, default=None, metavar="NU",
                   help="only points whose jitter share is <= NU x real's (e.g. 2)")
    p.add_argument("--seeds", type=int, default=2, metavar="N", help="generation seeds 0..N-1 (default 2)")
    add_sampling_args(p)
    p.add_argument("--max-eval-seconds", type=float, default=None, metavar="S",
                   help="cap each person's evaluation speech (default: the whole last clip)")
    add_lowpass_arg(p)
    p.add_argument("--quiet", action="store_true", help="no output but errors")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..config import parse_number_list
    from ..eval.operating_point import score_of
    from ..eval.tuning import tune_guidance

    grid = parse_number_list(args.grid, "--grid")
    if any(not g > 0 for g in grid) or len(set(grid)) != len(grid):
        raise UserError(f"--grid: g_s values must be distinct and > 0, got {args.grid}")
    g_a_grid = None if args.g_a_grid is None else parse_number_list(args.g_a_grid, "--g-a-grid")
    if g_a_grid is not None and (any(not a >= 0 for a in g_a_grid) or len(set(g_a_grid)) != len(g_a_grid)):
        raise UserError(f"--g-a-grid: g_a values must be distinct and >= 0, got {args.g_a_grid}")
    if args.scale_tolerance is not None and not args.scale_tolerance > 0:
        raise UserError(f"--scale-tolerance must be > 0, got {args.scale_tolerance}")
    if args.coupling_floor is not None and not args.coupling_floor > 0:
        raise UserError(f"--coupling-floor must be > 0, got {args.coupling_floor}")
    if args.jitter_ceiling is not None and not args.jitter_ceiling > 0:
        raise UserError(f"--jitter-ceiling must be > 0, got {args.jitter_ceiling}")
    if args.seeds < 1:
        raise UserError(f"--seeds must be >= 1, got {args.seeds}")
    sampler, steps, eta = sampling_from_args(args)
    sampler, steps = model_sampling(None, sampler, steps)  # tune-guidance takes personalized runs only
    for flag in ("model", "fgd", "judge", "robot_judge"):  # a run, a checkpoint, or a shipped model's name
        v = getattr(args, flag)
        if v is not None and not Path(v).exists():
            if not pretrained.is_name(v):
                raise UserError(f"--{flag.replace('_', '-')}: no such run or checkpoint: {v}")
            setattr(args, flag, pretrained.resolve(v, f"--{flag.replace('_', '-')}"))
    for d in (args.data, *args.also_data):
        if not Path(d).is_dir():
            raise UserError(f"--{'data' if d is args.data else 'also-data'}: no such corpus directory: {d}")
    out = output_dir(args.out)
    say = (lambda m: None) if args.quiet else (lambda m: print(f"  {m}", file=sys.stderr, flush=True))
    res = tune_guidance(args.model, args.data, out, fgd=args.fgd, judge=args.judge, robot_judge=args.robot_judge,
                        grid=grid, seeds=args.seeds, sampler=sampler, steps=steps, eta=eta,
                        max_eval_seconds=args.max_eval_seconds, g_a_grid=g_a_grid,
                        scale_tolerance=args.scale_tolerance, coupling_floor=args.coupling_floor,
                        jitter_ceiling=args.jitter_ceiling, also_data=args.also_data, say=say,
                        **lowpass_from_args(args))
    if not args.quiet:
        chose_a = f"g_a = {res['g_a']:g} (previous {res['previous_g_a']:g}), " if g_a_grid is not None else ""
        print(f"{out}: {chose_a}g_s = {res['g_s']:g} (rule score {100 * score_of(res['row']):.1f} %; previous g_s "
              f"{res['previous_g_s']:g}), {res['seconds']:.0f} s; curve in {out / 'guidance.png'}")
    return 0
