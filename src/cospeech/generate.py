"""Generation entry point (paper §IV-C): :func:`generate` and :class:`WindowStream`.

``generate(model, audio (N,) @ 16 kHz, *, style=...) -> (T, 126) unit dirvecs @ 15 Hz``,
window after window with 4-frame seeds and cross-faded overlaps; the
implementation lives in :mod:`cospeech.generation` (see its doc).
"""

from .generation import HOP, WindowGenerator, WindowInfo, WindowStream, generate, n_frames_for, n_windows_for

__all__ = ["HOP", "WindowInfo", "WindowGenerator", "WindowStream", "generate", "n_frames_for", "n_windows_for"]
