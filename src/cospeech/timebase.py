"""Time and windows (paper §IV-A): 15 Hz, 34-frame windows, stride 10.

Audio is 16 kHz mono; a window of 34 frames spans round(34/15·16000) =
36,267 samples.  Enrollment uses 12 consecutive windows (144 frames, 9.6 s).
"""

from __future__ import annotations

import numpy as np

from . import FPS, SAMPLE_RATE
from .errors import UserError
from .skeleton import DIM, normalize_vectors

WINDOW = 34  # frames (2.27 s)
STRIDE = 10  # frames
SEED_FRAMES = 4  # prefix frames that condition each window
#: frames a generation window advances over the previous one (34 − 4 = 30); the overlap is the seed
HOP = WINDOW - SEED_FRAMES
AUDIO_WINDOW = round(WINDOW / FPS * SAMPLE_RATE)  # 36,267 samples
ENROLL_WINDOWS = 12
ENROLL_FRAMES = (ENROLL_WINDOWS - 1) * STRIDE + WINDOW  # 144 frames = 9.6 s
#: the frequency above which a motion's power counts as jitter, Hz (real co-speech motion of the
#: synthetic world keeps 2 % of its power above it; gesture strokes last 0.3-1 s)
JITTER_CUTOFF_HZ = 2.0


def resample_motion(x: np.ndarray, fps_in: float, fps_out: float = FPS, *, unit_vectors: bool | None = None) -> np.ndarray:
    """Linearly resample a motion track to ``fps_out``.

    ``x`` is either positions (T, J, 3) or dirvecs (T, 126).  Samples are
    taken at t = k / fps_out for every t inside the input's time span
    [0, (T-1)/fps_in].  Dirvecs (or ``unit_vectors=True``) are renormalised
    after interpolation.
    """
    x = np.asarray(x, dtype=np.float64)
    if not (np.isfinite(fps_in) and fps_in > 0 and np.isfinite(fps_out) and fps_out > 0):
        raise UserError(f"frame rates must be positive, got {fps_in} -> {fps_out}")
    if len(x) == 0:
        raise UserError("cannot resample an empty motion")
    if unit_vectors is None:
        unit_vectors = x.ndim == 2 and x.shape[1] == DIM
    t_in = np.arange(len(x)) / fps_in
    n_out = int(np.floor(t_in[-1] * fps_out + 1e-9)) + 1
    t_out = np.arange(n_out) / fps_out
    pos = np.clip(t_out * fps_in, 0, len(x) - 1)
    i0 = np.floor(pos).astype(np.int64)
    i1 = np.minimum(i0 + 1, len(x) - 1)
    w = (pos - i0).reshape(-1, *([1] * (x.ndim - 1)))
    y = (1 - w) * x[i0] + w * x[i1]
    if unit_vectors:
        y = normalize_vectors(y.reshape(n_out, -1)).reshape(y.shape)
    return y.astype(np.float32)


def window_starts(n_frames: int, window: int = WINDOW, stride: int = STRIDE) -> np.ndarray:
    """Start frames of every full window in a clip of ``n_frames``."""
    if n_frames < window:
        return np.zeros(0, dtype=np.int64)
    return np.arange(0, n_frames - window + 1, stride, dtype=np.int64)


def motion_windows(dirvec: np.ndarray, window: int = WINDOW, stride: int = STRIDE) -> np.ndarray:
    """(T, D) -> (N, window, D) with the starts of :func:`window_starts`."""
    starts = window_starts(len(dirvec), window, stride)
    idx = starts[:, None] + np.arange(window)[None]
    return np.asarray(dirvec)[idx]


def audio_start(frame: int) -> int:
    """First audio sample (16 kHz) of motion frame ``frame`` (15 Hz)."""
    return int(round(frame / FPS * SAMPLE_RATE))


def audio_window(audio: np.ndarray, start_frame: int, n_samples: int = AUDIO_WINDOW) -> np.ndarray:
    """The ``n_samples`` of audio aligned with a window starting at ``start_frame``.

    Zero-padded past the end of ``audio`` (a clip's last window may end a few
    samples after its audio does).
    """
    a0 = audio_start(start_frame)
    out = np.zeros(n_samples, dtype=np.float32)
    seg = np.asarray(audio[a0:a0 + n_samples], dtype=np.float32)
    out[:len(seg)] = seg
    return out
