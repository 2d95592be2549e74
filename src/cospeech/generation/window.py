"""One window: guidance set-up, conditions and the sampler call (paper §IV-C).

:class:`WindowGenerator` holds everything fixed for one generation call (the
model, its guidance branches, the style modulation computed once, sampler and
schedule) and :meth:`WindowGenerator.window` samples one 34-frame window from
its 36,267 audio samples and its 4-frame seed.  Window geometry:
:data:`HOP` = 30 frames between window starts.
"""

from __future__ import annotations

import copy
import inspect
import math
import time
import weakref
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from .. import FPS, SAMPLE_RATE
from ..config import (MATCH_SMOOTH_GRID, DiffusionConfig, check_g_s_max_t, check_lowpass, check_share,
                      check_smooth)
from ..diffusion import SAMPLERS, BranchFn, NoiseSchedule, as_eps_model, composite_guidance, sample, schedule_of
from ..diffusion.schedule import EpsModel
from ..errors import UserError
from ..models import Denoiser, PersonalizedDenoiser
from ..models.student import GuidedStudent
from ..skeleton import DIM, normalize, normalize_vectors
from ..timebase import HOP, SEED_FRAMES, WINDOW
from .smoothing import matched_smooth_window, smooth_window

__all__ = ["HOP", "PRECISIONS", "WindowInfo", "WindowGenerator", "bf16_supported", "n_frames_for", "n_windows_for",
           "resolve_precision", "smooth_window"]

#: arithmetic of the denoiser's forwards: ``fp32`` (the trained weights as they are), ``bf16`` (a
#: bfloat16 copy of the prior's weights) or ``int8`` (a copy whose Linear layers are dynamically
#: quantized: int8 weights, activations quantized per call, CPU only); the sampler's own arithmetic
#: stays float32.
PRECISIONS = ("fp32", "bf16", "int8")



def _check_cap(cap: Any, grid: Sequence[float], smooth: float) -> tuple[float | None, tuple[float, ...]]:
    """The matched smoothing's cap and grid, checked (one-line UserErrors)."""
    grid = tuple(check_smooth(g, "smooth_grid") for g in grid)
    if not grid or list(grid) != sorted(set(grid)):
        raise UserError(f"smooth_grid must be ascending σ values without repeats, got {grid}")
    if cap is None:
        return None, grid
    cap = check_share(cap, "jitter_cap")
    if smooth:
        raise UserError("give a fixed smoothing σ or a jitter_cap (matched smoothing), not both")
    return cap, grid


def n_frames_for(n_samples: int) -> int:
    """Motion frames (15 Hz) for ``n_samples`` of 16 kHz audio: ``floor(n · 15 / 16000)``."""
    return int(n_samples) * FPS // SAMPLE_RATE


def n_windows_for(n_frames: int) -> int:
    """Windows needed to cover ``n_frames`` (at least one): 34 frames, then 30 per window."""
    return 1 if n_frames <= WINDOW else 1 + math.ceil((n_frames - WINDOW) / HOP)


@dataclass(frozen=True)
class WindowInfo:
    """What one window did (passed to ``callback``).

    ``seed``: the (4, 126) model-space seed it was conditioned on;
    ``window``: its raw (34, 126) model-space sampler output, before
    blending; ``seconds``: wall time (audio encoding + sampling);
    ``forwards``: batched denoiser calls (= the sampler's steps);
    ``smooth``: the σ (frames) its temporal smoothing used (matched smoothing: this window's).
    """

    index: int
    start_frame: int
    seed: np.ndarray
    window: np.ndarray
    seconds: float
    forwards: int
    smooth: float = 0.0


#: CPU flags of native bfloat16 arithmetic (Linux ``/proc/cpuinfo`` names)
BF16_FLAGS = ("avx512_bf16", "amx_bf16")


