"""Wall-clock timing and the synthetic inputs the benchmarks feed the models.

Latency does not depend on the values of weights or inputs, only on their
shapes, so every benchmark runs on deterministic synthetic data: speech-like
noise (16 kHz) and smooth motion near the mean pose (15 Hz unit dirvecs in
the TED frame, valid input for retargeting and enrollment).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..skeleton import DIM, MEAN_DIR_VEC, normalize_vectors


@dataclass(frozen=True, kw_only=True)
class Timing:
    """Per-call wall times ``samples`` (s) of the timed calls; ``median_s`` and ``min_s`` of them."""

    samples: tuple[float, ...]

    @property
    def median_s(self) -> float:
        return float(statistics.median(self.samples))

    @property
    def min_s(self) -> float:
        return float(min(self.samples))

    @property
    def repeats(self) -> int:
        return len(self.samples)


def measure(fn: Callable[[int], object], *, repeats: int, warmup: int) -> Timing:
    """Call ``fn(i)`` for i = 0 .. warmup + repeats − 1; time the last ``repeats`` calls.

    Each call is timed on its own with :func:`time.perf_counter` (wall time,
    seconds); the warm-up calls (allocator, caches, lazy initialisation) are
    not timed.
    """
    if repeats < 1 or warmup < 0:
        raise ValueError(f"need repeats >= 1 and warmup >= 0, got {repeats}, {warmup}")
    for i in range(warmup):
        fn(i)
    samples = []
    for i in range(warmup, warmup + repeats):
        t0 = time.perf_counter()
        fn(i)
        samples.append(time.perf_counter() - t0)
    return Timing(samples=tuple(samples))


def synthetic_audio(n: int, *, seed: int = 0) -> np.ndarray:
    """``(n,)`` float32 at 16 kHz: amplitude-modulated noise (syllable-rate bursts, peak ≈ 0.3)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 16000.0
    env = 0.5 + 0.5 * np.sin(2 * np.pi * 4.0 * t) ** 2
    return (0.1 * env * rng.standard_normal(n)).astype(np.float32)


def synthetic_motion(frames: int, *, seed: int = 0, amp: float = 0.15) -> np.ndarray:
    """``(frames, 126)`` float32 unit dirvecs: the mean pose plus smooth (σ ≈ 6 frames) noise of std ``amp``."""
    rng = np.random.default_rng(seed)
    noise = rng.standard_normal((frames + 40, DIM))
    k = np.exp(-0.5 * (np.arange(-20, 21) / 6.0) ** 2)
    k /= k.sum()
    sm = np.stack([np.convolve(noise[:, j], k, mode="valid") for j in range(DIM)], 1)[:frames]
    sm *= amp / sm.std()
    return normalize_vectors(MEAN_DIR_VEC[None] + sm).astype(np.float32)
