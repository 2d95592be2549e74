"""LoRA on the denoiser's Linear layers: the paper's per-user LoRA baseline.

Each targeted ``nn.Linear`` ``y = W x + c`` becomes ``y = W x + c + (α/r)·B A x``
with ``A: (r, in)`` (Kaiming-uniform) and ``B: (out, r)`` **zero**, so the
wrapped network equals the prior exactly at initialisation.  Every original
parameter of the model is frozen; only the A, B factors train.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import torch
from torch import nn

from .denoiser import Block

#: Linear layers wrapped by default: attention qkv/out and both feed-forward layers.
DEFAULT_TARGETS = ("attn.qkv", "attn.out", "ff.fc1", "ff.fc2")


class LoRALinear(nn.Module):
    """A frozen ``nn.Linear`` plus a trainable rank-``rank`` update (``x: (..., in) -> (..., out)``)."""

    def __init__(self, base: nn.Linear, *, rank: int, alpha: float | None = None, dropout: float = 0.0) -> None:
        super().__init__()
        if rank < 1:
            raise ValueError(f"LoRA rank must be >= 1, got {rank}")
        self.base = base.requires_grad_(False)
        self.rank = rank
        self.scaling = (rank if alpha is None else alpha) / rank
        self.lora_a = nn.Parameter(torch.empty(rank, base.in_features, dtype=base.weight.dtype,
                                               device=base.weight.device))
        self.lora_b = nn.Parameter(torch.zeros(base.out_features, rank, dtype=base.weight.dtype,
                                               device=base.weight.device))
        nn.init.kaiming_uniform_(self.lora_a, a=math.sqrt(5))
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.base(x) + (self.drop(x) @ self.lora_a.T @ self.lora_b.T) * self.scaling


def apply_lora(model: nn.Module, rank: int, *, alpha: float | None = None, dropout: float = 0.0,
               targets: Iterable[str] = DEFAULT_TARGETS) -> nn.Module:
    """Freeze ``model`` and wrap the ``targets`` Linear layers of every denoiser block in LoRA, in place.

    ``model`` is a :class:`~cospeech.models.denoiser.Denoiser` (or any module
    containing its blocks).  Returns ``model``.  Applying twice is an error.
    """
    targets = tuple(targets)
    model.requires_grad_(False)
    blocks = [m for m in model.modules() if isinstance(m, Block)]
    if not blocks:
        raise ValueError("model has no denoiser blocks to adapt")
    for blk in blocks:
        for path in targets:
            parent_path, _, name = path.rpartition(".")
            parent = blk.get_submodule(parent_path) if parent_path else blk
            layer = getattr(parent, name)
            if isinstance(layer, LoRALinear):
                raise ValueError(f"LoRA already applied to {path}")
            if not isinstance(layer, nn.Linear):
                raise ValueError(f"{path} is not an nn.Linear ({type(layer).__name__})")
            setattr(parent, name, LoRALinear(layer, rank=rank, alpha=alpha, dropout=dropout))
    return model


def lora_parameters(model: nn.Module) -> list[nn.Parameter]:
    """The trainable LoRA factors (every A and B) of ``model``."""
    return [p for m in model.modules() if isinstance(m, LoRALinear) for p in (m.lora_a, m.lora_b)]


def lora_state_dict(model: nn.Module) -> dict[str, torch.Tensor]:
    """Only the LoRA factors of ``model`` (a per-user file); load with ``model.load_state_dict(d, strict=False)``."""
    return {k: v for k, v in model.state_dict().items() if k.endswith((".lora_a", ".lora_b"))}
