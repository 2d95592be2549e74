"""One benchmark run: every section in order, into one result dict (:func:`run_benchmark`)."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import asdict

from .settings import BenchSettings, machine_info


def stderr_say(message: str) -> None:
    print(f"[bench] {message}", file=sys.stderr, flush=True)


def _busy_note(machine: dict) -> str | None:
    """A warning when other processes already used cores the benchmark's threads need (load average)."""
    load, cores, threads = machine.get("load_avg"), machine["cores"], machine["threads"]
    if load is None or load + threads <= cores + 0.5:
        return None
    busy = f"the machine was busy (load {load:g} on {cores} cores)"
    if threads == 1:
        return f"{busy}: timings are slower and noisier than on a quiet machine"
    return (f"{busy} and this run used {threads} torch threads: threads that wait for a core make every "
            "timing slower and noisier (try --threads 1, or a quiet machine)")


def run_benchmark(settings: BenchSettings, *, say: Callable[[str], None] | None = None) -> dict:
    """Measure everything ``settings`` asks for and return the result dict.

    Keys: ``machine`` (:func:`~.settings.machine_info`), ``settings``,
    ``window_advance_s`` (2.0), ``generate`` (rows of
    :func:`~.latency.generation_latency`, every size), ``retarget_ms``,
    ``enroll_ms`` (the tiny encoder's, always measured) and
    ``enroll_ms_by_size`` (tiny and every size), ``train`` (rows of
    :func:`~.training.training_throughput`, tiny preset, ``settings.recipes``), ``quality``
    (rows of :func:`~.quality.sampler_quality`; empty without
    ``model``/``data``), ``quality_real``, ``quality_bar``
    (:func:`~.quality.bar_summary`: which settings meet the bar against
    DDPM-500, the fastest of them), ``denoiser`` (rows of
    :func:`~.fidelity.denoiser_fidelity`), ``notes`` (what was left
    out and why), ``elapsed_s``.  Sets torch's thread count to
    ``settings.threads`` for the run (restored after).  ``say(line)``
    gets one progress line per measurement (default: nothing).
    """
    import torch

    from . import fidelity, latency, quality, training

    say = say or (lambda m: None)
    t_start = time.perf_counter()
    before = torch.get_num_threads()
    torch.set_num_threads(settings.threads)
    try:
        ctx = None
        if settings.model is not None:  # load and check the trained inputs before measuring anything
            ctx = quality.prepare(settings.model, settings.data, seconds=settings.quality_seconds)
            say(f"loaded {settings.model} and {len(ctx.test_set.people)} validation people of {settings.data}")
        s = settings
        result: dict = {"machine": machine_info(), "settings": {k: (str(v) if k in ("model", "data") and v else v)
                                                                 for k, v in asdict(s).items()},
                        "window_advance_s": latency.WINDOW_ADVANCE_S, "generate": [], "notes": []}
        busy = _busy_note(result["machine"])
        if busy:
            result["notes"].append(busy)
        for size in s.sizes:
            result["generate"] += latency.generation_latency(size, s.settings, repeats=s.repeats,
                                                             ddpm_repeats=s.ddpm_repeats, warmup=s.warmup, say=say)
        if "ddpm" in s.samplers and s.warmup > 1:
            result["notes"].append("ddpm (500 steps per window) gets at most 1 warm-up window")
        result["retarget_ms"] = latency.retarget_latency(repeats=s.repeats, warmup=s.warmup, say=say)
        by_size = {size: latency.enroll_latency(size, repeats=s.repeats, warmup=s.warmup, say=say)
                   for size in dict.fromkeys(("tiny", *s.sizes))}
        result["enroll_ms_by_size"] = by_size
        result["enroll_ms"] = by_size["tiny"]
        result["train"] = training.training_throughput(batch=s.train_batch, steps=s.train_steps, say=say,
                                                       recipes=s.recipes)
        if s.recipes:
            result["notes"].append("training throughput uses random weights and batches (no corpus); refine's "
                                   "frozen prior and lora's base network are random too, which changes no shape")
        if set(s.recipes) != set(training.RECIPES):
            left = [r for r in training.RECIPES if r not in s.recipes]
            result["notes"].append(f"training recipes not measured (--recipes): {', '.join(left)}")
        if ctx is not None:
            result["quality_real"] = quality.real_reference(ctx)
            result["quality"] = quality.sampler_quality(ctx, s.settings, seeds=s.quality_seeds, say=say,
                                                        etas=s.quality_etas)
            result["quality_bar"] = quality.bar_summary(result["quality"])
            result["denoiser"] = fidelity.denoiser_fidelity(ctx, say=say)
            result["notes"].append(f"quality: {len(ctx.test_set.people)} mocap validation people, at most "
                                   f"{s.quality_seconds:g} s of speech each, {s.quality_seeds} seed(s)")
        else:
            result["quality"], result["quality_real"], result["quality_bar"], result["denoiser"] = [], None, None, []
            result["notes"].append("quality not measured: it needs trained runs and validation people "
                                   "(--model MODELS_DIR --data CORPUS_DIR)")
        result["elapsed_s"] = time.perf_counter() - t_start
        return result
    finally:
        torch.set_num_threads(before)
