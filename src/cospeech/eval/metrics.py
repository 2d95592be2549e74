"""Motion metrics that need no trained model."""

from __future__ import annotations

import numpy as np

from ..errors import UserError


def jerk(x: np.ndarray) -> float:
    """Mean jerk of a direction-vector sequence (paper Eq. 1).

    ``j(X) = mean_t ||Δ³ x_t||_2`` with ``x``: (T, D) dirvecs (T ≥ 4) and
    Δ³ the third temporal difference, in dirvec units per frame³ (no fps
    scaling, as in the paper).
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or len(x) < 4:
        raise UserError(f"jerk needs a (T>=4, D) sequence, got shape {x.shape}")
    d3 = np.diff(x, n=3, axis=0)
    return float(np.linalg.norm(d3, axis=1).mean())


def mean_speed(x: np.ndarray) -> float:
    """Mean ||Δx_t||_2 per frame of a (T, D) sequence."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or len(x) < 2:
        raise UserError(f"speed needs a (T>=2, D) sequence, got shape {x.shape}")
    return float(np.linalg.norm(np.diff(x, axis=0), axis=1).mean())
