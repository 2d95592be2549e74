"""What one ``cospeech bench`` run measures: :class:`BenchSettings`, list parsing and the machine.

Every field is validated in :meth:`BenchSettings.__post_init__`, so a bad
value is a :class:`~cospeech.errors.UserError` before any measurement.
:data:`QUICK` holds the values ``--quick`` uses for settings not given
explicitly (tiny model only, few repeats, small batches: a whole run takes
seconds, for tests and smoke checks).
"""

from __future__ import annotations

import math
import os
import platform
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from ..config import SAMPLERS, parse_number_list
from ..errors import UserError

#: Model sizes (config presets) in default measurement order.
SIZES = ("paper", "tiny")
#: The samplers timed by default: those of cospeech.config.SAMPLERS that run on any model, in its
#: order (ddpm, the paper's 500-step reference, first).  ``distilled`` is left out: it is the sampler
#: of a step-distilled student (``cospeech train distill``); on a teacher's 3-branch guidance it is
#: just deterministic DDIM on the nested grid.
TEACHER_SAMPLERS = tuple(s for s in SAMPLERS if s != "distilled")
#: Sampler steps measured for ddim / dpm_solver_pp by default.
STEPS = (5, 10, 20, 50)
#: Denoiser arithmetic that can be measured (by default fp32, and ``bf16`` where the CPU has bfloat16
#: units; ``int8``, dynamically quantized Linear layers, when asked for).
PRECISIONS = ("fp32", "bf16", "int8")
#: How the denoiser runs: eager PyTorch, or through ``torch.compile`` (compilation in the warm-up windows).
BACKENDS = ("eager", "compile")
#: Training recipes whose throughput is measured.
RECIPES = ("prior", "encoder", "refine", "lora", "fgd", "judge", "judge_robot")

#: Values of ``--quick`` for every setting not given explicitly.
QUICK = {"sizes": ("tiny",), "steps": (5, 10), "precisions": ("fp32",), "repeats": 3, "ddpm_repeats": 1, "warmup": 1,
         "train_batch": 16, "train_steps": 2, "quality_seconds": 4.0}


def _default_threads() -> int:
    return max(1, os.cpu_count() or 1)


