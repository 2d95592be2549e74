"""``cospeech bench``: latency, real-time factor, training throughput and sampler quality on this machine.

    cospeech bench --json bench.json               # everything (minutes on a laptop CPU)
    cospeech bench --quick                         # tiny model, few repeats: seconds
    cospeech bench --model demo_out --data demo_out/world   # + quality of each sampler vs DDPM-500
    cospeech bench --report bench_out              # + bench.md and figures (latency, quality vs steps)

Prints a table on stdout and, with ``--json``, writes every number
atomically (see :mod:`cospeech.benchmark`).  Progress goes to stderr, one
line per measurement, unless ``--quiet``.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import UserError
from .common import output_path

DESCRIPTION = ("Measure generation latency per window and the real-time factor for each model size and "
               "sampler, retargeting and enrollment times, training throughput of every recipe, and (with "
               "--model and --data) the quality of fast samplers against DDPM-500. Random weights unless "
               "--model is given: latency depends on shapes, not values.")


def register(subparsers) -> None:
    p = subparsers.add_parser("bench", help="benchmarks: latency, real-time factor, throughput, sampler quality",
                              description=DESCRIPTION)
    p.add_argument("--json", metavar="FILE", default=None, help="also write the results as JSON (atomically)")
    p.add_argument("--report", metavar="DIR", default=None,
                   help="also write DIR/bench.md, DIR/bench.json and DIR/figures/ (latency and quality vs steps)")
    p.add_argument("--sizes", default=None, metavar="LIST", help="model presets (default paper,tiny)")
    p.add_argument("--samplers", default=None, metavar="LIST",
                   help="samplers (default ddpm,ddim,dpm_solver_pp; ddpm always runs all 500 steps)")
    p.add_argument("--steps", default=None, metavar="LIST",
                   help="steps of ddim / dpm_solver_pp (default 5,10,20,50)")
    p.add_argument("--precisions", default=None, metavar="LIST",
                   help="denoiser arithmetic: fp32, bf16, int8 (default: fp32 and bf16 where the CPU has bfloat16 units, else fp32)")
    p.add_argument("--backends", default=None, metavar="LIST",
                   help="eager and/or compile (torch.compile; compiles in the warm-up) (default eager)")
    p.add_argument("--repeats", type=int, default=None, metavar="N", help="timed windows per setting (default 20)")
    p.add_argument("--ddpm-repeats", type=int, default=None, metavar="N",
                   help="timed windows for ddpm (default 3)")
    p.add_argument("--warmup", type=int, default=None, metavar="N",
                   help="untimed windows before each setting (default 2; ddpm at most 1)")
    p.add_argument("--threads", type=int, default=None, metavar="N",
                   help="torch intra-op threads (default: all cores)")
    p.add_argument("--train-batch", type=int, default=None, metavar="N",
                   help="windows per training step (default: the preset's train.batch_size, 128)")
    p.add_argument("--train-steps", type=int, default=None, metavar="N", help="timed training steps (default 5)")
    p.add_argument("--recipes", default=None, metavar="LIST",
                   help="training recipes to time (default prior,encoder,refine,lora,fgd,judge,judge_robot; "
                        "'none' skips the training section)")
    p.add_argument("--model", default=None, metavar="RUN_DIR",
                   help="trained runs for the quality section: a models directory (model/, fgd/, judge/, as "
                        "cospeech demo writes) or a personalized run with fgd/ and judge/ beside it")
    p.add_argument("--data", default=None, metavar="CORPUS_DIR", help="corpus with validation people, split val (with --model)")
    p.add_argument("--quality-seconds", type=float, default=None, metavar="S",
                   help="evaluation speech per test speaker in the quality section (default 12)")
    p.add_argument("--quality-seeds", type=int, default=None, metavar="N",
                   help="generation seeds per sampler setting in the quality section (default 1)")
    p.add_argument("--quality-etas", default=None, metavar="LIST",
                   help="DDIM eta values of the quality section (default 0: deterministic; 1: DDPM-like noise)")
    p.add_argument("--quick", action="store_true",
                   help="tiny model only, steps 5,10, 3 repeats (ddpm 1), batch 16: a short smoke run")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.set_defaults(func=run)


def settings_from_args(args):
    """:class:`~cospeech.benchmark.BenchSettings` from the parsed flags (``--quick`` fills unset ones)."""
    from ..benchmark import QUICK, BenchSettings
    from ..benchmark.settings import parse_ints, parse_names

    given = {}
    if args.sizes is not None:
        given["sizes"] = parse_names(args.sizes)
    if args.samplers is not None:
        given["samplers"] = parse_names(args.samplers)
    if args.precisions is not None:
        given["precisions"] = parse_names(args.precisions)
    if args.backends is not None:
        given["backends"] = parse_names(args.backends)
    if args.recipes is not None:
        given["recipes"] = () if args.recipes.strip() == "none" else parse_names(args.recipes)
    if args.steps is not None:
        given["steps"] = parse_ints(args.steps, "--steps")
    if args.quality_etas is not None:
        from ..config import parse_number_list
        given["quality_etas"] = parse_number_list(args.quality_etas, "--quality-etas", float)
    for key in ("repeats", "ddpm_repeats", "warmup", "threads", "train_batch", "train_steps", "quality_seconds",
                "quality_seeds"):
        if getattr(args, key) is not None:
            given[key] = getattr(args, key)
    if args.threads is not None and args.threads < 1:
        raise UserError(f"--threads must be >= 1, got {args.threads}")
    base = dict(QUICK) if args.quick else {}
    base.update(given)
    return BenchSettings(**base, model=Path(args.model) if args.model else None,
                         data=Path(args.data) if args.data else None, quick=args.quick)


def run(args) -> int:
    from ..benchmark import format_table, run_benchmark, stderr_say, write_json

    out = output_path(args.json) if args.json is not None else None
    if out is not None and out.is_dir():
        raise UserError(f"--json {out} is a directory")
    report = Path(args.report) if args.report is not None else None
    if report is not None and (report.exists() and not report.is_dir() or not report.absolute().parent.is_dir()):
        raise UserError(f"--report {report}: not a directory, or its parent does not exist")
    settings = settings_from_args(args)
    result = run_benchmark(settings, say=None if args.quiet else stderr_say)
    print(format_table(result), end="")
    if out is not None:
        write_json(out, result)
        if not args.quiet:
            stderr_say(f"wrote {out}")
    if report is not None:
        from ..benchmark.figures import write_bench_report

        write_bench_report(result, report)
        if not args.quiet:
            stderr_say(f"wrote {report / 'bench.md'} and {report / 'figures'}")
    return 0
