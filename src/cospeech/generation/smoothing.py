"""Temporal smoothing of the sampled windows: a fixed σ, or matched to the person's own jitter.

The few-step guided sampler leaves more power above 2 Hz in its windows than
real motion has (on the validation people about 2x the real jitter share),
and about the same for every person, while real people differ several-fold
in how smooth they move.  Each sampled (34, 126) window is therefore smoothed
in time before the cross-fade (:func:`smooth_window`), within the window
only, so streaming gains no latency:

* **fixed**: one Gaussian σ for every window (:data:`cospeech.config.DEFAULT_SMOOTH`
  where nothing is known of the person: the prior, a raw embedding);
* **matched** (:func:`matched_smooth_window`): each window gets the smallest σ
  of :data:`cospeech.config.MATCH_SMOOTH_GRID` whose jitter share
  (:func:`window_jitter_share`) is at most a cap, ``c`` times the jitter share
  of the person's enrollment motion (``c`` =
  :data:`cospeech.config.JITTER_MATCH_FACTOR`, chosen on the validation people,
  docs/shipped/smoothing.json).  A person who moves smoothly gets smooth
  motion, a lively one keeps theirs; nothing is trained.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import torch

from .. import FPS
from ..timebase import JITTER_CUTOFF_HZ

__all__ = ["matched_smooth_window", "smooth_window", "window_jitter_share"]


def smooth_window(x: torch.Tensor, sigma: float) -> torch.Tensor:
    """Gaussian temporal smoothing of windows ``x: (B, T, D)`` along T with σ = ``sigma`` frames (15 Hz).

    The kernel ``exp(−k²/2σ²)``, ``|k| <= ceil(3σ)``, normalised to sum 1,
    with the edge frames repeated beyond the window (so a constant window is
    unchanged, up to float rounding).  ``sigma = 0`` returns ``x`` itself.
    Within one window only, so it adds no latency to streaming: the
    window's frames are smoothed before the cross-fade with its neighbours.
    """
    if sigma == 0:
        return x
    k = _kernel(float(sigma), x.dtype).to(x.device)
    r = (len(k) - 1) // 2
    b, n, d = x.shape
    h = x.transpose(1, 2).reshape(b * d, 1, n)
    h = torch.nn.functional.pad(h, (r, r), mode="replicate")
    return torch.nn.functional.conv1d(h, k.view(1, 1, -1)).reshape(b, d, n).transpose(1, 2).contiguous()


@functools.lru_cache(maxsize=64)
def _kernel(sigma: float, dtype: torch.dtype) -> torch.Tensor:
    """The normalised Gaussian of :func:`smooth_window`, built once per (σ, dtype): every window of a
    stream, and every σ a matched window tries, reuses it."""
    r = int(math.ceil(3 * sigma))
    k = torch.arange(-r, r + 1, dtype=torch.float64)
    k = torch.exp(-0.5 * (k / sigma) ** 2)
    return (k / k.sum()).to(dtype)


def window_jitter_share(x: torch.Tensor, cutoff_hz: float = JITTER_CUTOFF_HZ) -> torch.Tensor:
    """Share of each window's power above ``cutoff_hz``: ``x: (B, T, D)`` at 15 Hz -> ``(B,)`` in [0, 1].

    The per-coordinate mean is removed and a Hann taper applied before the
    power spectrum over T (summed over D): without the taper a 34-frame window's
    edges leak a slow gesture's power into every frequency.  A still window
    gives 0.  Computed in float64.
    """
    if x.ndim != 3 or x.shape[1] < 4:
        raise ValueError(f"windows must be (B, T>=4, D), got {tuple(x.shape)}")
    h = x.double() - x.double().mean(dim=1, keepdim=True)
    h = h * torch.hann_window(x.shape[1], periodic=False, dtype=torch.float64, device=x.device)[None, :, None]
    power = (torch.fft.rfft(h, dim=1).abs() ** 2).sum(-1)
    freqs = torch.fft.rfftfreq(x.shape[1], 1.0 / FPS).to(x.device)
    total = power[:, freqs > 0].sum(1)
    return torch.where(total > 0, power[:, freqs > cutoff_hz].sum(1) / total.clamp_min(1e-300),
                       torch.zeros_like(total))


def matched_smooth_window(x: torch.Tensor, cap: float, grid: Sequence[float]) -> tuple[torch.Tensor, list[float]]:
    """Each window of ``x: (B, T, D)`` smoothed with the smallest σ of ``grid`` (ascending, frames) whose
    :func:`window_jitter_share` is at most ``cap``; the largest σ where none is.  Returns the windows and
    the σ each got.  A window already under the cap at ``grid[0] = 0`` is returned unchanged.  The σ are
    tried in order and the first that passes is kept: 0.2 ms a (34, 126) window that passes at σ 0, about
    3 ms one that needs the whole grid (one core), against the 2.27 s the window lasts."""
    out, sigmas = [], []
    for b in range(x.shape[0]):
        xb = x[b:b + 1]
        for sigma in grid:
            y = smooth_window(xb, sigma)
            if float(window_jitter_share(y)[0]) <= cap:
                break
        out.append(y)
        sigmas.append(float(sigma))
    return torch.cat(out), sigmas
