"""Audio I/O and the speech features that drive gesture timing.

Inside the toolkit audio is float32 mono at 16 kHz (:data:`cospeech.SAMPLE_RATE`),
values in [-1, 1].  Motion runs at 15 Hz (:data:`cospeech.FPS`); motion frame
``k`` covers audio samples ``[round(k/fps*sr), round((k+1)/fps*sr))`` — the
same rounding as :func:`cospeech.timebase.audio_start` — so a 34-frame window
spans 36,267 samples at 16 kHz.

Features (all numpy/scipy):

* :func:`frame_energy` — RMS per motion frame, shape (T,).
* :func:`onset_strength` — spectral-flux onset envelope per motion frame, (T,).
* :func:`onset_times` / :func:`onset_frames` — picked onsets, in seconds or
  motion-frame indices.
* :func:`syllable_peaks` — peaks of the smoothed speech-band energy envelope,
  approximately one per syllable nucleus (seconds); the synthetic co-speech
  world places gesture strokes on them.

``T`` (the number of motion frames of a signal) is, unless given, the number
of frames whose first sample lies inside the audio (:func:`n_motion_frames`):
36,267 samples -> 34 frames at 16 kHz / 15 Hz.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import soundfile as sf
import soxr
from scipy import signal

from . import FPS, SAMPLE_RATE
from .errors import UserError
from .io import atomic_path

#: Hop of the fine-grained envelopes used for onset and syllable detection (s).
ENVELOPE_HOP_S = 0.01


# ----------------------------------------------------------------------------
# I/O and resampling
# ----------------------------------------------------------------------------

def _check_rate(sr, what: str = "sample rate") -> int:
    if isinstance(sr, bool) or not isinstance(sr, (int, np.integer)) or sr <= 0:
        raise UserError(f"{what} must be a positive integer (Hz), got {sr!r}")
    return int(sr)


def load_audio(path: str | os.PathLike, sr: int = SAMPLE_RATE) -> np.ndarray:
    """Read an audio file as float32 mono at ``sr`` Hz.

    Any format libsndfile reads (WAV, FLAC, OGG, ...).  Multi-channel audio is
    downmixed by averaging the channels; other rates are resampled with soxr
    (high quality).  Returns shape (N,), values in [-1, 1].

    Raises :class:`UserError` when the file is missing, unreadable or empty.
    """
    sr = _check_rate(sr)
    path = Path(path)
    if not path.is_file():
        raise UserError(f"no such audio file: {path}")
    try:
        data, sr_in = sf.read(str(path), dtype="float32", always_2d=True)
    except (sf.LibsndfileError, RuntimeError, TypeError, ValueError) as e:
        raise UserError(f"{path}: not a readable audio file ({e})") from None
    if data.shape[0] == 0:
        raise UserError(f"{path}: the audio file has no samples")
    mono = data.mean(axis=1, dtype=np.float32) if data.shape[1] > 1 else data[:, 0]
    return resample(mono, int(sr_in), sr)


def save_wav(path: str | os.PathLike, audio: np.ndarray, sr: int = SAMPLE_RATE) -> Path:
    """Write ``audio`` ((N,) mono or (N, C)) as 16-bit PCM WAV, atomically.

    Values are clipped to [-1, 1] before quantisation.  The file is written to
    a temporary name in the target directory and renamed into place, so a
    crash never leaves a partial file.  Returns ``path``.
    """
    sr = _check_rate(sr)
    a = np.asarray(audio, dtype=np.float32)
    if a.ndim not in (1, 2):
        raise UserError(f"audio must be (N,) or (N, channels), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise UserError("audio contains NaN or infinite values")
    path = Path(path)
    with atomic_path(path) as tmp:
        sf.write(str(tmp), np.clip(a, -1.0, 1.0), sr, subtype="PCM_16", format="WAV")
    return path


def resample(audio: np.ndarray, sr_in: int, sr_out: int) -> np.ndarray:
    """Resample (N,) or (N, C) audio from ``sr_in`` to ``sr_out`` Hz (soxr HQ).

    Returns float32 of length about ``N * sr_out / sr_in``; a copy when the
    rates are equal.  Deterministic.
    """
    sr_in, sr_out = _check_rate(sr_in, "input sample rate"), _check_rate(sr_out, "output sample rate")
    a = np.ascontiguousarray(audio, dtype=np.float32)
    if sr_in == sr_out:
        return a.copy()
    if a.shape[0] == 0:
        return np.zeros((0,) + a.shape[1:], dtype=np.float32)
    return np.asarray(soxr.resample(a, sr_in, sr_out, quality="HQ"), dtype=np.float32)


# ----------------------------------------------------------------------------
# Motion-frame grid
# ----------------------------------------------------------------------------

def frame_bounds(n_frames: int, sr: int = SAMPLE_RATE, fps: float = FPS) -> np.ndarray:
    """Sample boundaries (n_frames + 1,) int64: frame k is [b[k], b[k+1])."""
    return np.round(np.arange(n_frames + 1) / fps * sr).astype(np.int64)


def n_motion_frames(n_samples: int, sr: int = SAMPLE_RATE, fps: float = FPS) -> int:
    """Number of motion frames whose first sample lies inside ``n_samples`` audio."""
    if n_samples <= 0:
        return 0
    n = max(int(math.ceil(n_samples / sr * fps)), 1)
    while n > 0 and frame_bounds(n, sr, fps)[n - 1] >= n_samples:
        n -= 1
    while frame_bounds(n + 1, sr, fps)[n] < n_samples:
        n += 1
    return n


def times_to_frames(times: np.ndarray, fps: float = FPS) -> np.ndarray:
    """Motion frames (K,) int64 containing the times ``times`` (s), deduplicated, sorted."""
    t = np.asarray(times, dtype=np.float64)
    return np.unique(np.floor(t * fps + 1e-9).astype(np.int64))


def _zero_phase(sos: np.ndarray, x: np.ndarray) -> np.ndarray:
    """sosfiltfilt with the padding shortened for short signals."""
    if len(x) < 2:
        return x.copy()
    return signal.sosfiltfilt(sos, x, padlen=min(3 * (2 * len(sos) + 1), len(x) - 1))


def _centred_mean(x: np.ndarray, width: int) -> np.ndarray:
    """Moving average of ``x`` over ``width`` samples centred on each sample."""
    c = np.concatenate([[0.0], np.cumsum(x)])
    lo = np.clip(np.arange(len(x)) - width // 2, 0, len(x))
    hi = np.clip(lo + width, 0, len(x))
    return (c[hi] - c[lo]) / np.maximum(hi - lo, 1)


def _frame_count(n_frames, n_samples: int, sr: int, fps: float) -> int:
    """``n_frames`` validated, or :func:`n_motion_frames` when it is None."""
    if n_frames is None:
        return n_motion_frames(n_samples, sr, fps)
    if isinstance(n_frames, bool) or not isinstance(n_frames, (int, np.integer)) or n_frames < 0:
        raise UserError(f"n_frames must be a non-negative integer, got {n_frames!r}")
    return int(n_frames)


def _as_mono(audio) -> np.ndarray:
    a = np.asarray(audio, dtype=np.float32)
    if a.ndim != 1:
        raise UserError(f"audio must be mono (N,), got shape {a.shape}")
    return a


def frame_energy(audio: np.ndarray, sr: int = SAMPLE_RATE, fps: float = FPS,
                 n_frames: int | None = None) -> np.ndarray:
    """RMS energy per motion frame: (T,) float32, same units as the samples.

    Frame k is the RMS of samples [round(k/fps*sr), round((k+1)/fps*sr));
    audio missing past the end counts as zeros (so frames beyond the audio
    are 0).  ``n_frames`` defaults to :func:`n_motion_frames`.
    """
    a = _as_mono(audio).astype(np.float64)
    sr = _check_rate(sr)
    n_frames = _frame_count(n_frames, len(a), sr, fps)
    b = frame_bounds(n_frames, sr, fps)
    padded = np.zeros(max(int(b[-1]), len(a)) + 1)
    padded[1:len(a) + 1] = a * a
    csum = np.cumsum(padded)
    energy = (csum[b[1:]] - csum[b[:-1]]) / np.maximum(np.diff(b), 1)
    return np.sqrt(np.maximum(energy, 0.0)).astype(np.float32)


# ----------------------------------------------------------------------------
# Onsets (spectral flux)
# ----------------------------------------------------------------------------

def _stft_geometry(sr: int) -> tuple[int, int]:
    """(n_fft, hop) for a ~32 ms Hann window and a 10 ms hop."""
    hop = max(int(round(sr * ENVELOPE_HOP_S)), 1)
    n_fft = 1 << max(int(math.ceil(math.log2(0.032 * sr))), 4)
    return n_fft, hop


def spectral_flux(audio: np.ndarray, sr: int = SAMPLE_RATE, *, chunk: int = 2048) -> np.ndarray:
    """Spectral-flux onset envelope at 100 Hz: (M,) float32, M = ceil(N / hop).

    Value j (time j·10 ms) is the mean over frequency bins of the half-wave
    rectified increase of log(1 + 100·|X|) from STFT frame j-1 to frame j
    (32 ms Hann windows centred on j·hop; frame -1 is taken as silence).
    Computed in chunks of ``chunk`` frames, so memory stays bounded for
    long recordings.
    """
    a = _as_mono(audio).astype(np.float64)
    sr = _check_rate(sr)
    n_fft, hop = _stft_geometry(sr)
    m = int(math.ceil(len(a) / hop)) if len(a) else 0
    if m == 0:
        return np.zeros(0, dtype=np.float32)
    padded = np.concatenate([np.zeros(n_fft // 2), a, np.zeros(n_fft)])
    window = np.hanning(n_fft)
    flux = np.empty(m, dtype=np.float64)
    prev = np.zeros(n_fft // 2 + 1)
    for j0 in range(0, m, chunk):
        j1 = min(j0 + chunk, m)
        starts = np.arange(j0, j1) * hop
        frames = padded[starts[:, None] + np.arange(n_fft)[None]] * window
        mag = np.log1p(100.0 * np.abs(np.fft.rfft(frames, axis=1)))
        diff = np.diff(np.vstack([prev[None], mag]), axis=0)
        flux[j0:j1] = np.maximum(diff, 0.0).mean(axis=1)
        prev = mag[-1]
    return flux.astype(np.float32)


def _pool_max(env: np.ndarray, hop_s: float, n_frames: int, fps: float) -> np.ndarray:
    """Max of a fine envelope (time j·hop_s) inside each motion frame."""
    out = np.zeros(n_frames, dtype=np.float32)
    idx = np.floor(np.arange(len(env)) * hop_s * fps + 1e-9).astype(np.int64)
    keep = idx < n_frames
    np.maximum.at(out, idx[keep], env[keep])
    return out


def onset_strength(audio: np.ndarray, sr: int = SAMPLE_RATE, fps: float = FPS,
                   n_frames: int | None = None) -> np.ndarray:
    """Spectral-flux onset strength per motion frame: (T,) float32, >= 0.

    The maximum of :func:`spectral_flux` (100 Hz) over each motion frame;
    units are mean log-magnitude increase per bin.  ``n_frames`` defaults to
    :func:`n_motion_frames`.
    """
    a = _as_mono(audio)
    sr = _check_rate(sr)
    n_frames = _frame_count(n_frames, len(a), sr, fps)
    _, hop = _stft_geometry(sr)
    return _pool_max(spectral_flux(a, sr), hop / sr, n_frames, fps)


def _pick_peaks(env: np.ndarray, hop_s: float, *, delta: float, min_gap_s: float,
                context_s: float = 0.1) -> np.ndarray:
    """Indices of local maxima of ``env`` above its local mean + delta·max."""
    if len(env) == 0 or not np.any(env > 0):
        return np.zeros(0, dtype=np.int64)
    e = env / env.max()
    local_mean = _centred_mean(e, 2 * int(round(context_s / hop_s)) + 1)
    distance = max(int(round(min_gap_s / hop_s)), 1)
    peaks, _ = signal.find_peaks(e, distance=distance)
    return peaks[e[peaks] >= local_mean[peaks] + delta]


def onset_times(audio: np.ndarray, sr: int = SAMPLE_RATE, *, delta: float = 0.07,
                min_gap_s: float = 0.1) -> np.ndarray:
    """Onset times (K,) float64 in seconds, peak-picked from :func:`spectral_flux`.

    A 10 ms envelope value is an onset when it is a local maximum, at least
    ``min_gap_s`` from a larger onset, and exceeds the envelope's ±100 ms
    moving mean by ``delta`` times the envelope's maximum.  Silence gives none.
    """
    sr = _check_rate(sr)
    _, hop = _stft_geometry(sr)
    peaks = _pick_peaks(spectral_flux(audio, sr).astype(np.float64), hop / sr,
                        delta=delta, min_gap_s=min_gap_s)
    return peaks * (hop / sr)


def onset_frames(audio: np.ndarray, sr: int = SAMPLE_RATE, fps: float = FPS, *,
                 delta: float = 0.07, min_gap_s: float = 0.1) -> np.ndarray:
    """Motion frames (K,) int64 that contain an onset of :func:`onset_times`."""
    return times_to_frames(onset_times(audio, sr, delta=delta, min_gap_s=min_gap_s), fps)


# ----------------------------------------------------------------------------
# Syllable nuclei (energy-envelope peaks)
# ----------------------------------------------------------------------------

def speech_envelope(audio: np.ndarray, sr: int = SAMPLE_RATE, *,
                    band_hz: tuple[float, float] = (300.0, 3000.0),
                    smooth_hz: float = 10.0) -> np.ndarray:
    """Smoothed speech-band amplitude envelope at 100 Hz: (M,) float32, M = ceil(N / hop).

    Band-pass ``band_hz`` (4th-order Butterworth, zero phase), rectify,
    average over 10 ms, then zero-phase low-pass at ``smooth_hz`` (syllable
    rates are 3–8 Hz).  Value j is the envelope at time j·10 ms, in sample
    units (mean absolute amplitude).
    """
    a = _as_mono(audio).astype(np.float64)
    sr = _check_rate(sr)
    _, hop = _stft_geometry(sr)
    if len(a) == 0:
        return np.zeros(0, dtype=np.float32)
    sos = signal.butter(4, [band_hz[0], min(band_hz[1], 0.45 * sr)], btype="bandpass", fs=sr, output="sos")
    env = _centred_mean(np.abs(_zero_phase(sos, a)), hop)[::hop]
    fs_env = sr / hop
    if smooth_hz < fs_env / 2:
        env = _zero_phase(signal.butter(2, smooth_hz, btype="lowpass", fs=fs_env, output="sos"), env)
    return np.maximum(env, 0.0).astype(np.float32)


def syllable_peaks(audio: np.ndarray, sr: int = SAMPLE_RATE, *, min_gap_s: float = 0.12,
                   prominence: float = 0.1, floor_db: float = -35.0) -> np.ndarray:
    """Approximate syllable nuclei: times (K,) float64 in seconds.

    Peaks of :func:`speech_envelope` at least ``min_gap_s`` apart, with a
    prominence of at least ``prominence`` times the envelope maximum, and
    louder than ``floor_db`` below that maximum (pauses give no peaks).
    Convert to motion frames with :func:`times_to_frames`.
    """
    sr = _check_rate(sr)
    _, hop = _stft_geometry(sr)
    env = speech_envelope(audio, sr).astype(np.float64)
    if len(env) == 0 or not np.any(env > 0):
        return np.zeros(0, dtype=np.float64)
    e = env / env.max()
    peaks, _ = signal.find_peaks(e, distance=max(int(round(min_gap_s / (hop / sr))), 1),
                                 prominence=prominence, height=10 ** (floor_db / 20))
    return peaks * (hop / sr)
