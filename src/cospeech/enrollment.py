"""Enrollment (paper §IV-C): 9.6 s of a person's motion -> their style embedding s, one forward pass.

A recording (anything :func:`cospeech.data.recording.load_recording` reads,
a :class:`~cospeech.data.recording.Recording`, or a (T, 126) unit-dirvec
array at 15 Hz) gives one 144-frame span (:func:`enrollment_start`: 9.6 s
of valid frames), cut into 12 consecutive 34-frame windows with stride 10
(:func:`enrollment_windows`, the paper's "twelve 2.27-s windows").  The
style encoder E_φ of the personalized model maps the model-space windows
(``dirvec − mean_dir_vec``) to 12 embeddings and s ∈ R^256 is their mean
(:func:`embed_recording`; μ for a VAE head, eval mode, no gradients): the
mean keeps s on the scale of the per-window embeddings the adapter was
trained with.  No optimisation.

* :func:`enroll` -- the array level: (T, 126) dirvecs -> s (256,) float32;
* :func:`enroll_style` -- a recording -> a :class:`~cospeech.style.Style`
  with the model's fingerprint and the provenance of s (``cospeech enroll``,
  :meth:`cospeech.GesturePipeline.enroll`).
"""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np
import torch

from . import FPS, __version__
from .checkpoint import CheckpointInfo, load
from .data.recording import Recording, load_recording
from .errors import UserError
from .io import validate_dirvec
from .models import (AttentionStyleEncoder, GRUStyleEncoder, PersonalizedModel, StyleEncoder,
                     TCNStyleEncoder)
from .skeleton import MEAN_DIR_VEC
from .style import Style, model_fingerprint, utc_timestamp
from .timebase import ENROLL_FRAMES, ENROLL_WINDOWS, motion_windows

__all__ = ["embed_recording", "enroll", "enroll_style", "enrollment_jitter", "enrollment_span", "enrollment_start",
           "enrollment_windows"]


def enrollment_windows(dirvec: np.ndarray, start: int = 0) -> np.ndarray:
    """12 consecutive windows ``(12, 34, 126)`` (stride 10) from frames ``[start, start + 144)`` of ``dirvec``.

    Raises :class:`UserError` when the recording is shorter than 144 frames
    (9.6 s at 15 Hz) from ``start``.
    """
    w = motion_windows(enrollment_span(dirvec, start))
    assert len(w) == ENROLL_WINDOWS
    return w


@torch.no_grad()
def embed_recording(encoder: StyleEncoder, windows: torch.Tensor) -> torch.Tensor:
    """``windows: (N, 34, 126)`` model space (12 consecutive windows) -> ``s: (embed_dim,)``.

    The mean over windows of the deterministic embedding (μ for a VAE head),
    computed in eval mode; the encoder's train/eval mode is restored after.
    """
    if windows.ndim != 3 or windows.shape[0] < 1:
        raise ValueError(f"windows must be (N, T, {encoder.in_dim}) with N >= 1, got {tuple(windows.shape)}")
    was_training = encoder.training
    encoder.eval()
    try:
        return encoder.encode(windows).mu.mean(dim=0)
    finally:
        encoder.train(was_training)


def enroll(model: PersonalizedModel | StyleEncoder, dirvec: np.ndarray, *, start: int = 0,
           mean_dir_vec: np.ndarray | None = None) -> np.ndarray:
    """Style embedding s (256,) float32 from 144 frames of unit dirvecs (T, 126) @ 15 Hz.

    Uses frames ``[start, start + 144)`` (12 windows, stride 10); a shorter
    recording is a :class:`~cospeech.errors.UserError`.  ``mean_dir_vec`` is
    the model's normaliser (from its checkpoint; the package constant by
    default).  One forward pass of E_φ over the 12 windows, no gradients.
    """
    encoder = model.encoder if isinstance(model, PersonalizedModel) else model
    mean = MEAN_DIR_VEC if mean_dir_vec is None else np.asarray(mean_dir_vec, np.float32)
    windows = enrollment_windows(np.asarray(dirvec, np.float32), start) - mean
    device = next(encoder.parameters()).device
    s = embed_recording(encoder, torch.from_numpy(np.ascontiguousarray(windows, np.float32)).to(device))
    return s.detach().cpu().numpy().astype(np.float32)


def enrollment_jitter(dirvec: np.ndarray, start: int = 0) -> float:
    """Jitter share (0..1) of frames ``[start, start + 144)`` of ``dirvec`` (T, 126) @ 15 Hz: the share of
    the enrolled motion's power above 2 Hz (:func:`cospeech.eval.metrics.jitter_share`), which the matched
    smoothing caps a generated window by (:mod:`cospeech.generation.smoothing`)."""
    from .eval.metrics import jitter_share
    return jitter_share(enrollment_span(dirvec, start))


def enrollment_span(dirvec: np.ndarray, start: int = 0) -> np.ndarray:
    """Frames ``[start, start + 144)`` of ``dirvec``; a :class:`UserError` when fewer remain."""
    dirvec = np.asarray(dirvec)
    have = len(dirvec) - start
    if have < ENROLL_FRAMES:
        raise UserError(f"enrollment needs {ENROLL_FRAMES} frames ({ENROLL_FRAMES / FPS:.1f} s at "
                        f"{FPS} Hz) but the recording has {max(have, 0)} ({max(have, 0) / FPS:.1f} s)")
    return dirvec[start:start + ENROLL_FRAMES]


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) runs of True in ``mask``."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(d[::2].tolist(), d[1::2].tolist()))


