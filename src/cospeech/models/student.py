"""The guidance-distilled student: the teacher's composite guidance in ONE forward (issue #20).

The personalized teacher needs three predictions per denoising step (ε0: null
audio, null style; ε1: audio, null style; ε2: audio, style s) and combines
them as ε̂ = ε0 + g_a(ε1 − ε0) + g_s(ε2 − ε1) (paper Eq. 4).  The student

    f_ψ(x_t, t, a, s, g_a, g_s) ≈ ε̂_teacher(x_t, t, a, s; g_a, g_s)

is a copy of the teacher's prior ε_θ and style adapter (both trained now)
plus a **guidance embedding** e(g_a, g_s): sinusoidal features of each scale
→ Linear → SiLU → Linear (last layer zero), a ``(B, W)`` vector added to the
adapter's input bias b(s) (:class:`~cospeech.models.denoiser.StyleModulation`),
so the :class:`~cospeech.models.denoiser.Denoiser` itself is unchanged::

    h = W_in [x_t | a] + b(s) + e(g_a, g_s) + P + τ(t),  blocks modulated by γ_ℓ(s), β_ℓ(s)

At initialisation e ≡ 0 and the student is bit for bit the teacher's style
branch ε2 (the ``style=None`` student: ε1).  Outputs are in the prior's own
parameterization (x̂0 for the shipped ``tiny`` models).  The style embedding
s stays an input: a new person enrolls with one E_φ forward, as before.

:class:`DistilledModel` (checkpoint kind ``"distilled"``) bundles the student
with the teacher's style encoder E_φ (unchanged, so styles enrolled with the
teacher stay valid); see :mod:`cospeech.training.recipes.distill`.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable

import torch
from torch import nn

from ..config import Config
from .adapter import StyleAdapter, build_adapter
from .denoiser import Denoiser, StyleModulation, build_denoiser
from .personalized import PersonalizedDenoiser, PersonalizedModel, check_adapter_fits
from .style_encoder import StyleEncoder, build_style_encoder

__all__ = ["GuidanceEmbedding", "GuidedStudent", "DistilledModel", "build_distilled"]

#: sinusoidal frequencies per guidance scale (geometric, 1/16 .. 4 rad per unit of scale)
N_FREQS = 8


class GuidanceEmbedding(nn.Module):
    """``(g_a, g_s)`` -> ``(B, W)``: [cos, sin](g · f_k) for 8 frequencies f_k per scale (32 features),
    Linear(32, W), SiLU, Linear(W, W) with weight and bias zero (so e ≡ 0 at initialisation)."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.register_buffer("freqs", torch.exp(torch.linspace(math.log(1 / 16), math.log(4.0), N_FREQS)),
                             persistent=False)
        self.mlp = nn.Sequential(nn.Linear(4 * N_FREQS, width), nn.SiLU(), nn.Linear(width, width))
        nn.init.zeros_(self.mlp[2].weight)
        nn.init.zeros_(self.mlp[2].bias)

    def forward(self, g_a: torch.Tensor, g_s: torch.Tensor) -> torch.Tensor:
        """``g_a``, ``g_s``: ``(B,)`` float -> ``(B, W)``."""
        g = torch.stack([g_a, g_s], dim=-1).to(self.freqs.dtype)  # (B, 2)
        arg = g[..., None] * self.freqs  # (B, 2, F)
        feats = torch.cat([arg.cos(), arg.sin()], dim=-1).reshape(g.shape[0], -1)
        return self.mlp(feats.to(self.mlp[0].weight.dtype))


def _scales(g: float | torch.Tensor, b: int, device: torch.device) -> torch.Tensor:
    g = torch.as_tensor(g, dtype=torch.float32, device=device)
    if g.ndim == 0:
        g = g.expand(b)
    if g.shape != (b,):
        raise ValueError(f"a guidance scale must be a number or ({b},), got {tuple(g.shape)}")
    return g


