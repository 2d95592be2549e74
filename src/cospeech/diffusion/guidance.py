"""The paper's composite classifier-free guidance, as a wrapper that *builds* a sampler ``model_fn``.

A **branch function** evaluates the ``K`` conditioning branches of the
denoiser in one batched call::

    branch_fn(x_stacked, t_stacked) -> out_stacked

with ``x_stacked = cat([x_t] * K, dim=0)`` of shape ``(K*B, ...)`` and
``t_stacked`` the matching ``LongTensor`` ``(K*B,)``, **branch-major**: rows
``k*B:(k+1)*B`` belong to branch ``k``.  Only the caller knows what the
branches mean (which rows get the null audio context or the null style;
:meth:`cospeech.models.PersonalizedDenoiser.branch_fn` builds them); this
module only stacks, calls once, and combines.

The combination (paper Eq. 4, Sec. "Diffusion Model"), with ε0 = (null
audio, null style), ε1 = (audio, null style), ε2 = (audio, target style s)::

    ε̂ = ε0 + g_a (ε1 − ε0) + w_s(t) (ε2 − ε1),    K = 3,
    ε̂ = ε0 + g_a (ε1 − ε0),                        K = 2 (``g_s=None``: no style branch),

evaluated in this difference form and in this order (so when ε2 equals ε1,
as with a zero-initialised adapter, the style term is exactly zero and ε̂
is bit for bit the audio-only result).  The style weight is ``w_s(t) = g_s``
at every step, or, with a **guidance interval** ``g_s_max_t`` (a timestep
index in ``[0, T-1]``, Kynkäänniemi et al. 2024)::

    w_s(t) = g_s  for t <= g_s_max_t   (low noise: the style is amplified)
    w_s(t) = 1    for t >  g_s_max_t   (high noise: the plain style-conditional branch,
                                        ε0 + g_a (ε1 − ε0) + (ε2 − ε1))

The default scales (g_a, g_s, g_s_max_t) live in
``cospeech.config.DiffusionConfig``; this module takes them as arguments.
The branches may output ε or another parameterization (x̂0, v, EDM): the
weights of ε0, ε1, ε2 sum to one, so the combination commutes with the
affine conversion to ε (:func:`cospeech.diffusion.as_eps_model`).
"""

from __future__ import annotations

from typing import Callable

import torch

from .schedule import EpsModel

Tensor = torch.Tensor
#: ``branch_fn(x_stacked (K*B, ...), t_stacked (K*B,)) -> out_stacked (K*B, ...)``.
BranchFn = Callable[[Tensor, Tensor], Tensor]

__all__ = ["BranchFn", "composite_guidance"]


def _scale(g: float | Tensor) -> float | Tensor:
    return g.detach() if isinstance(g, Tensor) else float(g)


def _per_example(g: float | Tensor | None, x_t: Tensor) -> float | Tensor | None:
    """A float as it is; a ``(B,)`` tensor of per-example scales as ``(B, 1, ..., 1)`` in x_t's dtype."""
    if not isinstance(g, Tensor):
        return g
    if g.shape != (x_t.shape[0],):
        raise ValueError(f"a tensor guidance scale must have shape ({x_t.shape[0]},), got {tuple(g.shape)}")
    return g.to(x_t.device, x_t.dtype).reshape((-1,) + (1,) * (x_t.dim() - 1))


def composite_guidance(branch_fn: BranchFn, g_a: float | Tensor, g_s: float | Tensor | None, *,
                       g_s_max_t: int | None = None) -> EpsModel:
    """``model_fn(x_t, t) = ε0 + g_a(ε1 − ε0) [+ w_s(t)(ε2 − ε1)]`` from ONE call of ``branch_fn``.

    ``g_s``: the style guidance scale, with 3 branches [ε0; ε1; ε2]; None: 2
    branches [ε0; ε1] (no style: ε0 + g_a(ε1 − ε0)).  ``g_s_max_t``: the
    guidance interval of the style term (see the module doc; None = g_s at
    every step).  ``g_a``/``g_s`` may also be ``(B,)`` tensors, one scale per
    example (guidance distillation trains on many scales in one batch).  ``x_t: (B, ...)``, ``t: (B,)`` long (a scalar is
    broadcast) -> ``(B, ...)`` in ``branch_fn``'s output dtype;
    ``branch_fn`` gets ``(K*B, ...)`` stacked branch-major and must return
    ``(K*B, ...)``.
    """
    k = 2 if g_s is None else 3
    g_a, g_s = _scale(g_a), (None if g_s is None else _scale(g_s))
    if g_s_max_t is not None and g_s is None:
        raise ValueError("g_s_max_t needs the style branch (g_s is None)")

    def model_fn(x_t: Tensor, t: Tensor) -> Tensor:
        b = x_t.shape[0]
        ga, gs = (_per_example(g, x_t) for g in (g_a, g_s))
        tb = torch.as_tensor(t, device=x_t.device)
        tb = tb.expand(b) if tb.dim() == 0 else tb
        if tb.shape != (b,):
            raise ValueError(f"t must have shape ({b},), got {tuple(tb.shape)}")
        x_stacked, t_stacked = torch.cat([x_t] * k), torch.cat([tb] * k)
        raw = branch_fn(x_stacked, t_stacked)
        if raw.shape != x_stacked.shape:
            raise ValueError(f"branch_fn returned shape {tuple(raw.shape)}, "
                             f"expected {tuple(x_stacked.shape)} ({k} branches x batch {b})")
        e = raw.reshape((k, b) + tuple(x_t.shape[1:]))
        out = e[0] + ga * (e[1] - e[0])
        if k == 3:
            d = e[2] - e[1]
            if g_s_max_t is None:
                out = out + gs * d
            else:
                # per example: g_s·d at low noise, d itself (weight 1, exact) above the interval
                low = (tb <= int(g_s_max_t)).reshape((b,) + (1,) * (x_t.dim() - 1)).to(d.device)
                out = out + torch.where(low, gs * d, d)
        return out

    model_fn.branches = k  # type: ignore[attr-defined]  # for inspection / logs
    return model_fn
