"""The audio-conditioned Transformer denoiser ε_θ(x_t, t, a) (paper §IV-C).

One token per motion frame.  The per-frame input is DiffGesture's::

    [ x_t (126) | seed pose (126) | seed flag (1) | audio feature (32) ]
                  \\______________ context a (159) _______________/

where the 4 seed (prefix) frames sit at frames 0..3 with flag 1 and the
rest of the seed columns are zero.  For classifier-free guidance a learned
**null context** (same shape as one window's context) replaces the *whole*
context of the examples selected by ``drop_context``.

Token path (pre-norm Transformer)::

    h = W_in [x_t | a]  (+ b(s))  + P  + τ(t)
    block ℓ:  h += Attn( LN₁(h) ⊙ (1 + γ_ℓ(s)) + β_ℓ(s) );   h += FF( LN₂(h) )
    ε = W_out LN(h)

``P`` is a learned positional embedding, ``τ(t)`` an MLP of the sinusoidal
embedding of the timestep, *added to every frame token* (cheaper than an extra
token and it reaches every frame directly).  The style terms ``b``, ``γ_ℓ``,
``β_ℓ`` come from :class:`~cospeech.models.adapter.StyleAdapter` as a
:class:`StyleModulation`; without one the network is the frozen prior.
``t`` is in units of diffusion steps (0..499), integer or fractional
(continuous-time samplers).  DiffGesture embeds β_t instead; for a fixed
schedule β_t is a monotone function of t, so t carries the same information
and keeps the network independent of the schedule (which lives in
``cospeech.diffusion``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

from ..config import AudioEncoderConfig, Config, DenoiserConfig
from ..diffusion.parameterization import Parameterization
from ..skeleton import DIM
from ..timebase import SEED_FRAMES, WINDOW
from .audio_encoder import AudioEncoder


@dataclass
class StyleModulation:
    """Style-adapter outputs consumed by :class:`Denoiser`.

    ``bias``: (B, 1, W) added after the input projection, or None.
    ``gammas``/``betas``: one (B, 1, W) tensor per block ℓ (γ_ℓ, β_ℓ), or empty.
    A leading dimension of 1 instead of B broadcasts over the batch.
    """

    bias: torch.Tensor | None = None
    gammas: list[torch.Tensor] = field(default_factory=list)
    betas: list[torch.Tensor] = field(default_factory=list)

    def to(self, dtype: torch.dtype) -> "StyleModulation":
        """The same modulation in ``dtype`` (e.g. for a bfloat16 copy of the denoiser)."""
        return type(self)(bias=None if self.bias is None else self.bias.to(dtype),
                          gammas=[g.to(dtype) for g in self.gammas], betas=[b.to(dtype) for b in self.betas])


def timestep_embedding(t: torch.Tensor, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    """Sinusoidal embedding of timesteps ``t: (B,)`` (int or float) -> ``(B, dim)``."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    args = t.float()[:, None] * freqs[None]
    emb = torch.cat([torch.cos(args), torch.sin(args)], dim=-1)
    if dim % 2:
        emb = F.pad(emb, (0, 1))
    return emb


