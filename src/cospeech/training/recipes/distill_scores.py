"""The scores of the distributional stage (:mod:`.distill_match`): energy scores of a student's samples at
its teacher's DDPM-500 samples, over the window's features, its arm speeds, its stream's style and posture.

Each is a mean over the batch of (1/m) Σ_j ‖φ(y_j) − φ(z)‖ − ρ/(2m(m−1)) Σ_{j≠k} ‖φ(y_j) − φ(y_k)‖ for
m student samples y of one target z (Gneiting & Raftery 2007; strictly proper at ρ = 1), with norms
√(‖·‖² + 1e-8).  Windows are ``(·, 34, 126)`` direction vectors at 15 Hz.
"""

from __future__ import annotations

import torch
from torch import nn

from ...skeleton import ARM_COLUMNS, N_BONES

#: the feature spaces of the energy score (:func:`match_features`)
MATCH_SPACES = ("window", "bones")

__all__ = ["MATCH_SPACES", "energy_score", "match_features", "arm_speed", "speed_score", "style_score",
           "posture_score"]


def _norm(v: torch.Tensor) -> torch.Tensor:
    return (v.pow(2).sum(dim=-1) + 1e-8).sqrt()


def energy_score(y: torch.Tensor, z: torch.Tensor, repel: float = 1.0) -> torch.Tensor:
    """Mean over the batch of the energy score of the samples ``y: (B, m, D)`` (m >= 2) at the
    observations ``z: (B, D)``: (1/m) Σ_j ‖y_j − z‖ − ρ/(2m(m−1)) Σ_{j≠k} ‖y_j − y_k‖ (module doc),
    ρ = ``repel`` (1: the proper score; ρ < 1 favours a narrower law: for a 1-D Gaussian of s.d. σ the
    minimising s.d. is σρ/√(2 − ρ²), e.g. 0.79σ at ρ = 0.88)."""
    b, m, _ = y.shape
    if m < 2:
        raise ValueError(f"the energy score needs m >= 2 samples per observation, got {m}")
    attract = _norm(y - z[:, None]).mean(dim=1)
    pair = _norm(y[:, :, None] - y[:, None])  # (B, m, m); the diagonal is √1e-8, masked out
    off = ~torch.eye(m, dtype=torch.bool, device=y.device)
    spread = repel * pair[:, off].sum(dim=1) / (2 * m * (m - 1))
    return (attract - spread).mean()


def match_features(x: torch.Tensor, weight: torch.Tensor | None, lam: float | torch.Tensor,
                   space: str = "window") -> torch.Tensor:
    """φ(x) of windows ``x: (B, 34, 126)`` (module doc) as ``(B, G, D)``: ``space`` "window": G = 1,
    D = 34·126 + 33·126 (the whole window and its frame differences); "bones": G = 42 bones, D = 34·3 +
    33·3 (each bone's trajectory and its differences: the energy score then matches every bone's own
    motion, which one score over 8442 dimensions barely constrains).  ``weight``: the arm weighting
    ``(126,)`` or None; ``lam``: the velocity part's factor λ."""
    if space not in MATCH_SPACES:
        raise ValueError(f"unknown match space {space!r} ({', '.join(MATCH_SPACES)})")
    b = x.shape[0]
    w = 1.0 if weight is None else weight.to(x).sqrt()
    xw = x * w
    vel = lam * (xw[:, 1:] - xw[:, :-1])
    if space == "window":
        return torch.cat([xw.flatten(1), vel.flatten(1)], dim=1)[:, None]
    per_bone = lambda v: v.reshape(b, v.shape[1], N_BONES, 3).permute(0, 2, 1, 3).flatten(2)  # noqa: E731
    return torch.cat([per_bone(xw), per_bone(vel)], dim=2)


