"""Convolutional encoder over raw 16 kHz speech (DiffGesture's ``WavEncoder`` style).

Four strided 1-D convolutions (kernel 15, strides 5·6·6·6 = 1080 samples per
output step) turn a window's raw waveform into one feature vector per 15 Hz
motion frame.  With the 0.1 s zero padding of the first layer, a 34-frame
window of ``round(34/15·16000) = 36,267`` samples gives exactly 34 steps::

    36267 -> 7891 -> 1313 -> 217 -> 34

For any other length the conv output is aligned to ``n_frames`` exactly:
adaptive average pooling when it is longer, linear interpolation when it is
shorter, nothing at all when it already matches.

Normalisation is GroupNorm rather than DiffGesture's BatchNorm, so features
never depend on which other examples share the batch (the three guidance
branches, a batch of 1 at deployment) and a frozen prior has no running
statistics that could drift if it were left in training mode.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ..timebase import WINDOW

_KERNEL = 15
_STRIDES = (5, 6, 6, 6)
_PAD = 1600  # 0.1 s at 16 kHz on each side, as in DiffGesture


def _groups(channels: int) -> int:
    for g in (8, 4, 2):
        if channels % g == 0:
            return g
    return 1


class AudioEncoder(nn.Module):
    """Raw audio ``(B, S) @ 16 kHz`` -> per-frame features ``(B, n_frames, out_dim)``.

    Args:
        channels: width of the widest (third) conv layer; the layers have
            ``channels//4, channels//2, channels`` channels (``channels=64``
            reproduces DiffGesture's 16-32-64).
        out_dim: feature size per motion frame (32 in the paper).
    """

    def __init__(self, *, channels: int, out_dim: int) -> None:
        super().__init__()
        if channels < 4 or out_dim < 1:
            raise ValueError(f"need channels >= 4 and out_dim >= 1, got {channels}, {out_dim}")
        widths = (max(1, channels // 4), max(1, channels // 2), channels)
        layers: list[nn.Module] = []
        c_in = 1
        for i, (w, s) in enumerate(zip(widths, _STRIDES)):
            layers += [
                nn.Conv1d(c_in, w, _KERNEL, stride=s, padding=_PAD if i == 0 else 0),
                nn.GroupNorm(_groups(w), w),
                nn.LeakyReLU(0.3),
            ]
            c_in = w
        layers.append(nn.Conv1d(c_in, out_dim, _KERNEL, stride=_STRIDES[-1]))
        self.net = nn.Sequential(*layers)
        self.channels = channels
        self.out_dim = out_dim

    def forward(self, audio: torch.Tensor, n_frames: int = WINDOW) -> torch.Tensor:
        """``audio: (B, S)`` mono 16 kHz (S = 36,267 for a 34-frame window) -> ``(B, n_frames, out_dim)``."""
        if audio.ndim != 2:
            raise ValueError(f"audio must be (B, samples), got shape {tuple(audio.shape)}")
        if n_frames < 1:
            raise ValueError(f"n_frames must be >= 1, got {n_frames}")
        h = self.net(audio.unsqueeze(1))  # (B, out_dim, L); L = 34 for 36,267 samples
        length = h.shape[-1]
        if length > n_frames:
            h = F.adaptive_avg_pool1d(h, n_frames)
        elif length < n_frames:
            h = F.interpolate(h, size=n_frames, mode="linear", align_corners=False)
        return h.transpose(1, 2)