def cpu_flags(path: str = "/proc/cpuinfo") -> set[str]:
    """The CPU's feature flags (empty where the platform does not list them)."""
    try:
        with open(path) as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def bf16_supported(flags: set[str] | None = None) -> bool:
    """Whether this CPU has native bfloat16 units (AVX512-BF16 or AMX), the only place ``bf16`` pays.

    Decided from the CPU flags, not from oneDNN: ``torch.ops.mkldnn._is_mkldnn_bf16_supported()``
    also says True on AVX-512 CPUs without them, where bf16 ran 2.4-3.2x *slower* than fp32.
    """
    return bool(set(BF16_FLAGS) & (cpu_flags() if flags is None else set(flags)))


def resolve_precision(precision: str) -> str:
    """``"auto"`` -> ``"bf16"`` where :func:`bf16_supported`, else ``"fp32"``; other values unchanged."""
    if precision == "auto":
        return "bf16" if bf16_supported() else "fp32"
    if precision not in PRECISIONS:
        raise UserError(f"unknown precision {precision!r} (choose from auto, {', '.join(PRECISIONS)})")
    return precision


#: prior -> {(precision, compiled, device): (weights version, network)}.  bf16 entries die with their
#: prior; a compiled fp32 wrapper references its prior, so that one lives as long as the process.
_NETS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _weights_version(module: torch.nn.Module) -> tuple:
    # in-place updates (an optimizer step, load_state_dict) bump a tensor's _version
    return tuple(p._version for p in module.parameters()) + tuple(b._version for b in module.buffers())


def _int8_copy(net: torch.nn.Module) -> torch.nn.Module:
    """A copy of ``net`` whose ``nn.Linear`` layers are dynamically quantized to int8 (``torch.ao``'s
    ``quantize_dynamic``: per-tensor int8 weights, activations quantized per call; fbgemm on x86).  The
    Transformer's matrix products are nearly all of a forward, and at one branch per step (a distilled
    student) they read every weight for 34 rows: int8 weights made the paper-size student's window
    1.8x faster on a 2-core AVX2 EPYC.  ``torch.ao.quantization`` is deprecated upstream: where it is
    gone, a one-line error."""
    import warnings
    with warnings.catch_warnings():  # its deprecation notices (import and quantization), once per cached copy
        warnings.simplefilter("ignore")
        try:
            from torch.ao.quantization import quantize_dynamic
        except ImportError:  # pragma: no cover - torch without torch.ao.quantization
            raise UserError("precision int8 needs torch.ao.quantization.quantize_dynamic, which this torch "
                            f"({torch.__version__}) lacks: use fp32") from None
        if torch.backends.quantized.engine == "none":  # pragma: no cover - a torch without fbgemm/qnnpack
            raise UserError("precision int8 needs a quantized engine (fbgemm or qnnpack); this torch has none: "
                            "use fp32")
        return quantize_dynamic(copy.deepcopy(net).eval(), {torch.nn.Linear}, dtype=torch.qint8)


def _inference_net(prior: Denoiser, precision: str, compiled: bool) -> torch.nn.Module:
    """The prior itself (fp32, eager), or its bfloat16 copy and/or ``torch.compile`` wrapper, reused
    while the prior's weights are unchanged."""
    if precision == "fp32" and not compiled:
        return prior
    key, version = (precision, compiled, str(next(prior.parameters()).device)), _weights_version(prior)
    cached = _NETS.setdefault(prior, {}).get(key)
    if cached is not None and cached[0] == version:
        return cached[1]
    if precision == "bf16":
        net = copy.deepcopy(prior).to(dtype=torch.bfloat16).eval()
    elif precision == "int8":
        net = _int8_copy(prior)
    else:
        net = prior
    if compiled:
        net = torch.compile(net, dynamic=False)  # fixed shapes per call (K branches x 34 frames): one graph
    _NETS[prior][key] = (version, net)
    return net


def _to_style(style: Any, dim: int) -> torch.Tensor:
    if isinstance(style, torch.Tensor):
        s = style.detach().to("cpu", torch.float32)
    else:
        try:
            s = torch.from_numpy(np.asarray(style, dtype=np.float32).copy())
        except (TypeError, ValueError) as e:
            raise UserError(f"style must be a ({dim},) vector, got {type(style).__name__} ({e})") from None
    s = s.reshape(-1) if s.ndim == 2 and s.shape[0] == 1 else s
    if s.shape != (dim,):
        raise UserError(f"style must be a ({dim},) embedding, got shape {tuple(s.shape)}")
    if not bool(torch.isfinite(s).all()):
        raise UserError("style embedding contains NaN or inf")
    return s