@dataclass(frozen=True, kw_only=True)
class BenchSettings:
    """Settings of one benchmark run.

    ``sizes``: config presets (``paper``, ``tiny``) of the latency runs;
    ``samplers`` / ``steps``: the sampler settings (ddpm always runs every
    training step and ignores ``steps``); ``repeats`` / ``ddpm_repeats``:
    timed windows per setting (median reported); ``warmup``: untimed windows
    before them (ddpm: at most 1); ``threads``: torch intra-op threads;
    ``train_batch``: windows per training step (None: the preset's
    ``train.batch_size``); ``train_steps``: timed optimizer steps per recipe
    (after one untimed step); ``recipes``: the recipes of the training
    section (:data:`RECIPES`; empty: no training section); ``model`` / ``data``: a models directory (or
    personalized run) and a corpus for the quality section (both or
    neither); ``quality_seconds``: evaluation speech per test speaker (s);
    ``quality_seeds``: generation seeds per sampler setting; ``quality_etas``:
    DDIM's η values scored in the quality section (0 = deterministic; 1 =
    DDPM's ancestral noise on DDIM's grid).
    """

    sizes: tuple[str, ...] = SIZES
    samplers: tuple[str, ...] = TEACHER_SAMPLERS
    steps: tuple[int, ...] = STEPS
    precisions: tuple[str, ...] | None = None
    backends: tuple[str, ...] = ("eager",)
    repeats: int = 20
    ddpm_repeats: int = 3
    warmup: int = 2
    threads: int = 0  # 0: os.cpu_count()
    train_batch: int | None = None
    train_steps: int = 5
    recipes: tuple[str, ...] = RECIPES
    model: Path | None = None
    data: Path | None = None
    quality_seconds: float = 12.0
    quality_seeds: int = 1
    quality_etas: tuple[float, ...] = (0.0,)
    quick: bool = False

    def __post_init__(self) -> None:
        from ..config import PRESETS
        from ..diffusion import SAMPLERS as KNOWN

        _check_names(self.sizes, tuple(PRESETS), "--sizes", "size")
        _check_names(self.samplers, tuple(KNOWN), "--samplers", "sampler")
        if self.recipes:
            _check_names(self.recipes, RECIPES, "--recipes", "recipe")
        if self.precisions is None:
            from ..generation import bf16_supported
            object.__setattr__(self, "precisions", ("fp32", "bf16") if bf16_supported() else ("fp32",))
        _check_names(self.precisions, PRECISIONS, "--precisions", "precision")
        _check_names(self.backends, BACKENDS, "--backends", "backend")
        if "compile" in self.backends and self.warmup < 1:
            raise UserError("--backends compile needs --warmup >= 1 (the first window compiles)")
        most = min(PRESETS[s].diffusion.steps for s in self.sizes)  # training steps of the schedule
        if not self.steps or any(not 1 <= s <= most for s in self.steps):
            raise UserError(f"--steps must be between 1 and {most}, got {','.join(map(str, self.steps)) or 'none'}")
        for flag, v, low in (("--repeats", self.repeats, 1), ("--ddpm-repeats", self.ddpm_repeats, 1),
                             ("--warmup", self.warmup, 0), ("--threads", self.threads, 0),
                             ("--train-steps", self.train_steps, 1), ("--quality-seeds", self.quality_seeds, 1)):
            if v < low:
                raise UserError(f"{flag} must be >= {low}, got {v}")
        if (not self.quality_etas or len(set(self.quality_etas)) != len(self.quality_etas)
                or any(not (math.isfinite(e) and e >= 0) for e in self.quality_etas)):
            raise UserError(f"--quality-etas must be distinct numbers >= 0, got {','.join(map(str, self.quality_etas))}")
        if self.train_batch is not None and self.train_batch < 2:
            raise UserError(f"--train-batch must be >= 2 (BatchNorm needs 2 windows), got {self.train_batch}")
        if not (math.isfinite(self.quality_seconds) and self.quality_seconds * 15 >= 34):
            raise UserError(f"--quality-seconds must allow one 34-frame window (>= 2.27 s), got {self.quality_seconds}")
        if (self.model is None) != (self.data is None):
            raise UserError("--model and --data go together (the quality section needs both)")
        if self.model is not None and not Path(self.model).exists():
            raise UserError(f"--model: no such run or models directory: {self.model}")
        if self.data is not None and not Path(self.data).is_dir():
            raise UserError(f"--data: no such corpus directory: {self.data}")
        if self.threads == 0:
            object.__setattr__(self, "threads", _default_threads())

    @property
    def settings(self) -> list[tuple[str, int | None, str, str]]:
        """(sampler, steps, precision, backend) measured per size: ddpm once (steps None, fp32 or the
        first precision asked for, eager or the first backend), the others at each ``steps``,
        precision and backend."""
        out: list[tuple[str, int | None, str, str]] = []
        for s in self.samplers:
            if s == "ddpm":
                out.append((s, None, "fp32" if "fp32" in self.precisions else self.precisions[0],
                            "eager" if "eager" in self.backends else self.backends[0]))
            else:
                out += [(s, n, p, b) for b in self.backends for p in self.precisions for n in self.steps]
        return out


def _check_names(names: Sequence[str], known: tuple[str, ...], flag: str, what: str) -> None:
    bad = [n for n in names if n not in known]
    if bad or not names:
        raise UserError(f"{flag}: unknown {what} {', '.join(map(repr, bad)) or '(none given)'} "
                        f"(choose from {', '.join(known)})")
    if len(set(names)) != len(names):
        raise UserError(f"{flag}: a {what} is listed twice")


def parse_names(text: str) -> tuple[str, ...]:
    """``"ddpm, ddim"`` -> ``("ddpm", "ddim")`` (checked later by :class:`BenchSettings`)."""
    return tuple(s.strip() for s in text.split(",") if s.strip())


def parse_ints(text: str, flag: str) -> tuple[int, ...]:
    """``"5,10,20"`` -> ``(5, 10, 20)``; UserError for anything but integers."""
    return parse_number_list(text, flag, int)


def cpu_name() -> str:
    """The CPU model name (``/proc/cpuinfo`` on Linux, else :func:`platform.processor`)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def machine_info() -> dict:
    """``{"cpu", "cores", "threads", "torch", "python", "platform", "load_avg"}`` of this process now.

    ``threads``: torch intra-op threads in use; ``load_avg``: the 1-minute
    load average when the run started (None where unavailable): a loaded
    machine gives slower, noisier numbers.
    """
    import torch

    try:
        load = round(os.getloadavg()[0], 2)
    except (AttributeError, OSError):
        load = None
    return {"cpu": cpu_name(), "cores": os.cpu_count() or 1, "threads": torch.get_num_threads(),
            "torch": torch.__version__, "python": sys.version.split()[0], "platform": platform.platform(),
            "load_avg": load}
