"""Zero-initialised style adapter (paper §IV-C).

A two-layer MLP projects the style embedding ``s`` (256) to 128 dimensions;
linear heads on that projection give

* ``b(s)``: an additive bias after the denoiser's input projection, and
* ``γ_ℓ(s)``, ``β_ℓ(s)`` for every block ℓ: ``h̃_ℓ = h_ℓ ⊙ (1 + γ_ℓ(s)) + β_ℓ(s)``
  applied to the block's first LayerNorm output.

Every head's weight and bias start at exactly zero, so at initialisation
``b = γ_ℓ = β_ℓ = 0`` and the personalised network computes *bit for bit*
the frozen prior.  A learned null style embedding replaces ``s`` where
``drop_style`` is True (10 % of training examples; the ε0 and ε1 guidance
branches at sampling).
"""

from __future__ import annotations

import torch
from torch import nn

from ..config import Config
from .denoiser import StyleModulation


def _zero_linear(d_in: int, d_out: int) -> nn.Linear:
    lin = nn.Linear(d_in, d_out)
    nn.init.zeros_(lin.weight)
    nn.init.zeros_(lin.bias)
    return lin


class StyleAdapter(nn.Module):
    """``s: (B, style_dim)`` -> :class:`StyleModulation` (bias and γ_ℓ, β_ℓ, each ``(B, 1, width)``).

    Args:
        style_dim: size of the style embedding s (256).
        hidden: size of the projected style (128).
        width: the denoiser's token width W.
        depth: the denoiser's number of blocks (one γ_ℓ, β_ℓ pair each).
    """

    def __init__(self, *, style_dim: int = 256, hidden: int = 128, width: int, depth: int) -> None:
        super().__init__()
        self.style_dim, self.hidden, self.width, self.depth = style_dim, hidden, width, depth
        self.mlp = nn.Sequential(nn.Linear(style_dim, hidden), nn.SiLU(), nn.Linear(hidden, hidden))
        self.bias_head = _zero_linear(hidden, width)
        self.gamma_heads = nn.ModuleList(_zero_linear(hidden, width) for _ in range(depth))
        self.beta_heads = nn.ModuleList(_zero_linear(hidden, width) for _ in range(depth))
        #: learned null style embedding (style_dim,), the "no style" condition.
        self.null_style = nn.Parameter(0.02 * torch.randn(style_dim))

    def substitute_null(self, s: torch.Tensor, drop_style: torch.Tensor | None = None) -> torch.Tensor:
        """``s: (B, style_dim)`` with rows where ``drop_style: (B,)`` is True replaced by the null style."""
        if drop_style is None:
            return s
        if drop_style.shape != (s.shape[0],):
            raise ValueError(f"drop_style must be ({s.shape[0]},), got {tuple(drop_style.shape)}")
        return torch.where(drop_style.to(torch.bool)[:, None], self.null_style[None].to(s.dtype), s)

    def forward(self, s: torch.Tensor, drop_style: torch.Tensor | None = None) -> StyleModulation:
        """``s: (B, style_dim)``, ``drop_style: (B,)`` bool or None -> modulation for a batch of B."""
        if s.ndim != 2 or s.shape[1] != self.style_dim:
            raise ValueError(f"style embedding must be (B, {self.style_dim}), got {tuple(s.shape)}")
        p = self.mlp(self.substitute_null(s, drop_style))
        return StyleModulation(
            bias=self.bias_head(p)[:, None],
            gammas=[head(p)[:, None] for head in self.gamma_heads],
            betas=[head(p)[:, None] for head in self.beta_heads],
        )


def build_adapter(cfg: Config) -> StyleAdapter:
    """An adapter for ``cfg``'s denoiser (width, depth) and style embedding size."""
    return StyleAdapter(style_dim=cfg.style.embed_dim, hidden=cfg.adapter.hidden,
                        width=cfg.denoiser.width, depth=cfg.denoiser.depth)
