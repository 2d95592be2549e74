"""Style encoders E_φ: a motion window ``X: (B, 34, 126)`` -> style embedding ``s: (B, 256)``.

Three temporal architectures (the paper's encoder-selection ablation):

* :class:`AttentionStyleEncoder` — ZeroEGGS attention, the default:
  Conv1d(126→hidden, k3)+ReLU+LN, Conv1d(hidden→mid, k3)+ReLU+LN, sinusoidal
  positional encoding, one FFT block (4-head self-attention, then a conv
  feed-forward mid→hidden→mid with k3; each residual + LayerNorm), temporal
  mean pooling, linear -> 256.
* :class:`GRUStyleEncoder` — the same two convs, a bidirectional GRU, mean pool.
* :class:`TCNStyleEncoder` — the same two convs, then residual dilated temporal
  convolutions (dilations 1, 2, 4, 8; receptive field 65 frames > one window),
  mean pool.

All three share the two-conv front end, so the encoder-selection ablation
compares only the temporal aggregator (attention, recurrence, dilated convs)
at similar sizes.

Every encoder ends in a deterministic head (``s = W f``) or, with
``variational=True``, a VAE head: μ, log σ², ``s = μ + σ·ε`` in training and
``s = μ`` in eval; :attr:`StyleEncoding.kl` is KL(N(μ, σ²) ‖ N(0, I)) per example.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from ..config import StyleEncoderConfig
from ..errors import UserError
from ..skeleton import DIM


@dataclass
class StyleEncoding:
    """Output of :meth:`StyleEncoder.encode`: ``s``, ``mu``: (B, D); ``logvar``: (B, D) or None."""

    s: torch.Tensor
    mu: torch.Tensor
    logvar: torch.Tensor | None = None

    @property
    def kl(self) -> torch.Tensor:
        """KL(N(μ, σ²) ‖ N(0, I)) per example, ``(B,)``; zeros for a deterministic head."""
        if self.logvar is None:
            return self.mu.new_zeros(self.mu.shape[0])
        return 0.5 * (self.mu.pow(2) + self.logvar.exp() - 1.0 - self.logvar).sum(dim=-1)


def sinusoidal_positions(n: int, dim: int, device: torch.device | None = None) -> torch.Tensor:
    """Transformer sinusoidal positional encoding ``(n, dim)``."""
    pos = torch.arange(n, dtype=torch.float32, device=device)[:, None]
    div = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32, device=device) * (-math.log(10000.0) / dim))
    pe = torch.zeros(n, dim, device=device)
    pe[:, 0::2] = torch.sin(pos * div)
    pe[:, 1::2] = torch.cos(pos * div)[:, : dim // 2]
    return pe


class _ConvReluLN(nn.Module):
    """Conv1d (same length) + ReLU + LayerNorm over channels + dropout, on ``(B, T, C)``."""

    def __init__(self, c_in: int, c_out: int, *, kernel: int = 3, dilation: int = 1, dropout: float) -> None:
        super().__init__()
        self.conv = nn.Conv1d(c_in, c_out, kernel, padding=dilation * (kernel - 1) // 2, dilation=dilation)
        self.norm = nn.LayerNorm(c_out)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.drop(self.norm(F.relu(self.conv(x.transpose(1, 2)).transpose(1, 2))))


class StyleEncoder(nn.Module, abc.ABC):
    """Base class: subclasses define :meth:`features` ``(B, T, 126) -> (B, feat_dim)``."""

    def __init__(self, *, feat_dim: int, embed_dim: int, variational: bool, in_dim: int) -> None:
        super().__init__()
        self.in_dim, self.embed_dim, self.variational = in_dim, embed_dim, variational
        self.mu_head = nn.Linear(feat_dim, embed_dim)
        self.logvar_head = nn.Linear(feat_dim, embed_dim) if variational else None

    @abc.abstractmethod
    def features(self, x: torch.Tensor) -> torch.Tensor:
        """``x: (B, T, 126)`` -> pooled features ``(B, feat_dim)``."""

    def encode(self, x: torch.Tensor) -> StyleEncoding:
        """``x: (B, T, 126)`` (T = 34: one window of mean-subtracted dirvecs) -> :class:`StyleEncoding`."""
        if x.ndim != 3 or x.shape[2] != self.in_dim or x.shape[1] < 1:
            raise ValueError(f"style encoder input must be (B, T, {self.in_dim}), got {tuple(x.shape)}")
        f = self.features(x)
        mu = self.mu_head(f)
        if self.logvar_head is None:
            return StyleEncoding(s=mu, mu=mu)
        logvar = self.logvar_head(f).clamp(-30.0, 20.0)
        s = mu + torch.randn_like(mu) * (0.5 * logvar).exp() if self.training else mu
        return StyleEncoding(s=s, mu=mu, logvar=logvar)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x: (B, 34, 126)`` -> ``s: (B, embed_dim)``."""
        return self.encode(x).s


