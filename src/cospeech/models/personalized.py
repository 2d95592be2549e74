"""The personalised denoiser: frozen prior ε_θ + style adapter (paper §III-C).

``ε(x_t, t, a, s) = ε_θ(x_t, t, a; b(s), γ_ℓ(s), β_ℓ(s))``.  For composite
classifier-free guidance one denoising step needs three predictions

* ε0 = (null audio context, null style),
* ε1 = (audio context, null style),
* ε2 = (audio context, target style s),

which :meth:`PersonalizedDenoiser.branch_fn` evaluates as **one** batch of
3B, in the order ``[ε0; ε1; ε2]`` along the batch; the guidance wrapper
combines them as ε̂ = ε0 + g_a(ε1 − ε0) + g_s(ε2 − ε1).  Audio features and
the style modulation are computed once per window, not per step.

Frozen prior and dropout: :func:`freeze_prior` sets ``requires_grad=False``
on every prior parameter *and* keeps the prior in eval mode even when the
personalised model is put in training mode, so the prior's dropout is off
during refinement.  Reasons: the adapter is then trained against the exact
deterministic function it is composed with at sampling time (where ε0/ε1 are
the dropout-free prior); the zero-initialised model equals the prior also
during training; and prior dropout would only add gradient noise, since the
prior's weights cannot adapt to it.  The adapter and the style encoder keep
whatever train/eval mode the caller sets.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

from .adapter import StyleAdapter
from .denoiser import Denoiser, StyleModulation

#: ``branch_fn(x_stacked: (3B, 34, 126), t_stacked: (3B,) or scalar) -> eps_stacked: (3B, 34, 126)``
BranchFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def freeze_prior(model: "PersonalizedDenoiser") -> "PersonalizedDenoiser":
    """Freeze ``model.prior`` (no gradients, eval mode kept across ``model.train()``); returns ``model``."""
    model.prior.requires_grad_(False)
    model.prior.eval()
    model.prior_frozen = True
    return model


class PersonalizedDenoiser(nn.Module):
    """Prior ``Denoiser`` modulated by a ``StyleAdapter``; frozen prior unless ``freeze=False``."""

    def __init__(self, prior: Denoiser, adapter: StyleAdapter, *, freeze: bool = True) -> None:
        super().__init__()
        if (adapter.width, adapter.depth) != (prior.width, prior.depth):
            raise ValueError(f"adapter is for width {adapter.width} × {adapter.depth} blocks, "
                             f"prior is {prior.width} × {prior.depth}")
        self.prior = prior
        self.adapter = adapter
        self.prior_frozen = False
        if freeze:
            freeze_prior(self)

    def train(self, mode: bool = True) -> "PersonalizedDenoiser":
        super().train(mode)
        if self.prior_frozen:
            self.prior.eval()
        return self

    def trainable_parameters(self) -> list[nn.Parameter]:
        """Parameters with ``requires_grad`` (the adapter's, when the prior is frozen)."""
        return [p for p in self.parameters() if p.requires_grad]

    def encode_audio(self, audio: torch.Tensor) -> torch.Tensor:
        """``audio: (B, 36267) @ 16 kHz`` -> ``(B, 34, audio_dim)``."""
        return self.prior.encode_audio(audio)

    def _style_batch(self, style: torch.Tensor | None, b: int, device: torch.device) -> torch.Tensor:
        """``style``: (B, D), (D,) (shared by the batch) or None (null style) -> (B, D)."""
        if style is None:
            return self.adapter.null_style[None].expand(b, -1).to(device)
        if style.ndim == 1:
            style = style[None].expand(b, -1)
        if style.shape != (b, self.adapter.style_dim):
            raise ValueError(f"style must be ({b}, {self.adapter.style_dim}) or ({self.adapter.style_dim},), "
                             f"got {tuple(style.shape)}")
        return style

    def style_modulation(self, style: torch.Tensor | None, batch: int, *,
                         drop_style: torch.Tensor | None = None) -> StyleModulation:
        """Adapter output for a batch: ``style: (B, 256)``, ``(256,)`` or None (= null style s∅)."""
        device = self.adapter.null_style.device
        return self.adapter(self._style_batch(style, batch, device), drop_style)

    def forward(self, x_t: torch.Tensor, t: torch.Tensor | int | float, *, style: torch.Tensor | None = None,
                audio: torch.Tensor | None = None, audio_feat: torch.Tensor | None = None,
                seed: torch.Tensor | None = None, drop_context: torch.Tensor | None = None,
                drop_style: torch.Tensor | None = None, style_mod: StyleModulation | None = None) -> torch.Tensor:
        """ε for ``x_t: (B, 34, 126)`` given style ``s`` (see :meth:`Denoiser.forward` for the rest).

        ``style: (B, 256)`` or ``(256,)``; None = null style for every example;
        ``drop_style: (B,)`` bool substitutes the null style per example.  A
        precomputed ``style_mod`` (from :meth:`style_modulation`) overrides both.
        """
        if style_mod is None:
            style_mod = self.style_modulation(style, x_t.shape[0], drop_style=drop_style)
        return self.prior(x_t, t, audio=audio, audio_feat=audio_feat, seed=seed,
                          drop_context=drop_context, style_mod=style_mod)

    def branch_fn(self, *, style: torch.Tensor, audio: torch.Tensor | None = None,
                  audio_feat: torch.Tensor | None = None, seed: torch.Tensor | None = None) -> BranchFn:
        """Precompute one window's conditions and return ``branch_fn(x3, t3) -> [ε0; ε1; ε2]``.

        ``audio: (B, 36267)`` or ``audio_feat: (B, 34, audio_dim)``; ``seed: (B, 4, 126)``
        or None; ``style: (B, 256)`` or ``(256,)``.  The returned function takes
        ``x3: (3B, 34, 126)`` (x_t stacked 3 times) and ``t3: (3B,)``, ``(B,)``
        or a scalar, and returns ``(3B, 34, 126)``.
        """
        if audio_feat is None:
            if audio is None:
                raise ValueError("branch_fn needs audio or audio_feat")
            audio_feat = self.encode_audio(audio)
        b = audio_feat.shape[0]
        dev = audio_feat.device
        af3 = torch.cat([audio_feat] * 3)
        seed3 = None if seed is None else torch.cat([seed] * 3)
        drop_context = torch.cat([torch.ones(b, dtype=torch.bool, device=dev),
                                  torch.zeros(2 * b, dtype=torch.bool, device=dev)])
        drop_style = torch.cat([torch.ones(2 * b, dtype=torch.bool, device=dev),
                                torch.zeros(b, dtype=torch.bool, device=dev)])
        s = self._style_batch(style, b, dev)
        style_mod = self.adapter(torch.cat([s] * 3), drop_style)

        def fn(x3: torch.Tensor, t3: torch.Tensor | int | float) -> torch.Tensor:
            if x3.shape[0] != 3 * b:
                raise ValueError(f"branch_fn expects a stacked batch of {3 * b}, got {x3.shape[0]}")
            t3 = torch.as_tensor(t3, device=x3.device)
            if t3.ndim == 1 and t3.shape[0] == b:
                t3 = t3.repeat(3)
            return self.prior(x3, t3, audio_feat=af3, seed=seed3, drop_context=drop_context, style_mod=style_mod)

        return fn

    def branches(self, x_t: torch.Tensor, t: torch.Tensor | int | float, *, style: torch.Tensor,
                 audio: torch.Tensor | None = None, audio_feat: torch.Tensor | None = None,
                 seed: torch.Tensor | None = None) -> torch.Tensor:
        """One step's ``[ε0; ε1; ε2]``: ``x_t: (B, 34, 126)`` -> ``(3B, 34, 126)`` (x_t stacked 3 times)."""
        fn = self.branch_fn(style=style, audio=audio, audio_feat=audio_feat, seed=seed)
        t = torch.as_tensor(t, device=x_t.device)
        return fn(torch.cat([x_t] * 3), t)
