"""Personalization (paper §IV-B/C): the deployable model and one-pass enrollment.

:class:`PersonalizedModel` bundles what deployment needs — the style encoder
E_φ and the personalised denoiser (frozen prior + zero-initialised style
adapter) — in one module, saved as one checkpoint of kind
``"personalized"`` (``RUN/model.safetensors``) that
:func:`cospeech.checkpoint.load` rebuilds with no flags.

Enrollment maps 12 consecutive 34-frame windows (144 frames, 9.6 s at
15 Hz) of a person's motion to a style embedding s ∈ R^256 with one
forward pass of E_φ and no optimisation: s is the mean of the 12 window
embeddings (the paper's "twelve 2.27-s windows"; averaging keeps s on the
same scale as the per-window embeddings the adapter was trained with).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from .config import Config
from .models.adapter import build_adapter
from .models.denoiser import build_denoiser
from .models.personalized import PersonalizedDenoiser
from .models.style_encoder import StyleEncoder, build_style_encoder, embed_recording
from .skeleton import MEAN_DIR_VEC
from .timebase import enrollment_windows


class PersonalizedModel(nn.Module):
    """Style encoder E_φ + personalised denoiser (prior frozen, adapter trainable)."""

    def __init__(self, *, denoiser: PersonalizedDenoiser, encoder: StyleEncoder) -> None:
        super().__init__()
        self.denoiser = denoiser
        self.encoder = encoder

    @property
    def prior(self):
        return self.denoiser.prior


def build_personalized(cfg: Config, *, freeze_prior: bool = True) -> PersonalizedModel:
    """A freshly initialised :class:`PersonalizedModel` for ``cfg`` (adapter heads zero)."""
    den = PersonalizedDenoiser(build_denoiser(cfg), build_adapter(cfg), freeze=freeze_prior)
    return PersonalizedModel(denoiser=den, encoder=build_style_encoder(cfg.style))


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
