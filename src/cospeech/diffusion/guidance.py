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

**Low-pass guidance** (``lowpass`` σ > 0, in frames of the time axis, dim 1 of
``x_t: (B, T, D)``): the same combination with the two *extrapolation* terms
filtered in time by a Gaussian of s.d. σ, the plain conditional prediction ε2 kept
as it is::

    ε̂ = ε2 + (g_a − 1) LP_σ(ε1 − ε0) + (w_s(t) − 1) LP_σ(ε2 − ε1)

(for σ = 0 this is the expression above, rearranged).  Guidance amplifies the
branches' differences at every frequency; at the last, low-noise steps those
differences are mostly frame-to-frame detail, which the scales multiply into
jitter.  LP_σ keeps the gesture band (a constant difference passes exactly;
edges are replicated) and the unguided model's own detail.  σ = 0 (the
default) runs the difference form above, bit for bit as without it.

The default scales (g_a, g_s, g_s_max_t, lowpass) live in
``cospeech.config.DiffusionConfig``; this module takes them as arguments.
The branches may output ε or another parameterization (x̂0, v, EDM): the
weights of ε0, ε1, ε2 sum to one, so the combination commutes with the
affine conversion to ε (:func:`cospeech.diffusion.as_eps_model`).
"""

from __future__ import annotations

import math
from typing import Callable

import torch

from .schedule import EpsModel

Tensor = torch.Tensor
#: ``branch_fn(x_stacked (K*B, ...), t_stacked (K*B,)) -> out_stacked (K*B, ...)``.
BranchFn = Callable[[Tensor, Tensor], Tensor]

__all__ = ["BranchFn", "composite_guidance", "temporal_lowpass"]


def _scale(g: float | Tensor) -> float | Tensor:
    return g.detach() if isinstance(g, Tensor) else float(g)


def _per_example(g: float | Tensor | None, x_t: Tensor) -> float | Tensor | None:
    """A float as it is; a ``(B,)`` tensor of per-example scales as ``(B, 1, ..., 1)`` in x_t's dtype."""
    if not isinstance(g, Tensor):
        return g
    if g.shape != (x_t.shape[0],):
        raise ValueError(f"a tensor guidance scale must have shape ({x_t.shape[0]},), got {tuple(g.shape)}")
    return g.to(x_t.device, x_t.dtype).reshape((-1,) + (1,) * (x_t.dim() - 1))


def _gaussian(sigma: float, device=None, dtype=torch.float64) -> Tensor:
    """The (2r+1,) Gaussian of s.d. ``sigma`` frames, r = ceil(3σ), weights summing to one, computed in ``dtype``."""
    if not (sigma > 0 and math.isfinite(sigma)):
        raise ValueError(f"the low-pass sigma must be a finite number of frames >= 0, got {sigma}")
    r = int(math.ceil(3 * sigma))
    k = torch.exp(-0.5 * (torch.arange(-r, r + 1, device=device, dtype=dtype) / sigma) ** 2)
    return k / k.sum()


def temporal_lowpass(d: Tensor, sigma: float, kernel: Tensor | None = None) -> Tensor:
    """``d: (B, T, D)`` filtered along T by a Gaussian of s.d. ``sigma`` frames (radius ceil(3σ), edges
    replicated, weights summing to one: a constant passes exactly); ``sigma = 0`` returns ``d`` itself.
    ``kernel``: that Gaussian in ``d``'s device and dtype, built once by the caller (:func:`composite_guidance`
    does, per device and dtype)."""
    if sigma == 0:
        return d
    k = _gaussian(sigma, d.device, d.dtype) if kernel is None else kernel
    if d.dim() != 3:
        raise ValueError(f"temporal_lowpass needs (B, T, D), got shape {tuple(d.shape)}")
    r = (k.numel() - 1) // 2
    b, n, c = d.shape
    x = d.transpose(1, 2).reshape(b * c, 1, n)
    x = torch.nn.functional.pad(x, (r, r), mode="replicate")
    y = torch.nn.functional.conv1d(x, k.view(1, 1, -1))
    return y.reshape(b, c, n).transpose(1, 2)


def composite_guidance(branch_fn: BranchFn, g_a: float | Tensor, g_s: float | Tensor | None, *,
                       g_s_max_t: int | None = None, lowpass: float = 0.0) -> EpsModel:
    """``model_fn(x_t, t) = ε0 + g_a(ε1 − ε0) [+ w_s(t)(ε2 − ε1)]`` from ONE call of ``branch_fn``.

    ``g_s``: the style guidance scale, with 3 branches [ε0; ε1; ε2]; None: 2
    branches [ε0; ε1] (no style: ε0 + g_a(ε1 − ε0)).  ``g_s_max_t``: the
    guidance interval of the style term (see the module doc; None = g_s at
    every step).  ``lowpass``: σ in frames of the low-pass guidance (see the module doc; 0 = none;
    needs ``x_t: (B, T, D)``).  ``g_a``/``g_s`` may also be ``(B,)`` tensors, one scale per
    example (guidance distillation trains on many scales in one batch).  ``x_t: (B, ...)``, ``t: (B,)`` long (a scalar is
    broadcast) -> ``(B, ...)`` in ``branch_fn``'s output dtype;
    ``branch_fn`` gets ``(K*B, ...)`` stacked branch-major and must return
    ``(K*B, ...)``.
    """
    k = 2 if g_s is None else 3
    g_a, g_s = _scale(g_a), (None if g_s is None else _scale(g_s))
    if g_s_max_t is not None and g_s is None:
        raise ValueError("g_s_max_t needs the style branch (g_s is None)")
    lowpass = float(lowpass)
    if not (lowpass >= 0 and math.isfinite(lowpass)):
        raise ValueError(f"lowpass must be a finite sigma in frames >= 0, got {lowpass}")
    kernels: dict = {}  # the low-pass Gaussian, built once per (device, dtype) rather than at every step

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
        if lowpass > 0:
            key = (e.device, e.dtype)
            if key not in kernels:
                kernels[key] = _gaussian(lowpass, e.device, e.dtype)
            return _lowpass_combination(e, ga, gs, tb, g_s_max_t, lowpass, kernels[key])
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


def _lowpass_combination(e: Tensor, ga, gs, tb: Tensor, g_s_max_t: int | None, sigma: float,
                         kernel: Tensor) -> Tensor:
    """ε̂ = ε_last + (g_a − 1) LP(ε1 − ε0) [+ (w_s(t) − 1) LP(ε2 − ε1)] from the stacked branches ``e: (K, B, T, D)``."""
    out = e[-1] + (ga - 1) * temporal_lowpass(e[1] - e[0], sigma, kernel)
    if e.shape[0] == 3:
        ws = gs
        if g_s_max_t is not None:  # weight 1 above the interval: no style extrapolation there
            low = (tb <= int(g_s_max_t)).reshape((-1,) + (1,) * (e.dim() - 2)).to(e.device, e.dtype)
            ws = low * gs + (1 - low)
        out = out + (ws - 1) * temporal_lowpass(e[2] - e[1], sigma, kernel)
    return out
