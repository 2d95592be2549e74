"""Deployment latencies: one generated window, one retargeted window, one enrollment.

* **Generation** (:func:`generation_latency`): the deployment path -- a
  :class:`~cospeech.models.PersonalizedModel` of a config preset
  (random weights: time does not depend on them) with a style vector, so
  every denoising step is ONE batched forward of the 3 guidance branches
  [ε0; ε1; ε2].  Time per window = wall time of
  :meth:`WindowGenerator.window` for 36,267 samples (2.27 s) of 16 kHz
  audio and a 4-frame seed: audio encoding + every sampler step.  A window
  advances :data:`~cospeech.generation.HOP` = 30 frames = 2.0 s at 15 Hz, so
  the real-time factor is ``RTF = 2.0 s / median_s`` (≥ 1: faster than
  real time).
* **Retargeting** (:func:`retarget_latency`): one 34-frame window of human
  motion -> NAO's 8 arm joints with the deployment settings
  (:func:`cospeech.robot.deploy.retarget_window`: closed form, SG(2, 5)
  smoothing, joint and velocity limits, continuing from the previous pose).
* **Enrollment** (:func:`enroll_latency`): 144 frames -> 12 windows -> E_φ
  -> mean embedding (:func:`cospeech.enrollment.enroll`), per preset.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .. import FPS
from ..config import preset
from ..diffusion import schedule_of
from ..generation import HOP, load_generator
from ..timebase import AUDIO_WINDOW, ENROLL_FRAMES, WINDOW
from .timing import measure, synthetic_audio, synthetic_motion

#: Seconds of motion one generated window adds (30 frames at 15 Hz = 2.0 s).
WINDOW_ADVANCE_S = HOP / FPS


def _params(module) -> int:
    return int(sum(p.numel() for p in module.parameters()))


def build_models(size: str, *, seed: int = 0):
    """A random-weight :class:`~cospeech.models.PersonalizedModel` of preset ``size`` and the preset."""
    import torch

    from ..models import build_personalized

    cfg = preset(size)
    torch.manual_seed(seed)
    return build_personalized(cfg).eval(), cfg


def generation_latency(size: str, settings: list[tuple[str, int | None, str, str]], *, repeats: int, ddpm_repeats: int,
                       warmup: int, say: Callable[[str], None]) -> list[dict]:
    """One row per (sampler, steps, precision, backend) of ``settings`` for preset ``size`` (module doc).

    Row: ``size, sampler, steps`` (batched denoiser calls per window; ddpm:
    the schedule's 500), ``precision``, ``backend``, ``branches`` (3), ``median_s``,
    ``min_s`` (s per window), ``rtf`` (2.0 / median_s), ``repeats``,
    ``warmup`` (windows not timed), ``params`` (denoiser parameters).
    """
    model, cfg = build_models(size)
    d = cfg.diffusion
    schedule = schedule_of(d)
    style = np.random.default_rng(1).standard_normal(cfg.style.embed_dim).astype(np.float32)
    audio = synthetic_audio(AUDIO_WINDOW)
    rows = []
    for sampler, steps, precision, backend in settings:
        gen = load_generator(model, style, g_a=d.g_a, g_s=d.g_s, g_s_max_t=d.g_s_max_t, sampler=sampler,
                             steps=steps, seed=0, schedule=schedule, precision=precision,
                             compile=backend == "compile").window_generator()
        seed = gen.initial_seed()
        ddpm = sampler == "ddpm"
        n, w = (ddpm_repeats, min(warmup, 1)) if ddpm else (repeats, warmup)
        t = measure(lambda i: gen.window(i, audio, seed), repeats=n, warmup=w)
        row = {"size": size, "sampler": sampler, "steps": gen.forwards_per_window, "precision": precision,
               "backend": backend, "branches": gen.branches,
               "median_s": t.median_s, "min_s": t.min_s, "rtf": WINDOW_ADVANCE_S / t.median_s,
               "repeats": t.repeats, "warmup": w, "params": _params(model.denoiser)}
        say(f"generate {size:5s} {sampler:13s} {row['steps']:3d} steps {precision} {backend}: "
            f"{1000 * t.median_s:9.1f} ms/window, "
            f"RTF {row['rtf']:7.2f} ({t.repeats} windows)")
        rows.append(row)
    return rows


def retarget_latency(*, repeats: int, warmup: int, say: Callable[[str], None]) -> float:
    """Median milliseconds to retarget one 34-frame window (deployment settings, previous pose carried)."""
    from ..robot.deploy import retarget_window

    windows = [synthetic_motion(WINDOW, seed=k) for k in range(4)]
    state = {"prev": None}

    def one(i: int) -> None:
        traj = retarget_window(windows[i % len(windows)], prev=state["prev"])
        state["prev"] = traj.angles[-1]

    # a window takes a fraction of a millisecond: many repeats cost nothing and steady the median
    t = measure(one, repeats=max(10 * repeats, 200), warmup=max(10 * warmup, 20))
    ms = 1000 * t.median_s
    say(f"retarget one {WINDOW}-frame window -> 8 NAO joints: {ms:.2f} ms ({t.repeats} windows)")
    return ms


def enroll_latency(size: str, *, repeats: int, warmup: int, say: Callable[[str], None]) -> float:
    """Median milliseconds of one enrollment (144 frames -> style (256,)) with preset ``size``'s E_φ."""
    import torch

    from ..models.style_encoder import build_style_encoder
    from ..enrollment import enroll

    torch.manual_seed(0)
    model = build_style_encoder(preset(size).style).eval()
    motion = synthetic_motion(ENROLL_FRAMES, seed=7)
    t = measure(lambda i: enroll(model, motion), repeats=max(repeats, 5), warmup=max(warmup, 1))
    ms = 1000 * t.median_s
    say(f"enroll {size:5s} ({ENROLL_FRAMES} frames, 12 windows): {ms:.2f} ms ({t.repeats} runs)")
    return ms
