"""Load a run for generation: the ONE place that turns a checkpoint (and a style) into a generator.

:func:`load_generator` is what every caller uses (``cospeech generate``,
``cospeech robot``, the evaluation's conditions, the benchmarks, the demo,
:class:`cospeech.GesturePipeline`).  It

1. loads the checkpoint (``personalized``, ``prior``, ``lora`` or ``distilled``) or takes an
   in-memory module with its optional :class:`~cospeech.checkpoint.CheckpointInfo`;
   a ``distilled`` run (:mod:`cospeech.models.student`) generates with ONE forward per step
   and defaults to the ``distilled`` sampler at its own step count (``extra["steps"]``); a
   personalized run that ships a student (:func:`cospeech.checkpoint.student_of`: the shipped
   ``model``, or ``RUN/student/``) is loaded as that student when the sampler is the run's own
   (``"model"``, the CLI without ``--sampler``) or ``"distilled"`` (:func:`generation_checkpoint`);
2. refuses a checkpoint trained with its own normaliser (generation
   normalises with the package ``MEAN_DIR_VEC``);
3. fills in the guidance defaults from the checkpoint's ``DiffusionConfig``
   (g_a, g_s, g_s_max_t; without a checkpoint: ``DiffusionConfig()``'s) and
   rebuilds its noise schedule (:func:`cospeech.diffusion.schedule_of`);
4. chooses the network: the personalised denoiser of a
   :class:`~cospeech.models.PersonalizedModel`, or the prior ``Denoiser``
   (a style is then refused);
5. checks a :class:`~cospeech.style.Style` against the model's fingerprint,
   and drops the style when g_s = 0 (ε̂ = ε0 + g_a(ε1 − ε0) + 0·(ε2 − ε1): the
   style branch is not evaluated and the result is exactly the ``style=None`` one: the style's
   jitter is dropped with it);
6. fills in the temporal smoothing of the sampled windows: matched to the person
   (:data:`cospeech.config.MATCH_SMOOTH`: each window's jitter share capped at
   :data:`~cospeech.config.JITTER_MATCH_FACTOR` x the enrolled motion's, the
   :class:`~cospeech.style.Style`'s ``jitter``), or where that is unknown (no style, a raw
   embedding without ``reference_jitter``) the fixed :data:`cospeech.config.DEFAULT_SMOOTH`;
   both chosen on the validation people.

The :class:`Generator` it returns holds the network and the
:class:`~cospeech.generation.WindowGenerator` options; :meth:`Generator.generate`
gives ``(T, 126)`` unit dirvecs at 15 Hz for ``audio: (N,) @ 16 kHz`` and
:meth:`Generator.stream` a :class:`~cospeech.generation.WindowStream`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from ..checkpoint import CheckpointInfo, load
from ..config import (DEFAULT_SMOOTH, JITTER_MATCH_FACTOR, MATCH_SMOOTH, DiffusionConfig, check_g_s_max_t,
                      check_jitter_factor, check_lowpass, check_share, check_smoothing)
from ..diffusion import schedule_of
from ..errors import UserError
from ..models import Denoiser, PersonalizedDenoiser, PersonalizedModel
from ..models.student import DistilledModel, GuidedStudent
from ..skeleton import MEAN_DIR_VEC
from ..style import Style, check_compatible, load_style
from .stream import WindowStream, generate
from .window import WindowGenerator

__all__ = ["Generator", "MODEL", "generation_checkpoint", "load_generator"]

#: ``g_s_max_t=MODEL`` (the default): the checkpoint's ``diffusion.g_s_max_t``.
MODEL = "model"
#: keyword arguments :func:`load_generator` passes on to :class:`~cospeech.generation.WindowGenerator`
OPTIONS = ("sampler", "steps", "seed", "g_a", "g_s", "g_s_max_t", "guidance_lowpass", "schedule", "sampler_options",
           "precision", "compile", "smooth", "reference_jitter", "jitter_factor")


@dataclass(frozen=True)
class Generator:
    """A network ready to generate, with everything fixed by its checkpoint and the caller's overrides.

    ``denoiser``: the :class:`PersonalizedDenoiser` or the prior :class:`Denoiser`;
    ``style``: the (256,) float32 embedding s the guidance uses, or None
    (no style branch: no style given, or g_s = 0); ``source``: the
    :class:`~cospeech.style.Style` given (or None); ``info``: the
    checkpoint's info (None for a bare module); ``options``: the
    :class:`~cospeech.generation.WindowGenerator` keyword arguments
    (``g_a``, ``g_s``, ``g_s_max_t``, ``schedule``, ``sampler``, ``steps``, ...).
    """

    denoiser: Denoiser | PersonalizedDenoiser
    style: np.ndarray | None
    info: CheckpointInfo | None = None
    source: Style | None = None
    options: dict = field(default_factory=dict)

    @property
    def g_a(self) -> float:
        return self.options["g_a"]

    @property
    def g_s(self) -> float:
        return self.options["g_s"]

    @property
    def g_s_max_t(self) -> int | None:
        return self.options["g_s_max_t"]

    def generate(self, audio: Any, **call) -> np.ndarray | tuple[np.ndarray, dict]:
        """``audio: (N,) @ 16 kHz`` -> ``(T, 126)`` unit dirvecs @ 15 Hz, T = floor(N·15/16000).

        ``call``: ``prefix``, ``progress``, ``callback``, ``return_info`` and any
        option (e.g. ``seed``) for this call only; see :func:`cospeech.generation.generate`.
        """
        return generate(self.denoiser, audio, style=self.style, **{**self.options, **call})

    def window_generator(self, **call) -> WindowGenerator:
        """The per-window :class:`~cospeech.generation.WindowGenerator` (what the latency benchmark times)."""
        return WindowGenerator(self.denoiser, style=self.style, **{**self.options, **call})

    def stream(self, **call) -> WindowStream:
        """A fresh :class:`~cospeech.generation.WindowStream` (``prefix``, ``callback``, options for this one)."""
        return WindowStream(self.denoiser, style=self.style, **{**self.options, **call})


def _sampling_defaults(net: Any, info: CheckpointInfo | None, overrides: dict) -> dict:
    """``{"sampler", "steps"}`` when the caller left them to the run.

    A distilled student (kind ``"distilled"``) defaults to the ``distilled`` sampler at the step count
    it was distilled for (``extra["steps"]``); any other run to ``"ddpm"`` when no sampler is given
    (the Python API's default) or to :data:`cospeech.config.DEFAULT_SAMPLER` and its steps for
    ``sampler=MODEL_SAMPLER`` (the CLI without ``--sampler``)."""
    from ..config import DEFAULT_SAMPLER, DEFAULT_STEPS, MODEL_SAMPLER

    distilled = isinstance(net, (DistilledModel, GuidedStudent))
    own = int(info.extra["steps"]) if distilled and info is not None and "steps" in info.extra else (
        DEFAULT_STEPS["distilled"])
    sampler = overrides.get("sampler")
    if distilled and sampler in (None, MODEL_SAMPLER, "distilled"):
        return {"sampler": "distilled", "steps": own if overrides.get("steps") is None else overrides["steps"]}
    if sampler == MODEL_SAMPLER:
        return {"sampler": DEFAULT_SAMPLER,
                "steps": DEFAULT_STEPS[DEFAULT_SAMPLER] if overrides.get("steps") is None else overrides["steps"]}
    if sampler is None:
        return {"sampler": "ddpm", "steps": overrides.get("steps")}
    if sampler == "distilled" and overrides.get("steps") is None:
        return {"steps": own}
    return {}


def generation_checkpoint(run: Any, sampler: str | None) -> Any:
    """What generation loads for ``run`` (a run directory, checkpoint or shipped name) and ``sampler``:
    the student the run ships (:func:`cospeech.checkpoint.student_of`) when ``sampler`` is the run's own
    (:data:`~cospeech.config.MODEL_SAMPLER`) or ``"distilled"``, else ``run`` itself.  A module is
    returned as it is (the caller chose the network)."""
    from ..checkpoint import read_info, student_of
    from ..config import MODEL_SAMPLER

    if not isinstance(run, (str, os.PathLike)) or sampler not in (MODEL_SAMPLER, "distilled"):
        return run
    student = student_of(read_info(run))
    return run if student is None else student


def load_generator(run: Any, style: Any = None, *, info: CheckpointInfo | None = None, device: str = "cpu",
                   kinds: tuple[str, ...] = ("personalized", "prior", "lora", "distilled"), **overrides) -> Generator:
    """Load ``run`` for generation with ``style``; see the module doc for what is decided here.

    ``run``: a run directory or checkpoint path (of one of ``kinds``), or a
    loaded :class:`~cospeech.models.PersonalizedModel` /
    :class:`~cospeech.models.PersonalizedDenoiser` / prior
    :class:`~cospeech.models.Denoiser` (``info``: its checkpoint info, for the
    defaults, the schedule, the normaliser and the fingerprint).  ``style``:
    a :class:`~cospeech.style.Style` or a style-file path (checked against the
    model), a raw (256,) embedding s (not checked), or None.  ``device``:
    where the network runs.

    ``overrides`` (each optional): ``g_a``, ``g_s`` (None = the checkpoint's;
    paper symbols of ε̂ = ε0 + g_a(ε1 − ε0) + g_s(ε2 − ε1)); ``g_s_max_t``
    (the style term's guidance interval: g_s only at timesteps
    t <= g_s_max_t, weight 1 above; None = g_s at every step; :data:`MODEL`
    = the checkpoint's); ``guidance_lowpass`` (σ in frames of the low-pass guidance, 0 = none;
    None or :data:`MODEL` = the checkpoint's ``diffusion.guidance_lowpass``; a distilled student takes
    none); ``sampler`` (default ``"ddpm"``; for a distilled run ``"distilled"``
    at its steps; ``"model"``: the run's own default, see :func:`_sampling_defaults`), ``steps``,
    ``seed``, ``sampler_options``, ``precision``, ``compile``, ``schedule``
    (default: the checkpoint's training schedule), ``smooth`` (each window's temporal smoothing:
    None or :data:`~cospeech.config.MATCH_SMOOTH` = matched to the person where their enrollment
    jitter is known, else the fixed :data:`~cospeech.config.DEFAULT_SMOOTH`; a number = that σ in
    frames for every window, 0 = none), ``reference_jitter`` (the person's enrollment jitter share,
    :func:`cospeech.enrollment.enrollment_jitter`; None = the Style's ``jitter``), ``jitter_factor`` (c of
    the matched cap c x reference; None = :data:`~cospeech.config.JITTER_MATCH_FACTOR`).  A bad value is a
    one-line :class:`UserError`.
    """
    unknown = sorted(set(overrides) - set(OPTIONS))
    if unknown:
        raise TypeError(f"load_generator() got unexpected options {', '.join(unknown)} (known: {', '.join(OPTIONS)})")
    if isinstance(run, (str, os.PathLike)):
        net, info = load(generation_checkpoint(run, overrides.get("sampler")), device=device, kinds=kinds)
    elif isinstance(run, torch.nn.Module):
        net = run
    else:
        raise UserError(f"model must be a run directory, a checkpoint or a module, got {type(run).__name__}")
    where = info.path if info is not None else "this model"
    if info is not None and not np.allclose(info.mean_dir_vec, MEAN_DIR_VEC, atol=1e-6):
        raise UserError(f"{info.path} was trained with its own normaliser mean_dir_vec; generation "
                        "(cospeech.generation) normalises with the package MEAN_DIR_VEC")
    diff = info.config.diffusion if info is not None else DiffusionConfig()

    opts = {"sampler": "ddpm", "steps": None, "seed": 0, "sampler_options": None, "precision": "fp32",
            "compile": False, **overrides, **_sampling_defaults(net, info, overrides)}
    opts["g_a"] = diff.g_a if overrides.get("g_a") is None else float(overrides["g_a"])
    opts["g_s"] = diff.g_s if overrides.get("g_s") is None else float(overrides["g_s"])
    if opts.get("schedule") is None:
        opts["schedule"] = schedule_of(diff)
    max_t = overrides.get("g_s_max_t", MODEL)
    opts["g_s_max_t"] = check_g_s_max_t(diff.g_s_max_t if isinstance(max_t, str) and max_t == MODEL else max_t,
                                        opts["schedule"].steps, "g_s_max_t")
    lp = overrides.get("guidance_lowpass", MODEL)
    student = isinstance(net, (DistilledModel, GuidedStudent))
    opts["guidance_lowpass"] = (0.0 if student else diff.guidance_lowpass) if lp is None or (
        isinstance(lp, str) and lp == MODEL) else check_lowpass(lp, "guidance_lowpass")
    if isinstance(style, (str, os.PathLike)):
        style = load_style(style)
    smooth = MATCH_SMOOTH if overrides.get("smooth") is None else check_smoothing(overrides["smooth"])
    reference = opts.pop("reference_jitter", None)
    factor = opts.pop("jitter_factor", None)
    factor = JITTER_MATCH_FACTOR if factor is None else check_jitter_factor(factor)
    if reference is None and isinstance(style, Style) and opts["g_s"] != 0.0:  # g_s = 0: the style is dropped
        reference = style.jitter
    reference = None if reference is None else check_share(reference, "reference_jitter")
    matched = smooth == MATCH_SMOOTH and reference is not None
    opts["smooth"] = 0.0 if matched else DEFAULT_SMOOTH if smooth == MATCH_SMOOTH else smooth
    opts["jitter_cap"] = min(1.0, factor * reference) if matched else None
    opts["device"] = device

    if isinstance(net, (PersonalizedModel, PersonalizedDenoiser, GuidedStudent)):
        if isinstance(style, Style) and (info is not None or isinstance(net, PersonalizedModel)):
            check_compatible(style, info if info is not None else net)  # (a bare denoiser has no fingerprint)
        denoiser = net.denoiser if isinstance(net, PersonalizedModel) else net
    elif isinstance(net, Denoiser):
        if style is not None:
            raise UserError(f"{where} is a Denoiser without a style encoder/adapter (the prior alone): "
                            "a style needs a personalized model")
        denoiser = net
    else:
        raise UserError(f"model must be a PersonalizedModel or a prior Denoiser, got {type(net).__name__}")
    s = style.embedding if isinstance(style, Style) else style
    if opts["g_s"] == 0.0:
        s = None  # ε̂ = ε0 + g_a(ε1 − ε0) + 0·(ε2 − ε1): the style branch contributes nothing
    return Generator(denoiser=denoiser, style=s, info=info, source=style if isinstance(style, Style) else None,
                     options=opts)
