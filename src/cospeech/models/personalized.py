"""The personalised denoiser: frozen prior ε_θ + style adapter (paper §IV-C), and the deployable model.

``ε(x_t, t, a, s) = ε_θ(x_t, t, a; b(s), γ_ℓ(s), β_ℓ(s))``.  For composite
classifier-free guidance one denoising step needs three predictions

* ε0 = (null audio context, null style),
* ε1 = (audio context, null style),
* ε2 = (audio context, target style s),

which :meth:`PersonalizedDenoiser.branch_fn` evaluates as **one** batch of
3B, in the order ``[ε0; ε1; ε2]`` along the batch;
:func:`cospeech.diffusion.composite_guidance` combines them as ε̂ = ε0 +
g_a(ε1 − ε0) + g_s(ε2 − ε1).  Audio features are computed once per window,
the style modulation (:meth:`PersonalizedDenoiser.guidance_modulation`)
once per generation call, not per step.

:class:`PersonalizedModel` bundles the style encoder E_φ with the
personalised denoiser, the module of a ``"personalized"`` checkpoint
(``RUN/model.safetensors``, rebuilt by :func:`cospeech.checkpoint.load` with
:func:`build_personalized`).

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

from ..config import Config
from .adapter import StyleAdapter, build_adapter
from .denoiser import Denoiser, StyleModulation, build_denoiser
from .style_encoder import StyleEncoder, build_style_encoder

#: ``branch_fn(x_stacked: (K·B, 34, 126), t_stacked: (K·B,)) -> out_stacked: (K·B, 34, 126)``
BranchFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def freeze_prior(model: "PersonalizedDenoiser") -> "PersonalizedDenoiser":
    """Freeze ``model.prior`` (no gradients, eval mode kept across ``model.train()``); returns ``model``."""
    model.prior.requires_grad_(False)
    model.prior.eval()
    model.prior_frozen = True
    return model


def check_adapter_fits(prior: Denoiser, adapter: StyleAdapter) -> None:
    """ValueError unless ``adapter`` modulates ``prior``'s width and number of blocks."""
    if (adapter.width, adapter.depth) != (prior.width, prior.depth):
        raise ValueError(f"adapter is for width {adapter.width} × {adapter.depth} blocks, "
                         f"prior is {prior.width} × {prior.depth}")


class PersonalizedDenoiser(nn.Module):
    """Prior ``Denoiser`` modulated by a ``StyleAdapter``; frozen prior unless ``freeze=False``."""

    def __init__(self, prior: Denoiser, adapter: StyleAdapter, *, freeze: bool = True) -> None:
        super().__init__()
        check_adapter_fits(prior, adapter)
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

    def guidance_modulation(self, style: torch.Tensor | None, batch: int) -> StyleModulation:
        """The style modulation of the stacked guidance branches of a batch of ``batch`` windows.

        ``style: (B, 256)`` or ``(256,)``: 3 branches ``[ε0; ε1; ε2]``, rows ``(3B,)`` with the null
        style s∅ for ε0 and ε1 and s for ε2; None: 2 branches ``[ε0; ε1]``, both with s∅.  Computed
        through :meth:`style_modulation`, the one door by which a style enters the denoiser (the
        refinement loss uses it through :meth:`forward`).
        """
        if style is None:
            return self.style_modulation(None, 2 * batch)
        dev = self.adapter.null_style.device
        drop = torch.cat([torch.ones(2 * batch, dtype=torch.bool, device=dev),
                          torch.zeros(batch, dtype=torch.bool, device=dev)])
        if style.ndim == 2:
            style = torch.cat([self._style_batch(style, batch, dev)] * 3)
        return self.style_modulation(style, 3 * batch, drop_style=drop)

    @staticmethod
    def branch_fn(net: nn.Module, *, audio_feat: torch.Tensor, seed: torch.Tensor | None,
                  style_mod: StyleModulation | None = None) -> BranchFn:
        """The ONE builder of guidance branches: ``branch_fn(x (K·B, 34, 126), t (K·B,)) -> [ε0; ε1(; ε2)]``.

        ``net``: the inference network, the prior :class:`Denoiser` itself or its bfloat16 and/or
        ``torch.compile`` version (``cospeech.generation.window._inference_net``); it runs in its own
        dtype, inputs and outputs stay in x's dtype (float32).  ``audio_feat: (B, 34, audio_dim)``
        (``encode_audio``, once per window); ``seed: (B, 4, 126)`` model space or None.
        ``style_mod``: :meth:`guidance_modulation` of the style (K = 3: ε2 styled) or of None (K = 2,
        null style), or None for the prior alone (K = 2, no adapter).  Rows ``0:B`` get the learned
        null audio context (ε0), the rest the audio.  ``t``: ``(K·B,)``, ``(B,)`` (repeated) or a
        scalar.  Outputs are the network's own (its ``parameterization``); the combination is
        :func:`cospeech.diffusion.composite_guidance`.
        """
        b = audio_feat.shape[0]
        ref = None if style_mod is None else (
            style_mod.bias if style_mod.bias is not None else (style_mod.gammas or [None])[0])
        rows = 2 * b if ref is None else ref.shape[0]
        if rows % b or rows // b not in (2, 3):
            raise ValueError(f"style_mod is for {rows} rows; expected 2 or 3 branches of batch {b}")
        k = rows // b
        dt = next(net.parameters()).dtype
        dev = audio_feat.device

        def stack(v: torch.Tensor) -> torch.Tensor:
            v = v.to(dt)
            return v.expand(k, *v.shape[1:]) if b == 1 else torch.cat([v] * k)

        af = stack(audio_feat)
        sd = None if seed is None else stack(seed)
        drop_context = torch.zeros(k * b, dtype=torch.bool, device=dev)
        drop_context[:b] = True
        if ref is not None and ref.dtype != dt:  # a bfloat16 network gets a bfloat16 modulation
            style_mod = style_mod.to(dt)

        def fn(x: torch.Tensor, t: torch.Tensor | int | float) -> torch.Tensor:
            if x.shape[0] != k * b:
                raise ValueError(f"branch_fn expects a stacked batch of {k * b} ({k} branches x {b}), "
                                 f"got {x.shape[0]}")
            t = torch.as_tensor(t, device=x.device)
            if t.ndim == 1 and t.shape[0] == b:  # one timestep per window, shared by its branches
                t = t.repeat(k)
            out = net(x.to(dt), t, audio_feat=af, seed=sd, drop_context=drop_context, style_mod=style_mod)
            return out.to(x.dtype)

        fn.branches = k  # type: ignore[attr-defined]
        return fn


def build_personalized(cfg: Config, *, freeze_prior: bool = True) -> "PersonalizedModel":
    """A freshly initialised :class:`PersonalizedModel` for ``cfg`` (adapter heads zero)."""
    den = PersonalizedDenoiser(build_denoiser(cfg), build_adapter(cfg), freeze=freeze_prior)
    return PersonalizedModel(denoiser=den, encoder=build_style_encoder(cfg.style))


class PersonalizedModel(nn.Module):
    """What deployment needs, saved as one checkpoint of kind ``"personalized"``: the style encoder E_φ
    (``encoder``) and the personalised denoiser (``denoiser``: frozen prior + zero-initialised adapter)."""

    def __init__(self, *, denoiser: PersonalizedDenoiser, encoder: StyleEncoder) -> None:
        super().__init__()
        self.denoiser = denoiser
        self.encoder = encoder

    @property
    def prior(self) -> Denoiser:
        return self.denoiser.prior
