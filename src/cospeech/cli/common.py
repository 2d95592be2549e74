"""Small helpers shared by the subcommand modules."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import UserError


def add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", default=None, help="config preset: tiny (CPU) or paper")
    p.add_argument("--config", default=None,
                   help="a preset name (tiny | paper) or a YAML/JSON config file")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="dotted override, e.g. --set denoiser.width=256 (repeatable)")


def add_sampling_args(p: argparse.ArgumentParser) -> None:
    """``--sampler``, ``--steps`` and ``--eta``, defaulting (None) to :data:`cospeech.config.DEFAULT_SAMPLER`
    and its steps and η; :func:`sampling_from_args` fills them in."""
    from ..config import DEFAULT_ETA, DEFAULT_SAMPLER, DEFAULT_STEPS, SAMPLERS
    p.add_argument("--sampler", choices=SAMPLERS, default=None,
                   help=f"reverse process: ddpm (all training steps, the paper's), ddim, dpm_solver_pp, "
                        f"its stochastic dpm_solver_pp_sde, or distilled (a distilled run's few deterministic "
                        f"steps) (default: the model's -- distilled for a distilled run, and where gestures are "
                        f"generated (generate, robot play) for a run that ships its student, as the shipped model "
                        f"does; else {DEFAULT_SAMPLER})")
    p.add_argument("--steps", type=int, default=None, metavar="N",
                   help=f"denoising steps per window for ddim / dpm_solver_pp / dpm_solver_pp_sde (default "
                        f"{DEFAULT_STEPS['ddim']} / {DEFAULT_STEPS['dpm_solver_pp']} / "
                        f"{DEFAULT_STEPS['dpm_solver_pp_sde']}; ddpm runs its whole schedule; distilled: "
                        f"the run's own)")
    p.add_argument("--eta", type=float, default=None,
                   help=f"ddim only: noise per step, 0 deterministic, 1 = DDPM's ancestral noise "
                        f"(default {DEFAULT_ETA['ddim']:g})")


def add_g_s_max_t_arg(p: argparse.ArgumentParser, *flags: str) -> None:
    """``--g-s-max-t T`` (and ``flags``, aliases): the style term's guidance interval, read by
    :func:`g_s_max_t_from_args`."""
    p.add_argument("--g-s-max-t", *flags, dest="g_s_max_t", default=None, metavar="T",
                   help="apply the style guidance g_s only at denoising timesteps t <= T (0 = least noise; "
                        "weight 1 above T), or 'none' for every step (default: the model's)")


def add_lowpass_arg(p: argparse.ArgumentParser) -> None:
    """``--guidance-lowpass SIGMA``: the low-pass guidance of the teacher (read by :func:`lowpass_from_args`)."""
    p.add_argument("--guidance-lowpass", dest="guidance_lowpass", type=float, default=None, metavar="SIGMA",
                   help="low-pass the guidance's extrapolation terms in time, a Gaussian of SIGMA frames "
                        "(0 = none; default: the model's)")


def lowpass_from_args(args) -> dict:
    """``{}`` (the model's) when ``--guidance-lowpass`` is absent, else ``{"guidance_lowpass": σ}`` (checked)."""
    from ..config import check_lowpass
    v = getattr(args, "guidance_lowpass", None)
    return {} if v is None else {"guidance_lowpass": check_lowpass(v, "--guidance-lowpass")}


def add_smooth_arg(p: argparse.ArgumentParser) -> None:
    """``--smooth match|SIGMA``: each sampled window's temporal smoothing (read by :func:`smooth_from_args`)."""
    from ..config import DEFAULT_SMOOTH
    p.add_argument("--smooth", default=None, metavar="match|SIGMA",
                   help="temporal smoothing of every generated window: 'match' (the default) caps each window's "
                        "jitter at a multiple of the person's enrolled motion's (a style without it, or none: "
                        f"σ {DEFAULT_SMOOTH:g}), or a Gaussian σ in frames (15 Hz) for every window, 0 = none; "
                        "chosen on the validation people")


def smooth_from_args(args) -> dict:
    """``{}`` (the package default) when ``--smooth`` is absent, else ``{"smooth": "match" or σ}`` (checked,
    UserError if bad)."""
    from ..config import check_smoothing
    v = getattr(args, "smooth", None)
    return {} if v is None else {"smooth": check_smoothing(v, "--smooth")}


def g_s_max_t_from_args(args) -> dict:
    """``{}`` (the model's g_s_max_t) when ``--g-s-max-t`` is absent, else ``{"g_s_max_t": None | int}``
    for :func:`cospeech.generation.load_generator`; a non-integer is a one-line UserError (the range is
    checked against the model's schedule when it is loaded)."""
    v = getattr(args, "g_s_max_t", None)
    if v is None:
        return {}
    if v.strip().lower() == "none":
        return {"g_s_max_t": None}
    try:
        return {"g_s_max_t": int(v)}
    except ValueError:
        raise UserError(f"--g-s-max-t must be a timestep index (an integer) or 'none', got {v!r}") from None


def sampling_from_args(args) -> tuple[str, int | None, float]:
    """``(sampler, steps, eta)`` of :func:`add_sampling_args`' flags with the defaults filled in (UserError if bad).

    Without ``--sampler``: ``(MODEL_SAMPLER, --steps or None, 0)``, the run's own default, resolved when
    it is loaded (:func:`cospeech.generation.load_generator`; :func:`model_sampling` from its header)."""
    from ..config import MODEL_SAMPLER, sampling_choice
    if args.sampler is None:
        if args.eta:
            raise UserError("--eta goes with --sampler ddim")
        if args.steps is not None and int(args.steps) < 1:
            raise UserError(f"--steps must be >= 1, got {args.steps}")
        return MODEL_SAMPLER, args.steps, 0.0
    steps, eta = sampling_choice(args.sampler, args.steps, args.eta)
    if args.sampler == "distilled" and args.steps is None:
        steps = None  # the distilled run's own step count
    return args.sampler, steps, eta


def model_sampling(info, sampler: str, steps: int | None) -> tuple[str, int | None]:
    """``(sampler, steps)`` with :data:`~cospeech.config.MODEL_SAMPLER` resolved from a checkpoint header:
    a distilled run's ``distilled`` sampler and ``extra["steps"]``, else the package default."""
    from ..config import DEFAULT_SAMPLER, DEFAULT_STEPS, MODEL_SAMPLER
    distilled = info is not None and info.kind == "distilled"
    if sampler == MODEL_SAMPLER:
        sampler = "distilled" if distilled else DEFAULT_SAMPLER
    if steps is None and sampler != "ddpm":
        steps = int(info.extra["steps"]) if distilled and sampler == "distilled" else DEFAULT_STEPS[sampler]
    return sampler, steps


def config_from_args(args):
    """Preset, then ``--config`` (a preset name or a file), then ``--set`` overrides."""
    from ..config import PRESETS, build_config
    name, file = args.preset, args.config
    if file in PRESETS and not Path(file).exists():
        if name and name != file:
            raise UserError(f"--preset {name} and --config {file} disagree")
        name, file = file, None
    return build_config(preset_name=name, file=file, overrides=args.overrides)


def output_path(path: str, *suffixes: str) -> Path:
    p = Path(path)
    if suffixes and p.suffix.lower() not in suffixes:
        raise UserError(f"{p.name}: output must end in {' or '.join(suffixes)}")
    if not p.parent.exists():
        raise UserError(f"output directory does not exist: {p.parent}")
    return p


def output_dir(path: str, flag: str = "--out") -> Path:
    """A directory to create or update: not an existing file, and its parent must exist."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UserError(f"{flag} {p} exists and is not a directory")
    if not p.parent.is_dir():
        raise UserError(f"output directory does not exist: {p.parent}")
    return p
