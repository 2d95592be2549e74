"""Classifier-free guidance as wrappers that *build* a sampler ``model_fn``.

A **branch function** evaluates ``K`` conditioning branches of the denoiser
in one batched call::

    branch_fn(x_stacked, t_stacked) -> eps_stacked

with ``x_stacked = cat([x_t] * K, dim=0)`` of shape ``(K*B, ...)`` and
``t_stacked`` the matching ``LongTensor`` ``(K*B,)``, **branch-major**: rows
``k*B:(k+1)*B`` belong to branch ``k``.  Only the caller knows what the
branches mean (which rows get null audio or the null style embedding); the
wrappers here only stack, call once, and combine::

    eps_hat = sum_k w_k * eps_k.

Weights that sum to 1 keep ``eps_hat`` an affine combination of the branch
predictions (all wrappers below do).  The returned function has the sampler
signature ``model_fn(x_t, t) -> eps`` (``(B, ...)``, ``(B,)`` -> ``(B, ...)``).

The paper's composite guidance (Sec. "Diffusion Model"), with ``eps0`` =
(null audio, null style), ``eps1`` = (audio, null style), ``eps2`` = (audio,
target style)::

    eps_hat = eps0 + g_a (eps1 - eps0) + g_s (eps2 - eps1)
            = (1 - g_a) eps0 + (g_a - g_s) eps1 + g_s eps2,

``g_a = 1.15``, ``g_s = 6``; the frozen prior alone uses the two-branch
``eps0 + g_a (eps1 - eps0)``.
"""

from __future__ import annotations

from typing import Callable, Sequence

import torch

from .schedule import EpsModel

Tensor = torch.Tensor
#: ``branch_fn(x_stacked (K*B, ...), t_stacked (K*B,)) -> eps_stacked (K*B, ...)``.
BranchFn = Callable[[Tensor, Tensor], Tensor]

__all__ = ["BranchFn", "linear_combination_guidance", "composite_guidance",
           "audio_guidance", "classifier_free", "composite_weights"]


def linear_combination_guidance(branch_fn: BranchFn, weights: Sequence[float]) -> EpsModel:
    """``model_fn(x_t, t) = sum_k weights[k] * eps_k`` from ONE call of ``branch_fn``.

    ``weights``: ``K >= 1`` python floats, one per branch, in branch order.
    ``branch_fn`` receives ``(K*B, ...)`` inputs stacked branch-major (see the
    module doc) and must return ``(K*B, ...)``.  The combination is computed in
    the branch output's dtype, each term multiplied by its weight, so a weight
    vector with a single 1 and zeros returns that branch exactly.
    """
    w = [float(v) for v in weights]
    if not w:
        raise ValueError("weights must name at least one branch")
    k = len(w)

    def model_fn(x_t: Tensor, t: Tensor) -> Tensor:
        b = x_t.shape[0]
        t = torch.as_tensor(t, device=x_t.device)
        if t.dim() == 0:
            t = t.expand(b)
        if t.shape != (b,):
            raise ValueError(f"t must have shape ({b},), got {tuple(t.shape)}")
        x_stacked = torch.cat([x_t] * k, dim=0) if k > 1 else x_t
        t_stacked = torch.cat([t] * k, dim=0) if k > 1 else t
        eps = branch_fn(x_stacked, t_stacked)
        if eps.shape != x_stacked.shape:
            raise ValueError(f"branch_fn returned shape {tuple(eps.shape)}, "
                             f"expected {tuple(x_stacked.shape)} ({k} branches x batch {b})")
        parts = eps.reshape((k, b) + tuple(x_t.shape[1:])).unbind(0)
        out = parts[0] * w[0]
        for wk, ek in zip(w[1:], parts[1:]):
            out = out + ek * wk
        return out

    model_fn.weights = tuple(w)  # type: ignore[attr-defined]  # for inspection / logs
    return model_fn


def composite_weights(g_a: float = 1.15, g_s: float = 6.0) -> tuple[float, float, float]:
    """Branch weights ``(1 - g_a, g_a - g_s, g_s)`` of the paper's composite guidance."""
    return (1.0 - g_a, g_a - g_s, g_s)


def composite_guidance(branch_fn: BranchFn, g_a: float = 1.15, g_s: float = 6.0) -> EpsModel:
    """Paper's ``eps_hat = eps0 + g_a (eps1 - eps0) + g_s (eps2 - eps1)`` in one 3B call.

    Branch order for ``branch_fn``: 0 = (null audio, null style), 1 = (audio,
    null style), 2 = (audio, target style).  ``g_s = 0`` gives
    :func:`audio_guidance`; ``g_a = g_s = 1`` gives ``eps2``.
    """
    return linear_combination_guidance(branch_fn, composite_weights(g_a, g_s))


def classifier_free(branch_fn: BranchFn, scale: float) -> EpsModel:
    """Two-branch guidance ``eps_u + scale (eps_c - eps_u)``; branches (uncond, cond), one 2B call."""
    return linear_combination_guidance(branch_fn, (1.0 - scale, scale))


def audio_guidance(branch_fn: BranchFn, g_a: float = 1.15) -> EpsModel:
    """Audio-only prior guidance ``eps0 + g_a (eps1 - eps0)``, one 2B call.

    Branch order: 0 = null audio (``eps0``), 1 = audio (``eps1``).
    """
    return classifier_free(branch_fn, g_a)