class SelfAttention(nn.Module):
    """Multi-head self-attention with plain ``qkv``/``out`` Linear layers (LoRA-wrappable)."""

    def __init__(self, *, width: int, heads: int, dropout: float) -> None:
        super().__init__()
        if width % heads:
            raise ValueError(f"width {width} is not divisible by heads {heads}")
        self.heads = heads
        self.dropout = dropout
        self.qkv = nn.Linear(width, 3 * width)
        self.out = nn.Linear(width, width)
        self.drop = nn.Dropout(dropout)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        """``h: (B, N, W)`` -> ``(B, N, W)``."""
        b, n, w = h.shape
        q, k, v = self.qkv(h).view(b, n, 3, self.heads, w // self.heads).permute(2, 0, 3, 1, 4)
        a = F.scaled_dot_product_attention(q, k, v, dropout_p=self.dropout if self.training else 0.0)
        return self.drop(self.out(a.transpose(1, 2).reshape(b, n, w)))


class FeedForward(nn.Module):
    """``fc1`` (W -> ff_mult·W), GELU, ``fc2`` back to W."""

    def __init__(self, *, width: int, ff_mult: int, dropout: float) -> None:
        super().__init__()
        self.fc1 = nn.Linear(width, ff_mult * width)
        self.fc2 = nn.Linear(ff_mult * width, width)
        self.drop = nn.Dropout(dropout)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return self.drop(self.fc2(self.drop(F.gelu(self.fc1(h)))))


class Block(nn.Module):
    """Pre-norm Transformer block with the AdaLN hook ``LN₁(h)·(1+γ_ℓ) + β_ℓ``."""

    def __init__(self, *, width: int, heads: int, ff_mult: int, dropout: float) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(width)
        self.attn = SelfAttention(width=width, heads=heads, dropout=dropout)
        self.norm2 = nn.LayerNorm(width)
        self.ff = FeedForward(width=width, ff_mult=ff_mult, dropout=dropout)

    def forward(self, h: torch.Tensor, gamma: torch.Tensor | None = None,
                beta: torch.Tensor | None = None) -> torch.Tensor:
        """``h: (B, N, W)``; ``gamma``, ``beta``: (B, 1, W) or None."""
        a = self.norm1(h)
        if gamma is not None:
            a = a * (1 + gamma)
        if beta is not None:
            a = a + beta
        h = h + self.attn(a)
        return h + self.ff(self.norm2(h))


class Denoiser(nn.Module):
    """ε_θ: noisy window ``x_t: (B, 34, 126)`` + timestep + context -> ε ``(B, 34, 126)``.

    Args:
        cfg: Transformer sizes (width, depth, heads, ff_mult, dropout).
        audio_cfg: the audio encoder's sizes (``out_dim`` = audio feature per frame).
        n_frames: frames per window (34); the positional embedding covers this many.
        pose_dim: floats per frame (126 = 42 direction vectors).
        seed_frames: prefix frames placed at the start of the context (4).
        parameterization: what the input x_t and the output mean -- ε
            (``"eps"``, the paper) or another
            :class:`~cospeech.diffusion.Parameterization`; the name ε_θ
            below stands for whichever the output is.
    """

    def __init__(self, *, cfg: DenoiserConfig, audio_cfg: AudioEncoderConfig, n_frames: int = WINDOW,
                 pose_dim: int = DIM, seed_frames: int = SEED_FRAMES,
                 parameterization: Parameterization = Parameterization()) -> None:
        super().__init__()
        if not 0 <= seed_frames <= n_frames:
            raise ValueError(f"seed_frames must be in [0, {n_frames}], got {seed_frames}")
        #: what :meth:`forward` takes and outputs (ε, x0, v or EDM); samplers go through its ``to_eps``.
        self.parameterization = parameterization
        w = cfg.width
        self.cfg, self.audio_cfg = cfg, audio_cfg
        self.width, self.depth = w, cfg.depth
        self.n_frames, self.pose_dim, self.seed_frames = n_frames, pose_dim, seed_frames
        self.audio_dim = audio_cfg.out_dim
        self.context_dim = pose_dim + 1 + self.audio_dim
        self.audio_encoder = AudioEncoder(channels=audio_cfg.channels, out_dim=audio_cfg.out_dim)
        #: learned null context (n_frames, context_dim), replaces the whole context a.
        self.null_context = nn.Parameter(0.02 * torch.randn(n_frames, self.context_dim))
        self.in_proj = nn.Linear(pose_dim + self.context_dim, w)
        self.pos_emb = nn.Parameter(0.02 * torch.randn(1, n_frames, w))
        self.time_mlp = nn.Sequential(nn.Linear(w, w), nn.SiLU(), nn.Linear(w, w))
        self.blocks = nn.ModuleList(
            Block(width=w, heads=cfg.heads, ff_mult=cfg.ff_mult, dropout=cfg.dropout) for _ in range(cfg.depth)
        )
        self.norm_out = nn.LayerNorm(w)
        self.out_proj = nn.Linear(w, pose_dim)

    def encode_audio(self, audio: torch.Tensor, n_frames: int | None = None) -> torch.Tensor:
        """``audio: (B, 36267) @ 16 kHz`` -> ``audio_feat: (B, 34, audio_dim)``; compute once per window."""
        return self.audio_encoder(audio, self.n_frames if n_frames is None else n_frames)

    def build_context(self, audio_feat: torch.Tensor, seed: torch.Tensor | None = None) -> torch.Tensor:
        """Per-frame context a: ``(B, N, 126 + 1 + audio_dim)``.

        ``audio_feat: (B, N, audio_dim)``; ``seed: (B, 4, 126)`` (mean-subtracted
        dirvecs of the prefix) or None (no prefix: seed columns and flag zero).
        """
        b, n, _ = audio_feat.shape
        pose = audio_feat.new_zeros(b, n, self.pose_dim)
        flag = audio_feat.new_zeros(b, n, 1)
        if seed is not None:
            if seed.ndim != 3 or seed.shape[1:] != (self.seed_frames, self.pose_dim) or seed.shape[0] != b:
                raise ValueError(f"seed must be ({b}, {self.seed_frames}, {self.pose_dim}), got {tuple(seed.shape)}")
            pose[:, :self.seed_frames] = seed
            flag[:, :self.seed_frames] = 1.0
        return torch.cat([pose, flag, audio_feat], dim=-1)

    def _time(self, t: torch.Tensor | int | float, b: int, device: torch.device) -> torch.Tensor:
        t = torch.as_tensor(t, device=device)
        if t.ndim == 0:
            t = t.expand(b)
        if t.shape != (b,):
            raise ValueError(f"t must be a scalar or ({b},), got {tuple(t.shape)}")
        # the MLP's own dtype: a bfloat16 copy of the network (fast CPU inference) takes bfloat16
        return self.time_mlp(timestep_embedding(t, self.width).to(self.pos_emb.dtype))

    def forward(self, x_t: torch.Tensor, t: torch.Tensor | int | float, *, audio: torch.Tensor | None = None,
                audio_feat: torch.Tensor | None = None, seed: torch.Tensor | None = None,
                drop_context: torch.Tensor | None = None, style_mod: StyleModulation | None = None) -> torch.Tensor:
        """Predict ε for ``x_t: (B, 34, 126)`` at timestep ``t`` (scalar or (B,)): ``W_out LN(h)`` of
        :meth:`hidden` (same arguments)."""
        return self.out_proj(self.norm_out(self.hidden(x_t, t, audio=audio, audio_feat=audio_feat, seed=seed,
                                                       drop_context=drop_context, style_mod=style_mod)))

    def hidden(self, x_t: torch.Tensor, t: torch.Tensor | int | float, *, audio: torch.Tensor | None = None,
               audio_feat: torch.Tensor | None = None, seed: torch.Tensor | None = None,
               drop_context: torch.Tensor | None = None, style_mod: StyleModulation | None = None,
               blocks: int | None = None) -> torch.Tensor:
        """The last block's tokens h ``(B, 34, W)`` (before ``norm_out``) for ``x_t: (B, 34, 126)`` at ``t``;
        with ``blocks = k``, the tokens after the first k blocks (``blocks = depth``: the same as None).

        Give the audio as raw ``audio: (B, 36267) @ 16 kHz`` or, inside a sampler,
        as precomputed ``audio_feat: (B, 34, audio_dim)`` (:meth:`encode_audio`).
        ``seed: (B, 4, 126)`` or None.  ``drop_context: (B,)`` bool: those examples
        get the learned null context instead of (seed, flag, audio); audio may be
        omitted when every example is dropped.  ``style_mod``: adapter output
        (bias (B,1,W), γ_ℓ and β_ℓ (B,1,W)); None = the prior.
        """
        if x_t.ndim != 3 or x_t.shape[2] != self.pose_dim or x_t.shape[1] > self.n_frames:
            raise ValueError(f"x_t must be (B, <= {self.n_frames}, {self.pose_dim}), got {tuple(x_t.shape)}")
        b, n, _ = x_t.shape
        if audio_feat is None and audio is not None:
            audio_feat = self.encode_audio(audio, n)
        if audio_feat is None:
            if drop_context is None or not bool(drop_context.all()):
                raise ValueError("audio or audio_feat is required unless drop_context is True for every example")
            audio_feat = x_t.new_zeros(b, n, self.audio_dim)
        if audio_feat.shape != (b, n, self.audio_dim):
            raise ValueError(f"audio_feat must be ({b}, {n}, {self.audio_dim}), got {tuple(audio_feat.shape)}")
        ctx = self.build_context(audio_feat, seed)
        if drop_context is not None:
            if drop_context.shape != (b,):
                raise ValueError(f"drop_context must be ({b},), got {tuple(drop_context.shape)}")
            ctx = torch.where(drop_context.to(torch.bool)[:, None, None], self.null_context[None, :n], ctx)
        h = self.in_proj(torch.cat([x_t, ctx], dim=-1))
        if style_mod is not None and style_mod.bias is not None:
            h = h + style_mod.bias
        h = h + self.pos_emb[:, :n] + self._time(t, b, x_t.device)[:, None]
        gammas = style_mod.gammas if style_mod is not None else []
        betas = style_mod.betas if style_mod is not None else []
        if gammas and len(gammas) != self.depth or betas and len(betas) != self.depth:
            raise ValueError(f"style modulation needs {self.depth} γ/β per block, got {len(gammas)}/{len(betas)}")
        if blocks is not None and not 0 <= blocks <= self.depth:
            raise ValueError(f"blocks must be in [0, {self.depth}], got {blocks}")
        for i, blk in enumerate(self.blocks[:blocks]):
            h = blk(h, gammas[i] if gammas else None, betas[i] if betas else None)
        return h


def build_denoiser(cfg: Config) -> Denoiser:
    """The prior ε_θ with ``cfg.denoiser`` and ``cfg.audio`` sizes (34 frames, 126-D poses, 4 seed frames)
    and the parameterization ``cfg.diffusion.prediction`` (σ_d = ``cfg.diffusion.sigma_data``)."""
    return Denoiser(cfg=cfg.denoiser, audio_cfg=cfg.audio, parameterization=parameterization_of(cfg))


def parameterization_of(cfg: Config) -> Parameterization:
    """The :class:`~cospeech.diffusion.Parameterization` of ``cfg.diffusion``."""
    return Parameterization(cfg.diffusion.prediction, cfg.diffusion.sigma_data)
