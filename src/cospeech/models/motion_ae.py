"""Motion autoencoder for the Fréchet Gesture Distance (paper §V-A, "FGD").

The FGD feature extractor of Yoon et al. (2020), as used by DiffGesture
(``EmbeddingNet``: ``PoseEncoderConv`` + ``PoseDecoderConv``), with a
128-D latent instead of 32-D.  Input: a window ``x: (B, 34, 126)`` of
model-space motion (unit dirvecs − ``mean_dir_vec``).

Encoder (``(B, 34, 126) -> (B, latent)``), over time as Conv1d channels::

    Conv1d(126→c1, k3) BN LReLU        34 → 32 frames
    Conv1d(c1→c2, k3) BN LReLU         32 → 30
    Conv1d(c2→c2, k4, s2) BN LReLU     30 → 14   (the downsampling block)
    Conv1d(c2→c3, k3)                  14 → 12
    flatten (c3·12) → Linear 256 BN LReLU → Linear 256 BN LReLU → Linear latent

Decoder (``(B, latent) -> (B, 34, 126)``)::

    Linear 256 BN LReLU → Linear (d0·34) → view (d0, 34)
    ConvT1d(d0→d1, k3) BN LReLU        34 → 36
    ConvT1d(d1→d1, k3) BN LReLU        36 → 38
    Conv1d(d1→d1, k3)                  38 → 36
    Conv1d(d1→126, k3)                 36 → 34

Default widths ``c = (32, 64, 64)`` (the original's 32, 64, 64, 32 with a
wider last block), ``d0 = 16``, ``d1 = 64``.  Leaky ReLUs have slope 0.2
everywhere (the original's ``LeakyReLU(True)`` is a slope of 1, i.e. no
nonlinearity, in its fully connected layers).  BatchNorm uses running
statistics in eval mode, so :meth:`MotionAutoencoder.encode` on one window
does not depend on the rest of the batch.
"""

from __future__ import annotations

import torch
from torch import nn

from ..skeleton import DIM
from ..timebase import WINDOW

#: Latent size of the FGD feature space.
LATENT = 128
_SLOPE = 0.2


def _conv_bn(c_in: int, c_out: int, *, kernel: int = 3, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv1d(c_in, c_out, kernel, stride=stride), nn.BatchNorm1d(c_out),
                         nn.LeakyReLU(_SLOPE, inplace=True))


def _lin_bn(d_in: int, d_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(d_in, d_out), nn.BatchNorm1d(d_out), nn.LeakyReLU(_SLOPE, inplace=True))


def _encoded_frames(frames: int) -> int:
    """Frames left after the encoder's convolutions (34 -> 12)."""
    t = frames - 2 - 2
    t = (t - 4) // 2 + 1
    return t - 2


class MotionAutoencoder(nn.Module):
    """Conv autoencoder over one motion window; :meth:`encode` gives the FGD features.

    ``frames``: window length (34); ``dim``: pose features per frame (126);
    ``latent``: feature size (128); ``enc_channels``: (c1, c2, c3);
    ``dec_channels``: (d0, d1); ``hidden``: width of the fully connected layers.
    The constructor arguments are what a ``"fgd"`` checkpoint stores in
    ``extra["ae"]`` (see :meth:`arch`).
    """

    def __init__(self, *, frames: int = WINDOW, dim: int = DIM, latent: int = LATENT,
                 enc_channels: tuple[int, int, int] | list[int] = (32, 64, 64),
                 dec_channels: tuple[int, int] | list[int] = (16, 64), hidden: int = 256) -> None:
        super().__init__()
        c1, c2, c3 = (int(c) for c in enc_channels)
        d0, d1 = (int(c) for c in dec_channels)
        t = _encoded_frames(int(frames))
        if t < 1:
            raise ValueError(f"windows of {frames} frames are too short for the FGD encoder (need >= 12)")
        self.frames, self.dim, self.latent = int(frames), int(dim), int(latent)
        self._arch = {"frames": self.frames, "dim": self.dim, "latent": self.latent,
                      "enc_channels": [c1, c2, c3], "dec_channels": [d0, d1], "hidden": int(hidden)}
        self.enc_conv = nn.Sequential(_conv_bn(dim, c1), _conv_bn(c1, c2), _conv_bn(c2, c2, kernel=4, stride=2),
                                      nn.Conv1d(c2, c3, 3))
        self.enc_fc = nn.Sequential(_lin_bn(c3 * t, hidden), _lin_bn(hidden, hidden), nn.Linear(hidden, latent))
        self._d0 = d0
        self.dec_fc = nn.Sequential(_lin_bn(latent, hidden), nn.Linear(hidden, d0 * self.frames))
        self.dec_conv = nn.Sequential(
            nn.ConvTranspose1d(d0, d1, 3), nn.BatchNorm1d(d1), nn.LeakyReLU(_SLOPE, inplace=True),
            nn.ConvTranspose1d(d1, d1, 3), nn.BatchNorm1d(d1), nn.LeakyReLU(_SLOPE, inplace=True),
            nn.Conv1d(d1, d1, 3), nn.Conv1d(d1, dim, 3))

    def arch(self) -> dict:
        """The constructor keyword arguments (JSON-able), to rebuild this architecture."""
        return {k: (list(v) if isinstance(v, list) else v) for k, v in self._arch.items()}

    def _check(self, x: torch.Tensor) -> None:
        if x.ndim != 3 or tuple(x.shape[1:]) != (self.frames, self.dim):
            raise ValueError(f"motion autoencoder input must be (B, {self.frames}, {self.dim}), got {tuple(x.shape)}")

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """``x: (B, 34, 126)`` model space (dirvec − mean) -> latent ``(B, 128)``."""
        self._check(x)
        h = self.enc_conv(x.transpose(1, 2))
        return self.enc_fc(h.flatten(1))

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """``z: (B, 128)`` -> reconstruction ``(B, 34, 126)`` in model space."""
        if z.ndim != 2 or z.shape[1] != self.latent:
            raise ValueError(f"latent must be (B, {self.latent}), got {tuple(z.shape)}")
        h = self.dec_fc(z).view(z.shape[0], self._d0, self.frames)
        return self.dec_conv(h).transpose(1, 2)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``x: (B, 34, 126)`` -> (reconstruction ``(B, 34, 126)``, latent ``(B, 128)``)."""
        z = self.encode(x)
        return self.decode(z), z


def build_motion_ae(arch: dict | None = None) -> MotionAutoencoder:
    """A fresh :class:`MotionAutoencoder` from :meth:`MotionAutoencoder.arch` keywords (None = defaults)."""
    return MotionAutoencoder(**dict(arch or {}))
