"""Window after window: the streaming API and :func:`generate` on top of it (paper §IV-C).

Both drive the same per-window function (:meth:`WindowGenerator.window`), so
``generate(audio)`` equals any chunking of ``audio`` pushed into a
:class:`WindowStream` followed by ``flush()``, bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from .. import FPS, SAMPLE_RATE
from ..diffusion import NoiseSchedule
from ..errors import UserError
from ..models import Denoiser, PersonalizedDenoiser
from ..skeleton import DIM, MEAN_DIR_VEC, normalize_vectors
from ..timebase import AUDIO_WINDOW, SEED_FRAMES, audio_start
from .window import HOP, WindowGenerator, WindowInfo, _as_audio, n_frames_for, n_windows_for

__all__ = ["WindowStream", "generate"]


class WindowStream:
    """Real-time generation: push speech as it is synthesised, get frames as windows finish.

    ``push(chunk (n,) @ 16 kHz)`` returns the newly finished frames ``(T_new,
    126)`` unit dirvecs at 15 Hz (possibly zero rows): window k runs as soon
    as samples ``[32000k, 32000k + 36267)`` have arrived and releases frames
    ``[30k, 30k + 30)``; its last 4 frames wait for window k+1's cross-fade.
    ``flush()`` runs the remaining windows on zero-padded audio and returns
    the rest, trimmed so that the stream yields ``floor(N · 15 / 16000)``
    frames in all for N samples pushed.  After ``flush`` the stream is
    closed.  Output is identical to :func:`generate` on the concatenated audio.

    Keyword arguments as :class:`WindowGenerator`, plus ``prefix`` ((4, 126)
    dirvecs seeding window 0; default: the mean pose) and ``callback``
    (called with each window's :class:`WindowInfo`).
    """

    def __init__(self, model: Denoiser | PersonalizedDenoiser, *, style: Any = None, sampler: str = "ddpm",
                 steps: int | None = None, g_a: float | None = None, g_s: float | None = None,
                 g_s_max_t: int | None = None, guidance_lowpass: float = 0.0, seed: int = 0, prefix: Any = None,
                 device: str | torch.device = "cpu", schedule: NoiseSchedule | None = None,
                 sampler_options: Mapping[str, Any] | None = None, precision: str = "fp32",
                 compile: bool = False, smooth: float = 0.0, jitter_cap: float | None = None,
                 callback: Callable[[WindowInfo], None] | None = None) -> None:
        self.generator = WindowGenerator(model, style=style, sampler=sampler, steps=steps, g_a=g_a, g_s=g_s,
                                         g_s_max_t=g_s_max_t, guidance_lowpass=guidance_lowpass, seed=seed,
                                         device=device, schedule=schedule,
                                         sampler_options=sampler_options, precision=precision,
                                         compile=compile, smooth=smooth, jitter_cap=jitter_cap)
        self.callback = callback
        self._seed = self.generator.initial_seed(prefix)
        self._tail: np.ndarray | None = None  # last window's raw last 4 frames (model space)
        self._buf = np.zeros(0, dtype=np.float32)
        self._buf_start = 0  # absolute index of _buf[0]
        self.samples_in = 0
        self.windows_done = 0
        self.frames_out = 0
        self.closed = False
        self._log: list[WindowInfo] = []

    @property
    def next_window_needs(self) -> int:
        """Total samples that must have been pushed before the next window can run."""
        return audio_start(self.windows_done * HOP) + AUDIO_WINDOW

    def push(self, chunk: Any) -> np.ndarray:
        """Add ``chunk: (n,) @ 16 kHz``; return newly finished frames ``(T_new, 126) @ 15 Hz``."""
        if self.closed:
            raise UserError("this stream was flushed; start a new WindowStream")
        a = _as_audio(chunk)
        self._buf = np.concatenate([self._buf, a]) if len(self._buf) else a.copy()
        self.samples_in += len(a)
        out = []
        while self.samples_in >= self.next_window_needs:
            out.append(self._run_next())
        return self._finish(out)

    def flush(self) -> np.ndarray:
        """Finish: run the windows still needed (zero-padded audio); return the last frames."""
        if self.closed:
            raise UserError("this stream was already flushed")
        self.closed = True
        total = n_frames_for(self.samples_in)
        if total == 0:
            return np.zeros((0, DIM), dtype=np.float32)
        out = []
        while self.windows_done < n_windows_for(total):
            out.append(self._run_next())
        out.append(self._tail)
        self._tail = None
        frames = np.concatenate(out)[:total - self.frames_out]
        return self._finish([frames])

    @property
    def info(self) -> dict:
        """Timing so far: per-window seconds and model forwards, guidance set-up, real-time factor."""
        g = self.generator
        secs = [w.seconds for w in self._log]
        audio_s = self.samples_in / SAMPLE_RATE
        return {
            "sampler": g.sampler, "steps": g.forwards_per_window, "branches": g.branches, "precision": g.precision,
            "compiled": g.compiled,
            "guidance": "composite" if g.styled else "audio", "g_a": g.g_a, "g_s": g.g_s,
            "g_s_max_t": g.g_s_max_t, "guidance_lowpass": g.guidance_lowpass, "smooth": g.smooth,
            "jitter_cap": g.jitter_cap, "window_smooth": [w.smooth for w in self._log],
            "device": str(g.device), "n_windows": len(self._log), "window_seconds": secs,
            "forwards": [w.forwards for w in self._log], "total_forwards": sum(w.forwards for w in self._log),
            "total_seconds": float(sum(secs)), "frames": self.frames_out, "audio_seconds": audio_s,
            "real_time_factor": float(sum(secs)) / audio_s if audio_s > 0 else float("nan"),
        }

    # ------------------------------------------------------------------ internals
    def _run_next(self) -> np.ndarray:
        """Run window k = :attr:`windows_done`; return its released model-space frames (30, 126)."""
        k = self.windows_done
        a0 = audio_start(k * HOP) - self._buf_start
        audio = np.zeros(AUDIO_WINDOW, dtype=np.float32)
        seg = self._buf[a0:a0 + AUDIO_WINDOW]
        audio[:len(seg)] = seg
        x0, info = self.generator.window(k, audio, self._seed)
        self._log.append(info)
        if self.callback is not None:
            self.callback(info)
        w = info.window
        head = w[:HOP].copy()
        if self._tail is not None:
            j = np.arange(SEED_FRAMES, dtype=np.float32)[:, None]
            head[:SEED_FRAMES] = ((SEED_FRAMES - j) * self._tail + (j + 1) * w[:SEED_FRAMES]) / (SEED_FRAMES + 1)
        self._tail = w[HOP:].copy()
        self._seed = x0[:, HOP:]
        self.windows_done += 1
        drop = audio_start(self.windows_done * HOP) - self._buf_start
        if drop > 0:
            self._buf = self._buf[drop:]
            self._buf_start += drop
        return head

    def _finish(self, parts: list[np.ndarray]) -> np.ndarray:
        if not parts:
            return np.zeros((0, DIM), dtype=np.float32)
        x = np.concatenate(parts)
        self.frames_out += len(x)
        return normalize_vectors(x + MEAN_DIR_VEC).astype(np.float32)


def generate(model: Denoiser | PersonalizedDenoiser, audio: Any, *, style: Any = None, sampler: str = "ddpm",
             steps: int | None = None, g_a: float | None = None, g_s: float | None = None,
             g_s_max_t: int | None = None, guidance_lowpass: float = 0.0, seed: int = 0, prefix: Any = None,
             device: str | torch.device = "cpu", progress: bool = False,
             callback: Callable[[WindowInfo], None] | None = None, return_info: bool = False,
             schedule: NoiseSchedule | None = None,
             sampler_options: Mapping[str, Any] | None = None,
             precision: str = "fp32", compile: bool = False,
             smooth: float = 0.0, jitter_cap: float | None = None) -> np.ndarray | tuple[np.ndarray, dict]:
    """Co-speech gestures for ``audio: (N,) @ 16 kHz`` -> ``(T, 126)`` unit dirvecs @ 15 Hz.

    ``T = floor(N · 15 / 16000)`` (audio shorter than one frame, 1/15 s, is a
    :class:`UserError`); at least one 34-frame window is sampled, the audio
    zero-padded to fill the last window and the output trimmed to T.

    ``model``: a prior :class:`Denoiser` (``style`` must be None; ε = ε0 +
    g_a(ε1 − ε0)) or a :class:`PersonalizedDenoiser` (``style: (256,)``:
    ε̂ = ε0 + g_a(ε1 − ε0) + g_s(ε2 − ε1), three branches in one forward;
    None: the audio guidance only, null style).  ``g_a``, ``g_s``: None =
    the :class:`~cospeech.config.DiffusionConfig` defaults; ``g_s_max_t``:
    apply g_s only at timesteps t <= g_s_max_t (weight 1 above; None: every
    step), see :class:`WindowGenerator`; ``guidance_lowpass``: σ in frames of the low-pass
    guidance (0 = none).  ``sampler``/``steps``:
    ``"ddpm"`` (500 steps) or ``"ddim"``/``"dpm_solver_pp"`` with ``steps``.
    ``seed``: noise seed (same inputs -> bit-identical output).  ``prefix``:
    (4, 126) dirvecs seeding window 0 (default: the mean pose, the paper's
    zero-motion prefix).  ``progress``: a tqdm bar over windows.
    ``callback(info)``: after every window, with its :class:`WindowInfo`.
    ``return_info=True`` returns ``(motion, info)``, ``info`` as
    :attr:`WindowStream.info` (``window_seconds``, ``forwards`` per window, ...).
    ``schedule``: the training schedule (default: that of the default ``DiffusionConfig``);
    ``sampler_options``: e.g. ``{"eta": 1.0}`` for DDIM.  ``precision``:
    ``"fp32"`` or ``"bf16"`` (the denoiser's forwards on a bfloat16 copy,
    see :class:`WindowGenerator`); ``compile``: ``torch.compile`` the
    forwards (first window slow).  ``smooth``: σ in frames of the Gaussian temporal
    smoothing of each sampled window before the cross-fade (0 = none; see
    :class:`WindowGenerator`); ``jitter_cap``: matched smoothing instead, each window the smallest σ
    whose jitter share is at most this (:mod:`cospeech.generation.smoothing`).  ``device``: the model
    is moved there and put in eval mode.  See :mod:`cospeech.generation` for
    windows, seeds and blending.
    """
    audio = _as_audio(audio)
    total = n_frames_for(len(audio))
    if total < 1:
        raise UserError(f"audio of {len(audio)} samples is shorter than one motion frame "
                        f"({-(-SAMPLE_RATE // FPS)} samples at {SAMPLE_RATE} Hz)")
    bar = tqdm(total=n_windows_for(total), unit="window", desc="generate", disable=not progress)

    def on_window(info: WindowInfo) -> None:
        bar.update(1)
        if callback is not None:
            callback(info)

    try:
        stream = WindowStream(model, style=style, sampler=sampler, steps=steps, g_a=g_a, g_s=g_s,
                              g_s_max_t=g_s_max_t, guidance_lowpass=guidance_lowpass, seed=seed,
                              prefix=prefix, device=device, schedule=schedule, sampler_options=sampler_options,
                              precision=precision, compile=compile, smooth=smooth, jitter_cap=jitter_cap,
                              callback=on_window)
        motion = np.concatenate([stream.push(audio), stream.flush()])
    finally:
        bar.close()
    assert motion.shape == (total, DIM), motion.shape
    return (motion, stream.info) if return_info else motion