def enrollment_start(rec: Recording, start_s: float | None = None, frames: int = ENROLL_FRAMES) -> int:
    """First frame of the ``frames``-long (144 = 9.6 s) span of ``rec`` used for enrollment.

    ``start_s`` (seconds from the recording's first frame) asks for a
    particular span; None takes the first span of valid frames.  A
    :class:`UserError` when the recording (or the rest of it after
    ``start_s``) is shorter than 144 frames, or the span crosses invalid
    frames (Quest: excluded or untracked).
    """
    n, secs = rec.n_frames, frames / FPS
    if start_s is not None:
        if not np.isfinite(start_s) or start_s < 0:
            raise UserError(f"--start must be a non-negative number of seconds, got {start_s}")
        start = int(round(start_s * FPS))
        if start + frames > n:
            have = max(n - start, 0)
            raise UserError(f"enrollment needs {frames} frames ({secs:.1f} s at {FPS} Hz) from {start_s:g} s, "
                            f"but {rec.source} has {have} frames ({have / FPS:.1f} s) after it "
                            f"({n / FPS:.1f} s in all)")
        bad = np.flatnonzero(~rec.valid[start:start + frames])
        if len(bad):
            raise UserError(f"{rec.source}: frames {start + bad[0]}..{start + bad[-1]} of the span "
                            f"{start_s:g}-{start_s + secs:g} s are excluded or untracked; choose another --start")
        return start
    if n < frames:
        raise UserError(f"enrollment needs {frames} frames ({secs:.1f} s at {FPS} Hz) but {rec.source} "
                        f"has {n} ({n / FPS:.1f} s)")
    for a, b in _runs(rec.valid):
        if b - a >= frames:
            return a
    longest = max((b - a for a, b in _runs(rec.valid)), default=0)
    raise UserError(f"{rec.source}: no {secs:.1f} s stretch of valid frames (longest {longest / FPS:.1f} s; "
                    "the rest is excluded or untracked)")


def _encoder_info(model: PersonalizedModel) -> dict:
    enc = model.encoder
    kind = {AttentionStyleEncoder: "attention", GRUStyleEncoder: "gru", TCNStyleEncoder: "tcn"}.get(
        type(enc), type(enc).__name__)
    return {"kind": kind, "variational": bool(enc.variational), "embed_dim": int(enc.embed_dim)}


def enroll_style(model: Any, recording: Any, *, start_s: float | None = None,
                 speaker: str | None = None, info: CheckpointInfo | None = None, device: str = "cpu") -> Style:
    """Enroll a person: 144 frames (9.6 s @ 15 Hz) of ``recording`` -> :class:`~cospeech.style.Style`.

    ``model``: a personalized run/checkpoint path or a loaded
    :class:`~cospeech.models.PersonalizedModel`.  ``recording``: a
    :class:`~cospeech.data.recording.Recording`, a (T, 126) unit-dirvec array at
    15 Hz, or anything :func:`~cospeech.data.recording.load_recording` takes.
    ``start_s``: where the span starts (s; default: the first valid span,
    :func:`enrollment_start`).  One forward pass of E_φ over the 12 windows,
    no optimisation; ``provenance["enroll_seconds"]`` is its wall time.
    ``speaker`` overrides the recording's own speaker id.  ``info``: the
    :class:`~cospeech.checkpoint.CheckpointInfo` of an in-memory model (its
    fingerprint and normaliser; without it the weights are hashed and the
    package mean is used).
    """
    if isinstance(model, (str, os.PathLike)):
        net, info = load(model, device=device, kinds=("personalized", "distilled"))
    else:
        net = model
    if not isinstance(net, PersonalizedModel):
        raise UserError(f"enrollment needs a PersonalizedModel, got {type(net).__name__}")
    if isinstance(recording, np.ndarray):
        rec = Recording(validate_dirvec(recording), "array", "<array>")
    else:
        rec = recording if isinstance(recording, Recording) else load_recording(recording)
    start = enrollment_start(rec, start_s)
    mean = info.mean_dir_vec if info is not None else MEAN_DIR_VEC
    t0 = time.perf_counter()
    s = enroll(net, rec.dirvec, start=start, mean_dir_vec=mean)
    dt = time.perf_counter() - t0
    fp = info.fingerprint if info is not None else model_fingerprint(net)
    end = start + ENROLL_FRAMES
    prov = {"kind": "enrollment",
            "source": {"path": rec.source, "kind": rec.kind, "fps_in": rec.fps_in, **rec.meta},
            "frames": [start, end], "seconds": [round(start / FPS, 4), round(end / FPS, 4)],
            "speaker": speaker if speaker is not None else rec.speaker, "encoder": _encoder_info(net),
            "model": str(info.path) if info is not None else None, "cospeech_version": __version__,
            "created": utc_timestamp(), "enroll_seconds": round(dt, 6)}
    return Style(s, fp, prov, jitter=enrollment_jitter(rec.dirvec, start))
