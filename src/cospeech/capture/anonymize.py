"""Shareable copies of takes: identifying metadata removed, voice transformed.

``cospeech capture export SESSION --out DIR --anonymize`` writes a new
session folder ``DIR`` with

* a fresh random id and no creation/finish times, user agent, speaker code
  or client details (``device``, ``created_utc``, ``finished_utc``,
  ``speaker``, ``client`` are dropped; ``anonymized`` records what was done);
* the motion unchanged (gesture data is what is shared);
* the voice transformed by :func:`transform_voice`: pitch shifted by
  ``pitch_semitones`` and the spectral envelope (formants) scaled by
  ``formant_ratio``, with the duration — and so the timing of every syllable
  against the gestures — unchanged to the sample.

The transform is a disguise against casual recognition, not a guarantee:
it is deterministic and roughly invertible by someone who knows the
settings, so keep those private when that matters.

Method: a phase vocoder stretches time by the pitch ratio ``p`` and
resampling by ``1/p`` restores the duration (pitch and formants × ``p``);
then each STFT frame's cepstrally smoothed envelope is re-warped so the
formants end up × ``formant_ratio`` instead.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import soxr

from ..errors import UserError
from ..io import atomic_dir
from .folder import new_id, read_meta, write_session
from .session import AUDIO, MOTION

N_FFT, HOP = 1024, 256
#: Cepstral coefficients kept for the spectral envelope (at 16–48 kHz).
LIFTER = 40
DEFAULT_PITCH_SEMITONES = 3.0
DEFAULT_FORMANT_RATIO = 1.12
#: Block length and cross-fade (s) for long recordings.
BLOCK_S, FADE_S = 20.0, 0.25
_DROP = ("device", "created_utc", "finished_utc", "speaker", "client")


def _stft(x: np.ndarray) -> np.ndarray:
    w = np.hanning(N_FFT + 1)[:-1]
    pad = np.concatenate([np.zeros(N_FFT), x, np.zeros(N_FFT)])
    n = 1 + (len(pad) - N_FFT) // HOP
    idx = np.arange(N_FFT)[None] + HOP * np.arange(n)[:, None]
    return np.fft.rfft(pad[idx] * w, axis=1)


def _istft(S: np.ndarray, length: int, hop: int = HOP) -> np.ndarray:
    w = np.hanning(N_FFT + 1)[:-1]
    frames = np.fft.irfft(S, n=N_FFT, axis=1) * w
    out = np.zeros(hop * (len(S) - 1) + N_FFT)
    norm = np.zeros_like(out)
    for i, f in enumerate(frames):
        out[i * hop:i * hop + N_FFT] += f
        norm[i * hop:i * hop + N_FFT] += w * w
    out = out / np.maximum(norm, 1e-8)
    return out[N_FFT:N_FFT + length]


def time_stretch(x: np.ndarray, factor: float) -> np.ndarray:
    """Phase-vocoder time stretch: the output lasts ``factor`` times as long."""
    S = _stft(x)
    steps = np.arange(0, len(S) - 1, 1.0 / factor)
    omega = 2 * np.pi * HOP * np.arange(S.shape[1]) / N_FFT
    phase = np.angle(S[0])
    out = np.empty((len(steps), S.shape[1]), dtype=complex)
    for k, st in enumerate(steps):
        i = int(st)
        frac = st - i
        mag = (1 - frac) * np.abs(S[i]) + frac * np.abs(S[i + 1])
        out[k] = mag * np.exp(1j * phase)
        dphi = np.angle(S[i + 1]) - np.angle(S[i]) - omega
        phase = phase + omega + (dphi - 2 * np.pi * np.round(dphi / (2 * np.pi)))
    return _istft(out, int(round(len(x) * factor)) + N_FFT)[:int(round(len(x) * factor))]


def _envelope(mag: np.ndarray) -> np.ndarray:
    """Cepstrally smoothed log-magnitude envelope per frame."""
    cep = np.fft.irfft(np.log(np.maximum(mag, 1e-9)), axis=1)
    cep[:, LIFTER:-LIFTER] = 0.0
    return np.fft.rfft(cep, axis=1).real


def _shift_block(x: np.ndarray, sr: int, p: float, formant_ratio: float) -> np.ndarray:
    """Pitch × ``p``, formants × ``formant_ratio``; same length as ``x``."""
    y = time_stretch(x, p)
    y = np.asarray(soxr.resample(y, sr * p, sr, quality="HQ"), dtype=np.float64)
    y = np.pad(y, (0, max(0, len(x) - len(y))))[:len(x)]
    S = _stft(y)
    env = _envelope(np.abs(S))
    warp = p / formant_ratio  # target envelope at f = current envelope at f * warp
    bins = np.arange(S.shape[1])
    src = np.clip(bins * warp, 0, S.shape[1] - 1)
    target = np.stack([np.interp(src, bins, e) for e in env])
    return _istft(S * np.exp(np.clip(target - env, -6.0, 6.0)), len(x))


def transform_voice(audio: np.ndarray, sr: int, *, pitch_semitones: float = DEFAULT_PITCH_SEMITONES,
                    formant_ratio: float = DEFAULT_FORMANT_RATIO) -> np.ndarray:
    """Pitch- and formant-shifted copy of mono ``audio`` (N,) with exactly N samples.

    ``pitch_semitones`` shifts the fundamental (e.g. +3); ``formant_ratio``
    scales the spectral envelope (1.0 keeps formants where they were).  Long
    recordings are processed in :data:`BLOCK_S` blocks cross-faded over
    :data:`FADE_S`, so memory stays bounded.  The peak level is kept.
    """
    x = np.asarray(audio, dtype=np.float64)
    if x.ndim != 1 or not np.all(np.isfinite(x)):
        raise UserError("transform_voice needs finite mono audio (N,)")
    if not (-12 <= pitch_semitones <= 12 and 0.7 <= formant_ratio <= 1.4):
        raise UserError("pitch must be within ±12 semitones and the formant ratio within 0.7–1.4")
    if len(x) < N_FFT:
        return x.astype(np.float32)
    p = 2.0 ** (pitch_semitones / 12.0)
    block, fade = int(BLOCK_S * sr), int(FADE_S * sr)
    out = np.zeros_like(x)
    if len(x) <= block + fade:
        out = _shift_block(x, sr, p, formant_ratio)
    else:
        ramp = np.linspace(0.0, 1.0, fade)
        for a in range(0, len(x), block):
            lo, hi = max(a - fade, 0), min(a + block, len(x))
            y = _shift_block(x[lo:hi], sr, p, formant_ratio)
            if lo > 0:  # cross-fade with the previous block's tail
                y[:fade] *= ramp
                out[lo:lo + fade] *= 1.0 - ramp
            out[lo:hi] += y
    peak_in, peak_out = np.max(np.abs(x)), np.max(np.abs(out))
    if peak_out > 0:
        out *= min(peak_in, 0.99) / peak_out
    return out.astype(np.float32)


def export_session(session, out, *, anonymize: bool = True,
                   pitch_semitones: float = DEFAULT_PITCH_SEMITONES,
                   formant_ratio: float = DEFAULT_FORMANT_RATIO) -> Path:
    """Write a copy of ``session`` at ``out`` (a new folder); returns it.

    With ``anonymize`` the copy has identifying metadata removed and the
    voice transformed (see the module docstring); without, it is verbatim.
    The folder appears atomically.
    """
    import soundfile as sf

    session, out = Path(session), Path(out)
    meta = read_meta(session)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UserError(f"{out} already exists and is not empty")
    if not out.parent.is_dir():
        raise UserError(f"output directory does not exist: {out.parent}")
    if out.exists():
        out.rmdir()
    if not anonymize:
        with atomic_dir(out, prefix=f".export-{out.name}-") as tmp:
            shutil.copytree(session, tmp, dirs_exist_ok=True)
        return out
    data, sr = sf.read(str(session / AUDIO), dtype="float32", always_2d=True)
    voice = transform_voice(data.mean(axis=1), sr, pitch_semitones=pitch_semitones,
                            formant_ratio=formant_ratio)
    pcm = (np.clip(voice, -1, 1) * 32767).round().astype("<i2").tobytes()
    clean = {k: v for k, v in meta.items() if k not in _DROP + ("format", "schema_version", "motion", "audio")}
    clean["id"] = new_id()
    clean["speaker"] = None
    clean["anonymized"] = {"metadata_removed": list(_DROP),
                           "voice": {"method": "phase-vocoder pitch shift + cepstral formant warp",
                                     "pitch_semitones": pitch_semitones, "formant_ratio": formant_ratio,
                                     "duration_preserved": True}}

    def motion():
        with open(session / MOTION, "rb") as f:
            while block := f.read(1 << 24):
                while not block.endswith(b"\n"):
                    more = f.read(1 << 16)
                    if not more:
                        break
                    block += more
                yield block
    write_session(out, {**clean, "audio": {"sample_rate": sr}}, motion(), [pcm])
    return out