class GuidedStudent(nn.Module):
    """One forward = the teacher's guided prediction: ``(x_t, t, audio, seed, s or None, g_a, g_s) -> out``.

    ``prior``/``adapter``: the student's own (trainable) copies; ``guidance``:
    its :class:`GuidanceEmbedding`.  Dropout is always off (``train()`` keeps
    every submodule in eval mode): the student regresses the teacher's
    deterministic function, at training as at sampling.
    """

    def __init__(self, prior: Denoiser, adapter: StyleAdapter, guidance: GuidanceEmbedding | None = None) -> None:
        super().__init__()
        check_adapter_fits(prior, adapter)
        self.prior = prior
        self.adapter = adapter
        self.guidance = guidance if guidance is not None else GuidanceEmbedding(prior.width)
        self.eval()

    @classmethod
    def from_teacher(cls, teacher: PersonalizedDenoiser) -> "GuidedStudent":
        """Deep copies of the teacher's prior and adapter (trainable), a zero guidance embedding."""
        prior, adapter = copy.deepcopy(teacher.prior), copy.deepcopy(teacher.adapter)
        student = cls(prior, adapter, GuidanceEmbedding(prior.width).to(prior.pos_emb.device))
        student.requires_grad_(True)
        return student

    def train(self, mode: bool = True) -> "GuidedStudent":
        super().train(False)  # no dropout, ever (see the class doc)
        return self

    @property
    def parameterization(self):
        return self.prior.parameterization

    def encode_audio(self, audio: torch.Tensor) -> torch.Tensor:
        """``audio: (B, 36267) @ 16 kHz`` -> ``(B, 34, audio_dim)``."""
        return self.prior.encode_audio(audio)

    def modulation(self, style: torch.Tensor | None, g_a: float | torch.Tensor, g_s: float | torch.Tensor,
                   batch: int) -> StyleModulation:
        """b(s) + e(g_a, g_s), γ_ℓ(s), β_ℓ(s) for a batch: ``style: (B, 256)``, ``(256,)`` or None (s∅);
        ``g_a``, ``g_s``: numbers or ``(B,)``.  Computed once per generation call at sampling."""
        dev = self.adapter.null_style.device
        if style is None:
            s = self.adapter.null_style[None].expand(batch, -1)
        else:
            s = style[None].expand(batch, -1) if style.ndim == 1 else style
            if s.shape != (batch, self.adapter.style_dim):
                raise ValueError(f"style must be ({batch}, {self.adapter.style_dim}) or ({self.adapter.style_dim},), "
                                 f"got {tuple(style.shape)}")
        mod = self.adapter(s.to(dev))
        e = self.guidance(_scales(g_a, batch, dev), _scales(g_s, batch, dev))[:, None]
        return StyleModulation(bias=e if mod.bias is None else mod.bias + e, gammas=mod.gammas, betas=mod.betas)

    def forward(self, x_t: torch.Tensor, t: torch.Tensor | int, *, g_a: float | torch.Tensor,
                g_s: float | torch.Tensor, style: torch.Tensor | None = None, audio: torch.Tensor | None = None,
                audio_feat: torch.Tensor | None = None, seed: torch.Tensor | None = None,
                style_mod: StyleModulation | None = None) -> torch.Tensor:
        """The guided prediction for ``x_t: (B, 34, 126)`` at ``t`` (scalar or (B,)), in the prior's
        parameterization.  ``style``: s ``(B, 256)``/``(256,)`` or None (the null style s∅: the
        teacher's audio-only guidance ε0 + g_a(ε1 − ε0)); a precomputed ``style_mod``
        (:meth:`modulation`) overrides style, g_a and g_s.  Audio and seed as :meth:`Denoiser.forward`."""
        if style_mod is None:
            style_mod = self.modulation(style, g_a, g_s, x_t.shape[0])
        return self.prior(x_t, t, audio=audio, audio_feat=audio_feat, seed=seed, style_mod=style_mod)

    @staticmethod
    def net_fn(net: nn.Module, *, audio_feat: torch.Tensor, seed: torch.Tensor | None,
               style_mod: StyleModulation) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
        """``fn(x (B, 34, 126), t (B,)) -> out``: ONE forward of ``net`` (the student's prior, or its
        bfloat16 / compiled copy) with the precomputed modulation; in and out in x's dtype (K = 1 branch)."""
        dt = next(net.parameters()).dtype
        af, sd = audio_feat.to(dt), None if seed is None else seed.to(dt)
        mod = style_mod.to(dt) if style_mod.bias is not None and style_mod.bias.dtype != dt else style_mod

        def fn(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
            return net(x.to(dt), t, audio_feat=af, seed=sd, style_mod=mod).to(x.dtype)

        fn.branches = 1  # type: ignore[attr-defined]
        return fn


class DistilledModel(PersonalizedModel):
    """A ``"distilled"`` checkpoint's module: the teacher's style encoder E_φ (``encoder``, unchanged)
    and the :class:`GuidedStudent` (``denoiser``).  A :class:`PersonalizedModel`, so enrollment works
    as with the teacher; generation takes one forward per step (:mod:`cospeech.generation`)."""

    def __init__(self, *, denoiser: GuidedStudent, encoder: StyleEncoder) -> None:
        super().__init__(denoiser=denoiser, encoder=encoder)  # type: ignore[arg-type]

    def train(self, mode: bool = True) -> "DistilledModel":
        super().train(mode)
        self.encoder.eval()  # the teacher's E_φ, never trained here: no dropout in the styles
        return self


def build_distilled(cfg: Config) -> DistilledModel:
    """A freshly initialised :class:`DistilledModel` of ``cfg``'s sizes (weights come from a checkpoint)."""
    prior = build_denoiser(cfg)
    return DistilledModel(denoiser=GuidedStudent(prior, build_adapter(cfg)), encoder=build_style_encoder(cfg.style))
