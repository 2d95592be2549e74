"""The guidance-distilled student: the teacher's composite guidance in ONE forward (issue #20).

The personalized teacher needs three predictions per denoising step (ε0: null
audio, null style; ε1: audio, null style; ε2: audio, style s) and combines
them as ε̂ = ε0 + g_a(ε1 − ε0) + g_s(ε2 − ε1) (paper Eq. 4).  The student

    f_ψ(x_t, t, a, s, g_a, g_s) ≈ ε̂_teacher(x_t, t, a, s; g_a, g_s)

is a copy of the teacher's prior ε_θ and style adapter (both trained now) plus
one of two guidance designs (``GuidedStudent.design``, recorded in the
checkpoint as ``extra["student"]``):

**"heads"** (the default).  The composite rewritten around the style branch,

    ε0 + g_a(ε1 − ε0) + g_s(ε2 − ε1) = ε2 + (g_a − 1)(ε1 − ε0) + (g_s − 1)(ε2 − ε1),

(expand the right side: ε2 + g_aε1 − g_aε0 − ε1 + ε0 + g_sε2 − g_sε1 − ε2 + ε1), is
what the student computes, with the teacher's exact dependence on the scales.  ONE trunk
forward (the copied prior with the style modulation b(s), γ_ℓ(s), β_ℓ(s), i.e. the teacher's
style branch) gives the last block's tokens h ``(B, 34, W)``; z = LN_out(h) feeds three heads::

    main = W_out z                                  (the teacher's own out_proj: ≈ ε2)
    Δa   = Linear(W, W) → GELU → Linear(W, 126) (z)  (≈ ε1 − ε0, the audio-guidance direction)
    Δs   = Linear(W, W) → GELU → Linear(W, 126) (z)  (≈ ε2 − ε1, the style-guidance direction)
    f_ψ  = main + (g_a − 1) Δa + (g_s − 1) Δs       (B, 34, 126)

The last Linear of each Δ head starts at zero, so at initialisation the student is bit for
bit the teacher's style branch ε2.  f_ψ is affine in (g_a, g_s) by construction, so g_a and
g_s stay user inputs that extrapolate the way the teacher's do.  With the null style s∅
(``style=None``) the teacher's guidance is ε0 + g_a(ε1 − ε0) = ε1 + (g_a − 1)(ε1 − ε0): the
trunk runs with s∅ (main ≈ ε1) and the Δs term is dropped (its coefficient is 0: g_s is
ignored, as by the teacher, and the student need not learn that Δs(s∅) = 0).

**"block"**.  As "heads", but Δa gets a transformer block of its own: a copy of the teacher's
last block (no style modulation: ε1 and ε0 are both null-style predictions) over the trunk's
penultimate tokens, then a copy of LN_out and a zero-initialised Linear(W, 126).  The trunk's
last block and the main and Δs heads are unchanged.  Why: ε1 − ε0 compares the audio branch
with the null-context one, which a per-frame MLP on the last tokens of the *styled* trunk could
not learn below t ≈ 300 (relative error > 0.9, docs/shipped/distill/heads/README.md).  Still one
network forward per step, one block longer (depth + 1 blocks of compute).

**"embedding"** (the first run's, kept so its checkpoints load).  A guidance embedding
e(g_a, g_s) (:class:`GuidanceEmbedding`: sinusoidal features → Linear → SiLU → Linear, last
layer zero) added to the adapter's input bias, the output the prior's own::

    h = W_in [x_t | a] + b(s) + e(g_a, g_s) + P + τ(t),  blocks modulated by γ_ℓ(s), β_ℓ(s)

It under-fits the small style term g_s(ε2 − ε1) (docs/shipped/distill/README.md).

Outputs are in the prior's own parameterization (x̂0 for the shipped ``tiny`` models; the
identity holds in any parameterization that is affine in the network output, because the
guidance weights sum to one).  The style embedding s stays an input: a new person enrolls
with one E_φ forward, as before.  What a generation call fixes (the trunk's modulation and
the two coefficients) is a :class:`StudentCondition`, computed once per call
(:meth:`GuidedStudent.condition`).

:class:`DistilledModel` (checkpoint kind ``"distilled"``) bundles the student
with the teacher's style encoder E_φ (unchanged, so styles enrolled with the
teacher stay valid); see :mod:`cospeech.training.recipes.distill`.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import nn

from ..config import Config
from .adapter import StyleAdapter, build_adapter
from .denoiser import Denoiser, StyleModulation, build_denoiser
from .personalized import PersonalizedDenoiser, PersonalizedModel, check_adapter_fits
from .style_encoder import StyleEncoder, build_style_encoder

__all__ = ["DESIGNS", "HEAD_DESIGNS", "BlockGuidanceHeads", "GuidanceEmbedding", "GuidanceHeads", "StudentCondition", "GuidedStudent", "DistilledModel",
           "build_distilled"]

#: the student designs (module doc); a checkpoint without ``extra["student"]`` is an "embedding" one
DESIGNS = ("heads", "block", "embedding")
#: the designs with the three outputs main, Δa, Δs (stage 1 supervises them separately)
HEAD_DESIGNS = ("heads", "block")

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


class GuidanceHeads(nn.Module):
    """The Δa and Δs heads of the "heads" design: ``z = LN_out(h): (B, N, W)`` -> two ``(B, N, 126)``,
    each Linear(W, W), GELU, Linear(W, 126) with the last weight and bias zero (Δ ≡ 0 at init)."""

    def __init__(self, width: int, pose_dim: int) -> None:
        super().__init__()
        self.delta_a = self._head(width, pose_dim)
        self.delta_s = self._head(width, pose_dim)

    @staticmethod
    def _head(width: int, pose_dim: int) -> nn.Sequential:
        head = nn.Sequential(nn.Linear(width, width), nn.GELU(), nn.Linear(width, pose_dim))
        nn.init.zeros_(head[2].weight)
        nn.init.zeros_(head[2].bias)
        return head

    def forward(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.delta_a(z), self.delta_s(z)


class BlockGuidanceHeads(nn.Module):
    """The "block" design's heads: Δa = Linear₀(LN(Block(h_{L−1}))) with its own copy of the teacher's last
    block and LN_out (unmodulated), over the penultimate tokens ``h_{L−1}: (B, N, W)``; Δs as
    :class:`GuidanceHeads` on ``z = LN_out(h_L)``.  Both last Linears start at zero (Δ ≡ 0 at init)."""

    def __init__(self, block: nn.Module, norm: nn.Module, width: int, pose_dim: int) -> None:
        super().__init__()
        self.block_a = copy.deepcopy(block)
        self.norm_a = copy.deepcopy(norm)
        self.out_a = nn.Linear(width, pose_dim)
        nn.init.zeros_(self.out_a.weight)
        nn.init.zeros_(self.out_a.bias)
        self.delta_s = GuidanceHeads._head(width, pose_dim)

    def forward(self, h_pen: torch.Tensor, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.out_a(self.norm_a(self.block_a(h_pen))), self.delta_s(z)


def _scales(g: float | torch.Tensor, b: int, device: torch.device) -> torch.Tensor:
    g = torch.as_tensor(g, dtype=torch.float32, device=device)
    if g.ndim == 0:
        g = g.expand(b)
    if g.shape != (b,):
        raise ValueError(f"a guidance scale must be a number or ({b},), got {tuple(g.shape)}")
    return g


@dataclass
class StudentCondition:
    """What a generation call (or a training batch) fixes for :class:`GuidedStudent`'s forwards.

    ``style_mod``: the trunk's modulation b(s) [+ e(g_a, g_s), "embedding"], γ_ℓ(s), β_ℓ(s), each
    ``(B, 1, W)``.  ``coef_a``, ``coef_s``: ``(B, 1, 1)`` = g_a − 1 and g_s − 1 (0 where the style
    is the null s∅), the "heads" design's coefficients; None for "embedding" (the scales are
    inside ``style_mod``).  A leading 1 instead of B broadcasts."""

    style_mod: StyleModulation
    coef_a: torch.Tensor | None = None
    coef_s: torch.Tensor | None = None

    def to(self, dtype: torch.dtype) -> "StudentCondition":
        """The same condition in ``dtype`` (a bfloat16 copy of the student)."""
        return StudentCondition(self.style_mod.to(dtype), *(None if c is None else c.to(dtype)
                                                           for c in (self.coef_a, self.coef_s)))

    @property
    def dtype(self) -> torch.dtype | None:
        return None if self.style_mod.bias is None else self.style_mod.bias.dtype


class GuidedStudent(nn.Module):
    """One forward = the teacher's guided prediction: ``(x_t, t, audio, seed, s or None, g_a, g_s) -> out``.

    ``prior``/``adapter``: the student's own (trainable) copies; ``design`` "heads" (default: the
    :class:`GuidanceHeads` ``heads``) or "embedding" (the :class:`GuidanceEmbedding` ``guidance``),
    see the module doc.  Dropout is always off (``train()`` keeps every submodule in eval mode):
    the student regresses the teacher's deterministic function, at training as at sampling.
    """

    def __init__(self, prior: Denoiser, adapter: StyleAdapter, guidance: nn.Module | None = None, *,
                 design: str = "heads") -> None:
        super().__init__()
        if design not in DESIGNS:
            raise ValueError(f"unknown student design {design!r} (choose from {', '.join(DESIGNS)})")
        check_adapter_fits(prior, adapter)
        self.design = design
        self.prior = prior
        self.adapter = adapter
        if design == "heads":
            self.heads = guidance if guidance is not None else GuidanceHeads(prior.width, prior.pose_dim)
        elif design == "block":
            self.heads = guidance if guidance is not None else BlockGuidanceHeads(
                prior.blocks[-1], prior.norm_out, prior.width, prior.pose_dim)
        else:
            self.guidance = guidance if guidance is not None else GuidanceEmbedding(prior.width)
        self.eval()

    @classmethod
    def from_teacher(cls, teacher: PersonalizedDenoiser, design: str = "heads") -> "GuidedStudent":
        """Deep copies of the teacher's prior and adapter (trainable) and zero-output guidance parts:
        the student starts as the teacher's style branch ε2, bit for bit."""
        prior, adapter = copy.deepcopy(teacher.prior), copy.deepcopy(teacher.adapter)
        student = cls(prior, adapter, design=design).to(prior.pos_emb.device)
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

    def condition(self, style: torch.Tensor | None, g_a: float | torch.Tensor, g_s: float | torch.Tensor,
                  batch: int, *, null: torch.Tensor | None = None) -> StudentCondition:
        """The :class:`StudentCondition` of a batch: ``style: (B, 256)``, ``(256,)`` or None (s∅ for
        every row); ``null: (B,)`` bool: those rows take s∅ too; ``g_a``, ``g_s``: numbers or ``(B,)``.
        Computed once per generation call at sampling."""
        dev = self.adapter.null_style.device
        if style is None:
            s = self.adapter.null_style[None].expand(batch, -1)
            null = torch.ones(batch, dtype=torch.bool, device=dev)
        else:
            s = style[None].expand(batch, -1) if style.ndim == 1 else style
            if s.shape != (batch, self.adapter.style_dim):
                raise ValueError(f"style must be ({batch}, {self.adapter.style_dim}) or ({self.adapter.style_dim},), "
                                 f"got {tuple(style.shape)}")
            null = torch.zeros(batch, dtype=torch.bool, device=dev) if null is None else null.to(dev, torch.bool)
        mod = self.adapter(s.to(dev), null)
        ga, gs = _scales(g_a, batch, dev), _scales(g_s, batch, dev)
        if self.design == "embedding":
            e = self.guidance(ga, gs)[:, None]
            return StudentCondition(StyleModulation(bias=e if mod.bias is None else mod.bias + e, gammas=mod.gammas,
                                                    betas=mod.betas))
        coef_s = torch.where(null, torch.zeros_like(gs), gs - 1)
        return StudentCondition(mod, (ga - 1)[:, None, None], coef_s[:, None, None])

    def components(self, x_t: torch.Tensor, t: torch.Tensor | int, *, cond: StudentCondition,
                   audio: torch.Tensor | None = None, audio_feat: torch.Tensor | None = None,
                   seed: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The "heads" design's ``(main, Δa, Δs)``, each ``(B, 34, 126)``, of ONE trunk forward
        (stage 1 supervises them separately)."""
        if self.design not in HEAD_DESIGNS:
            raise ValueError(f"a {self.design!r} student has no guidance heads")
        # the trunk's last block run apart, so that "block" can read the penultimate tokens h_pen
        mod, last = cond.style_mod, self.prior.depth - 1
        h_pen = self.prior.hidden(x_t, t, audio=audio, audio_feat=audio_feat, seed=seed, style_mod=mod, blocks=last)
        h = self.prior.blocks[last](h_pen, mod.gammas[last] if mod.gammas else None,
                                    mod.betas[last] if mod.betas else None)
        z = self.prior.norm_out(h)
        d_a, d_s = self.heads(z) if self.design == "heads" else self.heads(h_pen, z)
        return self.prior.out_proj(z), d_a, d_s

    def forward(self, x_t: torch.Tensor, t: torch.Tensor | int, *, g_a: float | torch.Tensor | None = None,
                g_s: float | torch.Tensor | None = None, style: torch.Tensor | None = None,
                audio: torch.Tensor | None = None, audio_feat: torch.Tensor | None = None,
                seed: torch.Tensor | None = None, cond: StudentCondition | None = None) -> torch.Tensor:
        """The guided prediction ``(B, 34, 126)`` for ``x_t: (B, 34, 126)`` at ``t`` (scalar or (B,)), in the
        prior's parameterization.  ``style``: s ``(B, 256)``/``(256,)`` or None (the null style s∅: the
        teacher's audio-only guidance ε0 + g_a(ε1 − ε0)); a precomputed ``cond`` (:meth:`condition`)
        overrides style, g_a and g_s.  Audio and seed as :meth:`Denoiser.forward`.  "heads":
        main + (g_a − 1)Δa + (g_s − 1)Δs, with the Δs term 0 for s∅."""
        if cond is None:
            if g_a is None or g_s is None:
                raise ValueError("give g_a and g_s, or a precomputed cond")
            cond = self.condition(style, g_a, g_s, x_t.shape[0])
        if self.design == "embedding":
            return self.prior(x_t, t, audio=audio, audio_feat=audio_feat, seed=seed, style_mod=cond.style_mod)
        main, d_a, d_s = self.components(x_t, t, cond=cond, audio=audio, audio_feat=audio_feat, seed=seed)
        return main + cond.coef_a * d_a + cond.coef_s * d_s

    @staticmethod
    def net_fn(net: nn.Module, *, audio_feat: torch.Tensor, seed: torch.Tensor | None,
               cond: StudentCondition) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
        """``fn(x (B, 34, 126), t (B,)) -> out``: ONE forward of ``net`` (the student, or its bfloat16 /
        compiled copy) with the precomputed condition; in and out in x's dtype (K = 1 branch: the
        heads share the trunk's forward)."""
        dt = next(net.parameters()).dtype
        af, sd = audio_feat.to(dt), None if seed is None else seed.to(dt)
        c = cond.to(dt) if cond.dtype is not None and cond.dtype != dt else cond

        def fn(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
            return net(x.to(dt), t, audio_feat=af, seed=sd, cond=c).to(x.dtype)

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


def build_distilled(cfg: Config, design: str = "heads") -> DistilledModel:
    """A freshly initialised :class:`DistilledModel` of ``cfg``'s sizes and the student ``design``
    (weights come from a checkpoint)."""
    prior = build_denoiser(cfg)
    return DistilledModel(denoiser=GuidedStudent(prior, build_adapter(cfg), design=design),
                          encoder=build_style_encoder(cfg.style))