def _score(y: torch.Tensor, z: torch.Tensor, b: int, m: int, weight, lam, space: str, repel: float = 1.0):
    """The energy score of the student's windows ``y: (B·m, 34, 126)`` (example-major) at the targets
    ``z: (B, 34, 126)``, with the ``attract`` and ``spread`` scalars (module doc)."""
    fy = match_features(y, weight, lam, space)  # (B·m, G, D)
    g_, d_ = fy.shape[1:]
    fy = fy.reshape(b, m, g_, d_).permute(0, 2, 1, 3).reshape(b * g_, m, d_)  # one observation per (window, group)
    fz = match_features(z, weight, lam, space).reshape(b * g_, d_)
    loss = energy_score(fy, fz, repel)
    with torch.no_grad():
        attract = _norm(fy - fz[:, None]).mean()
        off = ~torch.eye(m, dtype=torch.bool, device=y.device)
        spread = _norm(fy[:, :, None] - fy[:, None])[:, off].mean()
    return loss, attract, spread


def arm_speed(x: torch.Tensor) -> torch.Tensor:
    """Per-frame arm speed ‖Δx‖ over :data:`~cospeech.skeleton.ARM_COLUMNS` of windows ``x: (..., 34, 126)``
    as ``(..., 33)``: the speed whose 1-s means the speech-motion coupling correlates with the speech energy."""
    cols = torch.as_tensor(ARM_COLUMNS, device=x.device)
    return _norm((x[..., 1:, :] - x[..., :-1, :]).index_select(-1, cols))


def speed_score(y: torch.Tensor, z: torch.Tensor, b: int, m: int, repel: float) -> torch.Tensor:
    """The energy score of the arm-speed profiles (:func:`arm_speed`) of ``y: (B·m, 34, 126)`` at those of
    ``z: (B, 34, 126)``, both divided by the targets' rms speed (no gradient), so that it is unit-free."""
    sz = arm_speed(z)
    scale = sz.pow(2).mean().sqrt().clamp_min(1e-8).detach()
    return energy_score(arm_speed(y).reshape(b, m, -1) / scale, sz / scale, repel)


def style_score(encoder: nn.Module, ys: list[torch.Tensor], zs: list[torch.Tensor], b: int, m: int,
                repel: float) -> torch.Tensor:
    """The energy score of the streams' styles: ``ys``: the k windows ``(B·m, 34, 126)`` of the students'
    streams, ``zs``: the teacher's ``(B, 34, 126)``; a stream's style is the mean over its windows of the
    frozen ``encoder``'s μ (E_φ, as enrollment averages it), both divided by the targets' rms (no gradient)."""
    ey = torch.stack([encoder.encode(y).mu for y in ys]).mean(dim=0)
    with torch.no_grad():
        ez = torch.stack([encoder.encode(z).mu for z in zs]).mean(dim=0)
        scale = ez.pow(2).mean().sqrt().clamp_min(1e-8)
    return energy_score(ey.reshape(b, m, -1) / scale, ez / scale, repel)


def posture_score(ys: list[torch.Tensor], zs: list[torch.Tensor], b: int, m: int, repel: float) -> torch.Tensor:
    """The energy score of the streams' postures: a stream's mean arm pose over all the frames of its windows
    (``ys``: k windows ``(B·m, 34, 126)``; ``zs``: the teacher's ``(B, 34, 126)``), divided by the rms of
    the targets' postures about their batch mean (no gradient).  Why: the students put each validation
    person's posture 5-7x the teacher's own seed-to-seed error away from the teacher's
    (docs/shipped/distill/match/README.md, session 13)."""
    cols = torch.as_tensor(ARM_COLUMNS, device=ys[0].device)
    py = torch.stack([y.index_select(-1, cols).mean(dim=1) for y in ys]).mean(dim=0)
    with torch.no_grad():
        pz = torch.stack([z.index_select(-1, cols).mean(dim=1) for z in zs]).mean(dim=0)
        scale = (pz - pz.mean(dim=0)).pow(2).mean().sqrt().clamp_min(1e-8)
    return energy_score(py.reshape(b, m, -1) / scale, pz / scale, repel)