def _as_audio(chunk: Any) -> np.ndarray:
    if isinstance(chunk, torch.Tensor):
        chunk = chunk.detach().cpu().numpy()
    a = np.asarray(chunk, dtype=np.float32)
    if a.ndim != 1:
        raise UserError(f"audio must be mono (N,) samples at {SAMPLE_RATE} Hz, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise UserError("audio contains NaN or inf")
    return a


class WindowGenerator:
    """Everything fixed for one call, and the per-window function :meth:`window`.

    Args:
        model: a prior :class:`Denoiser` or a :class:`PersonalizedDenoiser`;
            moved to ``device`` and put in eval mode (in place).
        style: (256,) style embedding s (array, tensor, or anything
            ``np.asarray`` accepts), or None for the prior behaviour.
            A prior ``Denoiser`` with a style is a :class:`UserError`.
        sampler: ``"ddpm"`` (all ``schedule.steps`` steps, the paper's
            500-step reference), ``"ddim"`` or ``"dpm_solver_pp"`` (need ``steps``).
        steps: denoising steps (= batched model forwards) per window.
        g_a, g_s: audio and style guidance scales (None: the defaults of
            :class:`~cospeech.config.DiffusionConfig`, the paper's).
        g_s_max_t: the style term's guidance interval: g_s for denoising
            steps at timesteps t <= g_s_max_t (0-based, ``< schedule.steps``),
            weight 1 above (the plain style branch); None: g_s at every step.
        guidance_lowpass: σ in frames of the low-pass guidance (the guidance's
            extrapolation terms filtered in time; 0 = none; see
            :mod:`cospeech.diffusion.guidance`).  Not an input of a distilled student.
        seed: non-negative int; window k's noise comes from a generator
            seeded with ``SeedSequence([seed, k])``.
        device: where the model runs.
        schedule: the training noise schedule (default:
            :func:`~cospeech.diffusion.schedule_of` the default
            :class:`~cospeech.config.DiffusionConfig`, the paper's 500-step linear 1e-4..0.02).
        sampler_options: extra keyword arguments for the sampler (``eta``,
            ``spacing``, ``order``, ``clip_x0``, ``variance``).
        precision: ``"fp32"`` or ``"bf16"`` (:data:`PRECISIONS`).  ``bf16``
            runs the denoiser's forwards on a bfloat16 copy of the prior
            (``model`` itself is left untouched); x_t, the guidance
            combination and the sampler update stay float32.  About 2x
            faster matrix products on CPUs with AVX512-BF16/AMX
            (:func:`bf16_supported`); each forward differs from fp32 by
            about 0.6 % (relative norm).  ``int8`` runs them on a copy with
            dynamically quantized Linear layers (:func:`_int8_copy`; CPU, no
            ``compile``): the paper-size distilled student's window 1.8x
            faster on a 2-core AVX2 CPU; its quality is checked by the
            distilled bar (``bench/distill_bar.py --precision int8``).
        smooth: σ (frames at 15 Hz) of the Gaussian temporal smoothing of
            every sampled window (:func:`smooth_window`), before the
            cross-fade; 0 = the sampler's output as it is.  The sampled
            windows carry more power above 2 Hz than real motion (on the
            validation people 2.2x the real jitter share with the shipped
            models); :data:`cospeech.config.DEFAULT_SMOOTH` is the σ chosen there.
        jitter_cap: matched smoothing (:mod:`cospeech.generation.smoothing`):
            each window gets the smallest σ of ``smooth_grid`` whose window
            jitter share is at most this (0..1), instead of ``smooth``
            (which must then be 0); None = the fixed σ ``smooth``.
            :func:`~cospeech.generation.load_generator` sets it to
            :data:`~cospeech.config.JITTER_MATCH_FACTOR` x the person's enrollment jitter share.
        smooth_grid: the σ (frames, ascending) ``jitter_cap`` chooses from
            (default :data:`~cospeech.config.MATCH_SMOOTH_GRID`).
        compile: run the forwards through ``torch.compile`` (Inductor, needs
            a C++ compiler).  The first window pays the compilation (tens of
            seconds for the paper size), so it suits long sessions (robot
            play); it pays most with ``bf16`` (paper size, 1 thread: 35 ->
            21 ms per forward; fp32 73 -> 70 ms).
    """

    def __init__(self, model: Denoiser | PersonalizedDenoiser | GuidedStudent, *, style: Any = None,
                 sampler: str = "ddpm",
                 steps: int | None = None, g_a: float | None = None, g_s: float | None = None,
                 g_s_max_t: int | None = None, guidance_lowpass: float = 0.0, seed: int = 0,
                 device: str | torch.device = "cpu", schedule: NoiseSchedule | None = None,
                 sampler_options: Mapping[str, Any] | None = None, precision: str = "fp32",
                 compile: bool = False, smooth: float = 0.0, jitter_cap: float | None = None,
                 smooth_grid: Sequence[float] = MATCH_SMOOTH_GRID) -> None:
        self.smooth = check_smooth(smooth)
        self.jitter_cap, self.smooth_grid = _check_cap(jitter_cap, smooth_grid, self.smooth)
        self.guidance_lowpass = check_lowpass(guidance_lowpass)
        if precision not in PRECISIONS:
            raise UserError(f"unknown precision {precision!r} (choose from {', '.join(PRECISIONS)})")
        if precision == "int8" and (torch.device(device).type != "cpu" or compile):
            raise UserError("precision int8 runs on the CPU and without --compile (dynamically quantized Linear layers)")
        #: a guidance-distilled student (issue #20): ONE forward per step, see :meth:`_student_model_fn`
        self.student = isinstance(model, GuidedStudent)
        if isinstance(model, (PersonalizedDenoiser, GuidedStudent)):
            self.prior = model.prior
        elif isinstance(model, Denoiser):
            if style is not None:
                raise UserError("a style embedding needs a PersonalizedDenoiser (prior + style adapter); "
                                "this model is the prior Denoiser alone: pass style=None")
            self.prior = model
        else:
            raise UserError(f"model must be a Denoiser or PersonalizedDenoiser, got {type(model).__name__}")
        if not (isinstance(seed, (int, np.integer)) and not isinstance(seed, bool) and seed >= 0):
            raise UserError(f"seed must be a non-negative integer, got {seed!r}")
        defaults = DiffusionConfig()
        g_a = defaults.g_a if g_a is None else g_a
        g_s = defaults.g_s if g_s is None else g_s
        if not (math.isfinite(g_a) and math.isfinite(g_s)):
            raise UserError(f"guidance scales must be finite, got g_a={g_a}, g_s={g_s}")
        self.schedule = schedule if schedule is not None else schedule_of(defaults)
        self.g_s_max_t = check_g_s_max_t(g_s_max_t, self.schedule.steps)
        if sampler not in SAMPLERS:
            raise UserError(f"unknown sampler {sampler!r} (choose from {', '.join(SAMPLERS)})")
        n_train = self.schedule.steps
        if sampler == "ddpm":
            if steps not in (None, n_train):
                raise UserError(f"ddpm runs all {n_train} steps; got steps={steps} (use ddim for fewer)")
            steps = None
        elif steps is None or not 1 <= int(steps) <= n_train:
            raise UserError(f"sampler {sampler!r} needs steps= between 1 and {n_train}, got {steps}")
        self.options = dict(sampler_options or {})
        if {"generator", "steps", "callback"} & set(self.options):
            raise UserError("sampler_options may not set generator, steps or callback")
        self.takes_generator = "generator" in inspect.signature(SAMPLERS[sampler]).parameters
        self.model, self.sampler, self.seed = model, sampler, int(seed)
        self.steps = None if steps is None else int(steps)
        self.forwards_per_window = n_train if steps is None else int(steps)
        self.g_a, self.g_s = float(g_a), float(g_s)
        self.device = torch.device(device)
        model.to(self.device).eval()
        self.dtype = next(self.prior.parameters()).dtype

        personalised = isinstance(model, PersonalizedDenoiser)
        self.styled = style is not None
        #: guidance branches per forward: 3 = [ε0; ε1; ε2] (composite), 2 = [ε0; ε1] (audio only),
        #: 1 for a distilled student (the guidance is inside its one forward).
        self.branches = 1 if self.student else (3 if self.styled else 2)
        self.style = None
        with torch.inference_mode():
            if self.styled:
                self.style = _to_style(style, model.adapter.style_dim).to(self.device, self.dtype)
            # the style enters through the one door (PersonalizedDenoiser.style_modulation), once per call
            if self.student and self.g_s_max_t is not None:
                raise UserError("a distilled student takes g_a and g_s, not a guidance interval g_s_max_t "
                                "(--sampler dpm_solver_pp_sde runs the teacher, which takes one)")
            if self.student and self.guidance_lowpass:
                raise UserError("a distilled student takes g_a and g_s, not a low-pass guidance "
                                "(--sampler dpm_solver_pp_sde runs the teacher, which takes one)")
            if self.student:  # the trunk's b(s), γ_ℓ(s), β_ℓ(s) and g_a − 1, g_s − 1: once per call (None: s∅)
                self.style_mod = model.condition(self.style, self.g_a, self.g_s, 1)
            else:
                self.style_mod = model.guidance_modulation(self.style, 1) if personalised else None
        #: the network the sampler's forwards run on, in ``net_dtype``: the prior, or its bfloat16 and/or
        #: compiled version (cached per prior, so a robot session compiles once, not once per utterance).
        self.precision, self.compiled = precision, bool(compile)
        self.net_dtype = torch.bfloat16 if precision == "bf16" else self.dtype
        # a student's forward is its trunk AND its guidance heads: the whole student is the network
        self.net = _inference_net(model if self.student else self.prior, precision, self.compiled)
        if self.style_mod is not None and self.net_dtype != self.dtype:
            self.style_mod = self.style_mod.to(self.net_dtype)  # cast once per call, not per window

    # ------------------------------------------------------------------ conditions
    def initial_seed(self, prefix: Any = None) -> torch.Tensor:
        """Window 0's seed, ``(1, 4, 126)`` model space: zeros (mean pose) or ``prefix`` (4, 126) dirvecs."""
        if prefix is None:
            return torch.zeros(1, SEED_FRAMES, DIM, dtype=self.dtype, device=self.device)
        p = np.asarray(prefix, dtype=np.float32)
        if p.shape != (SEED_FRAMES, DIM) or not np.isfinite(p).all():
            raise UserError(f"prefix must be finite ({SEED_FRAMES}, {DIM}) dirvecs, got shape {p.shape}")
        x = normalize(normalize_vectors(p))
        return torch.from_numpy(x)[None].to(self.device, self.dtype)

    def branch_fn(self, audio_feat: torch.Tensor, seed: torch.Tensor) -> BranchFn:
        """``branch_fn(x (K, 34, 126), t (K,)) -> [ε0; ε1(; ε2)]`` for one window, K = :attr:`branches`.

        :meth:`PersonalizedDenoiser.branch_fn` on :attr:`net` with the style
        modulation computed once per call.  Inputs and outputs are float32
        whatever :attr:`precision` (the cast to bfloat16 happens inside).
        They are the network's own (see its ``parameterization``: for
        ``"edm"`` x is c_in·x_t and the output a residual); :meth:`model_fn`
        scales x_t and converts the guided combination to ε.

        ``audio_feat: (1, 34, audio_dim)`` from ``encode_audio``; ``seed: (1, 4, 126)``
        model space.  Row 0 gets the learned null context; with a style, rows
        0-1 the null style's modulation and row 2 the style's.
        """
        return PersonalizedDenoiser.branch_fn(self.net, audio_feat=audio_feat, seed=seed, style_mod=self.style_mod)

    def model_fn(self, audio_feat: torch.Tensor, seed: torch.Tensor) -> EpsModel:
        """The guided ``model_fn(x_t (1, 34, 126), t (1,)) -> ε̂ (1, 34, 126)`` for one window; one forward of K.

        ``as_eps_model(composite_guidance(branch_fn, g_a, g_s, g_s_max_t=...))``:
        ε̂ = ε0 + g_a(ε1 − ε0) [+ w_s(t)(ε2 − ε1)], w_s(t) = g_s (or 1 above
        :attr:`g_s_max_t`), in the paper's difference form, so when ε2 equals
        ε1 (a zero-initialised adapter) the style term is exactly zero and the
        result is bit for bit the prior's.  The branches' raw outputs (ε, x̂0,
        v) are combined first and converted to ε once: the weights sum to one.
        """
        if self.student:
            return self._student_model_fn(audio_feat, seed)
        guided = composite_guidance(self.branch_fn(audio_feat, seed), self.g_a, self.g_s if self.styled else None,
                                    g_s_max_t=self.g_s_max_t if self.styled else None,
                                    lowpass=self.guidance_lowpass)
        return as_eps_model(guided, self.schedule, self.prior.parameterization)

    def _student_model_fn(self, audio_feat: torch.Tensor, seed: torch.Tensor) -> EpsModel:
        """A distilled student's ``model_fn(x_t (1, 34, 126), t (1,)) -> ε̂``: ONE forward of the student
        (trunk + guidance heads) with its :class:`~cospeech.models.student.StudentCondition` fixed for
        the call (K = 1 branch).  (The guidance interval ``g_s_max_t`` is not an input of the student:
        refused in ``__init__``.)"""
        fn = GuidedStudent.net_fn(self.net, audio_feat=audio_feat, seed=seed, cond=self.style_mod)
        return as_eps_model(fn, self.schedule, self.prior.parameterization)

    def noise_generator(self, index: int) -> torch.Generator:
        """CPU generator of window ``index``: seeded with ``SeedSequence([seed, index])``."""
        state = np.random.SeedSequence([self.seed, int(index)]).generate_state(1, np.uint64)[0]
        return torch.Generator(device="cpu").manual_seed(int(state))

    # ------------------------------------------------------------------ one window
    def window(self, index: int, audio: np.ndarray, seed: torch.Tensor) -> tuple[torch.Tensor, WindowInfo]:
        """Sample window ``index`` from its audio ``(36267,) @ 16 kHz`` and ``seed (1, 4, 126)``.

        Returns the model-space window ``(1, 34, 126)`` (on :attr:`device`)
        and its :class:`WindowInfo`; both after the temporal smoothing (:attr:`smooth`).
        """
        t0 = time.perf_counter()
        forwards = 0
        with torch.inference_mode():
            wav = torch.from_numpy(np.ascontiguousarray(audio, dtype=np.float32))[None].to(self.device, self.dtype)
            guided = self.model_fn(self.prior.encode_audio(wav), seed)

            def counted(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
                nonlocal forwards
                forwards += 1
                return guided(x, t)

            gen = self.noise_generator(index)
            x_T = torch.randn((1, WINDOW, DIM), generator=gen, dtype=self.dtype).to(self.device)
            kw = dict(self.options, generator=gen) if self.takes_generator else dict(self.options)
            x0 = sample(self.sampler, counted, self.schedule, x_T, steps=self.steps, **kw)
            if self.jitter_cap is None:
                x0, sigma = smooth_window(x0, self.smooth), self.smooth
            else:
                x0, (sigma,) = matched_smooth_window(x0, self.jitter_cap, self.smooth_grid)
            out = x0.cpu().numpy()[0].astype(np.float32)
            seed_np = seed.cpu().numpy()[0].astype(np.float32)
        info = WindowInfo(index=index, start_frame=index * HOP, seed=seed_np, window=out,
                          seconds=time.perf_counter() - t0, forwards=forwards, smooth=sigma)
        return x0, info
