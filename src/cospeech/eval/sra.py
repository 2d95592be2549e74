"""Style Recognition Accuracy (paper §V-A) and the wrong-embedding derangement.

SRA asks an independent judge J (trained only on held-in identities) whom a
window looks like.  For a candidate set C of people, each candidate c gets
a prototype from *real* windows of c that are disjoint from every window
being judged::

    p_c = normalize( mean_{w ∈ W_c} J(w) )          J(w): unit judge embedding

A judged window x is assigned to ĉ(x) = argmax_c cos(J(x), p_c), and

    SRA = |{x : ĉ(x) = target(x)}| / |X|        (a fraction in [0, 1])

pooled over every judged window of every target person (windows are the
paper's granularity: the generator emits 34-frame windows).  Chance is
1/|C|.  For the wrong-embedding control, a window generated for person i
with person π(i)'s style embedding has target i and *owner* π(i); the owner
rate is the same fraction with π(i) in place of i.  π is a derangement (no
fixed points), drawn once from a fixed seed (:func:`derangement`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ..errors import UserError


def _unit(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    return x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1e-12)


def prototype(embeddings: np.ndarray) -> np.ndarray:
    """p_c = normalize(mean of the rows): ``(n, D)`` judge embeddings of one person -> ``(D,)`` unit vector."""
    e = np.asarray(embeddings, dtype=np.float64)
    if e.ndim != 2 or len(e) == 0:
        raise UserError(f"a prototype needs (n>=1, D) embeddings, got {e.shape}")
    return _unit(_unit(e).mean(0))


def prototypes(per_person: Sequence[np.ndarray]) -> np.ndarray:
    """Stack the prototypes of the candidates, in candidate order: ``[(n_c, D)] -> (|C|, D)``."""
    if len(per_person) < 2:
        raise UserError(f"SRA needs at least 2 candidates, got {len(per_person)}")
    return np.stack([prototype(e) for e in per_person])


def assign(embeddings: np.ndarray, protos: np.ndarray) -> np.ndarray:
    """ĉ = argmax_c cos(e, p_c) for each row: ``(N, D), (|C|, D) -> (N,)`` int64 candidate indices."""
    e, p = np.asarray(embeddings, dtype=np.float64), np.asarray(protos, dtype=np.float64)
    if e.ndim != 2 or p.ndim != 2 or e.shape[1] != p.shape[1]:
        raise UserError(f"SRA: embeddings {e.shape} and prototypes {p.shape} do not fit")
    if len(e) == 0:
        return np.zeros(0, dtype=np.int64)
    return np.argmax(_unit(e) @ _unit(p).T, axis=1).astype(np.int64)


def rate(assigned: np.ndarray, target: np.ndarray | int) -> float:
    """Fraction of ``assigned`` equal to ``target`` (an index per row, or one index); NaN when empty."""
    a = np.asarray(assigned, dtype=np.int64).reshape(-1)
    t = np.broadcast_to(np.asarray(target, dtype=np.int64), a.shape)
    return float(np.mean(a == t)) if len(a) else float("nan")


def sra(embeddings: np.ndarray, protos: np.ndarray, target: np.ndarray | int,
        owner: np.ndarray | int | None = None) -> dict:
    """``{"sra": fraction assigned to target}`` (+ ``"owner"``: fraction assigned to ``owner``).

    ``embeddings`` (N, D) of the judged windows, ``protos`` (|C|, D),
    ``target``/``owner``: a candidate index per window (N,) or one for all.
    """
    a = assign(embeddings, protos)
    out = {"sra": rate(a, target)}
    if owner is not None:
        out["owner"] = rate(a, owner)
    return out


def chance(n_candidates: int) -> float:
    """1 / |C|."""
    if n_candidates < 1:
        raise UserError("chance needs at least one candidate")
    return 1.0 / n_candidates


def derangement(n: int, seed: int = 0) -> np.ndarray:
    """A permutation π of ``range(n)`` with π(i) ≠ i for all i, the same for the same (n, seed).

    Uniform over derangements (rejection sampling of uniform permutations
    from ``numpy.random.default_rng(seed)``; about e ≈ 2.7 draws).  n ≥ 2.
    """
    if n < 2:
        raise UserError(f"a derangement needs n >= 2 people, got {n}")
    rng = np.random.default_rng(seed)
    idx = np.arange(n)
    while True:
        p = rng.permutation(n)
        if not np.any(p == idx):
            return p.astype(np.int64)


def mean_sd(values: Sequence[float]) -> tuple[float, float]:
    """(mean, sample s.d. with ddof = 1) of finite values; s.d. NaN for fewer than 2 values."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=np.float64)
    if len(v) == 0:
        return float("nan"), float("nan")
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else float("nan")