class AttentionStyleEncoder(StyleEncoder):
    """ZeroEGGS attention encoder (the paper's choice)."""

    def __init__(self, *, hidden: int, mid: int, heads: int, embed_dim: int, variational: bool = False,
                 dropout: float = 0.1, in_dim: int = DIM) -> None:
        super().__init__(feat_dim=mid, embed_dim=embed_dim, variational=variational, in_dim=in_dim)
        if mid % heads:
            raise ValueError(f"mid {mid} is not divisible by heads {heads}")
        self.convs = nn.Sequential(_ConvReluLN(in_dim, hidden, dropout=dropout),
                                   _ConvReluLN(hidden, mid, dropout=dropout))
        self.attn = nn.MultiheadAttention(mid, heads, dropout=dropout, batch_first=True)
        self.norm_attn = nn.LayerNorm(mid)
        self.ff = nn.Sequential(nn.Conv1d(mid, hidden, 3, padding=1), nn.ReLU(), nn.Conv1d(hidden, mid, 3, padding=1))
        self.norm_ff = nn.LayerNorm(mid)
        self.drop = nn.Dropout(dropout)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        h = self.convs(x)
        h = h + sinusoidal_positions(h.shape[1], h.shape[2], h.device)
        a, _ = self.attn(h, h, h, need_weights=False)
        h = self.norm_attn(h + self.drop(a))
        h = self.norm_ff(h + self.drop(self.ff(h.transpose(1, 2)).transpose(1, 2)))
        return h.mean(dim=1)


class GRUStyleEncoder(StyleEncoder):
    """ZeroEGGS recurrent variant: the two temporal convs, a bidirectional GRU, mean pool."""

    def __init__(self, *, hidden: int, mid: int, embed_dim: int, variational: bool = False,
                 dropout: float = 0.1, in_dim: int = DIM) -> None:
        super().__init__(feat_dim=2 * mid, embed_dim=embed_dim, variational=variational, in_dim=in_dim)
        self.convs = nn.Sequential(_ConvReluLN(in_dim, hidden, dropout=dropout),
                                   _ConvReluLN(hidden, mid, dropout=dropout))
        self.gru = nn.GRU(mid, mid, batch_first=True, bidirectional=True)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        out, _ = self.gru(self.convs(x))
        return out.mean(dim=1)


class _TCNBlock(nn.Module):
    def __init__(self, channels: int, dilation: int, dropout: float) -> None:
        super().__init__()
        self.a = _ConvReluLN(channels, channels, dilation=dilation, dropout=dropout)
        self.b = _ConvReluLN(channels, channels, dilation=dilation, dropout=dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.b(self.a(x))


class TCNStyleEncoder(StyleEncoder):
    """Dilated temporal conv net: the two temporal convs, residual blocks at ``mid`` (dilation 1, 2, 4, 8), mean pool."""

    DILATIONS = (1, 2, 4, 8)

    def __init__(self, *, hidden: int, mid: int, embed_dim: int, variational: bool = False,
                 dropout: float = 0.1, in_dim: int = DIM) -> None:
        super().__init__(feat_dim=mid, embed_dim=embed_dim, variational=variational, in_dim=in_dim)
        self.convs = nn.Sequential(_ConvReluLN(in_dim, hidden, dropout=dropout),
                                   _ConvReluLN(hidden, mid, dropout=dropout))
        self.blocks = nn.Sequential(*(_TCNBlock(mid, d, dropout) for d in self.DILATIONS))

    def features(self, x: torch.Tensor) -> torch.Tensor:
        return self.blocks(self.convs(x)).mean(dim=1)


def build_style_encoder(cfg: StyleEncoderConfig, *, in_dim: int = DIM) -> StyleEncoder:
    """The encoder named by ``cfg.kind`` (``attention`` | ``gru`` | ``tcn``) with ``cfg``'s sizes."""
    common = dict(embed_dim=cfg.embed_dim, variational=cfg.variational, dropout=cfg.dropout, in_dim=in_dim)
    if cfg.kind == "attention":
        return AttentionStyleEncoder(hidden=cfg.hidden, mid=cfg.mid, heads=cfg.heads, **common)
    if cfg.kind == "gru":
        return GRUStyleEncoder(hidden=cfg.hidden, mid=cfg.mid, **common)
    if cfg.kind == "tcn":
        return TCNStyleEncoder(hidden=cfg.hidden, mid=cfg.mid, **common)
    raise UserError(f"unknown style encoder kind {cfg.kind!r} (choose from attention, gru, tcn)")


class SpeakerClassifier(nn.Module):
    """Cosine classifier over E_φ's embeddings for the cross-entropy identity warm-up.

    ``logits = scale · cos(s, w_k)`` for each of ``n_speakers`` class vectors
    ``w_k``.  Cosine, not linear: enrollment averages embeddings and both SRA
    and identity matching assign by nearest cosine, so training on angles
    optimises the quantity used downstream, and no class can win merely by
    growing ‖s‖.  ``scale`` defaults to the AdaCos fixed scale
    √2·ln(C−1) (at least 4), which suits C from a few to ~1,200 identities.
    """

    def __init__(self, encoder: StyleEncoder, n_speakers: int, *, scale: float | None = None) -> None:
        super().__init__()
        if n_speakers < 2:
            raise ValueError(f"need at least 2 speakers, got {n_speakers}")
        self.encoder = encoder
        self.weight = nn.Parameter(torch.randn(n_speakers, encoder.embed_dim) / math.sqrt(encoder.embed_dim))
        self.scale = float(scale) if scale is not None else max(4.0, math.sqrt(2.0) * math.log(n_speakers - 1))

    def logits(self, s: torch.Tensor) -> torch.Tensor:
        """``s: (B, D)`` -> ``(B, n_speakers)``."""
        return self.scale * F.normalize(s, dim=-1) @ F.normalize(self.weight, dim=-1).T

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, StyleEncoding]:
        """``x: (B, 34, 126)`` -> (logits ``(B, n_speakers)``, the encoding, whose ``kl`` a VAE loss adds)."""
        enc = self.encoder.encode(x)
        return self.logits(enc.s), enc
