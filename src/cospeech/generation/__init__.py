"""Gestures for speech of any length, window after window (paper §IV-C).

DiffGesture's long-audio scheme.  Speech ``audio: (N,) @ 16 kHz`` becomes
``T = floor(N / 16000 · 15)`` frames of unit direction vectors ``(T, 126) @
15 Hz``, generated in 34-frame windows that advance :data:`HOP` = 30 frames,
so consecutive windows overlap by the ``SEED_FRAMES`` = 4 seed frames::

    window k covers frames [30k, 30k + 34) and audio samples
    [32000k, 32000k + 36267)  (timebase.audio_window)

* **Seed.** Window k is conditioned on a 4-frame seed (model space,
  ``dirvec − MEAN_DIR_VEC``): the last 4 frames the sampler produced for
  window k−1 (before any blending).  Window 0 gets the zero-motion prefix,
  the mean pose (model-space zeros, seed flag on), the paper's evaluation
  setting in which no target motion is copied, unless ``prefix`` (4, 126)
  dirvecs is given.
* **Blend.** The 4 overlapping frames are cross-faded linearly from the
  previous window's tail to the new window's head (frame j of the overlap:
  ``(4 − j)/5 · tail_j + (j + 1)/5 · head_j``, as DiffGesture); the last
  window's tail is kept as is.  Vectors are renormalised to unit length at
  the end, and the result is trimmed to T (the audio is zero-padded to fill
  the last window).
* **Guidance.** With a prior :class:`~cospeech.models.Denoiser` (``style``
  must be None): ε = ε0 + g_a(ε1 − ε0), branches (null context, context) in
  one batch of 2.  With a :class:`~cospeech.models.PersonalizedDenoiser` and
  a style s: the paper's composite guidance ε̂ = ε0 + g_a(ε1 − ε0) + g_s(ε2 −
  ε1), ε0 = (null context, null style), ε1 = (context, null style), ε2 =
  (context, s), in ONE batched forward of 3 per denoising step; ``style=None``
  gives ε0 + g_a(ε1 − ε0) through the personalised network with the null
  style.  With ``g_s_max_t`` set, g_s weighs the style term only at
  timesteps t <= g_s_max_t and 1 above (guidance in a limited interval).
  The branches come from :meth:`~cospeech.models.PersonalizedDenoiser.branch_fn`,
  the combination from :func:`~cospeech.diffusion.composite_guidance`.
  Audio features are computed once per window, the style modulation
  once per call.
* **Smoothing** (:mod:`cospeech.generation.smoothing`). Each sampled window
  is smoothed in time before the cross-fade, so streaming keeps its latency:
  a Gaussian of σ = ``smooth`` frames (:func:`smooth_window`), or with
  ``jitter_cap`` the smallest σ that brings the window's jitter share under
  the cap.  :func:`load_generator` matches the cap to the person's enrolled
  jitter (a :class:`~cospeech.style.Style`'s ``jitter``) and otherwise uses
  :data:`cospeech.config.DEFAULT_SMOOTH`; the low-level API smooths nothing by default.
* **Noise.** Window k's x_T (and any sampler noise) is drawn from its own
  CPU ``torch.Generator`` seeded from ``(seed, k)``, so results are
  bit-identical for identical inputs and do not depend on how the audio was
  chunked.

:func:`generate` is implemented on :class:`WindowStream`, the real-time API:
``push(chunk)`` returns frames as soon as each window's audio has arrived
(the first 30 frames after 2.27 s of audio), so a robot can start gesturing
before the whole utterance is synthesised; ``flush()`` finishes.  Both run
the same per-window function, :meth:`WindowGenerator.window`.

Modules: :mod:`.window` (:class:`WindowGenerator`, the per-window function
and the guidance set-up; :class:`WindowInfo`), :mod:`.stream`
(:class:`WindowStream`, :func:`generate`) and :mod:`.load`
(:func:`load_generator`: a run and a style -> a :class:`Generator`, with the
checkpoint's guidance defaults and schedule).  Nothing here imports
``cospeech.training`` or ``cospeech.data``.
"""

from .load import MODEL, Generator, generation_checkpoint, load_generator
from .stream import WindowStream, generate
from .window import (PRECISIONS, HOP, WindowGenerator, WindowInfo, bf16_supported, n_frames_for, n_windows_for,
                     resolve_precision, smooth_window)

__all__ = ["HOP", "MODEL", "PRECISIONS", "WindowInfo", "WindowGenerator", "WindowStream", "bf16_supported",
           "resolve_precision", "generate", "Generator", "generation_checkpoint", "load_generator",
           "n_frames_for", "n_windows_for", "smooth_window"]
