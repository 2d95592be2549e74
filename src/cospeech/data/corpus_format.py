"""Constants and checks of the corpus format, shared by the reader and the writer.

The format itself is described in :mod:`cospeech.data.corpus`
(:class:`~cospeech.data.corpus.Corpus` reads it,
:class:`~cospeech.data.corpus_writer.CorpusWriter` writes it).  This module
holds what both need: the index name and version, the domains, the shard
naming, the float32 layout, :class:`CorpusError` and the per-clip entry
check :func:`check_entry`.
"""

from __future__ import annotations

import re

import numpy as np

from .. import FPS, SAMPLE_RATE
from ..errors import UserError

FORMAT = "cospeech-corpus"
VERSION = 1
INDEX = "corpus.json"
DOMAINS = ("mocap", "quest", "video")
#: Audio and motion of a clip must agree in duration within this (seconds).
DURATION_TOL = 0.1
F32 = np.dtype("<f4")
#: Names of shard files: ``motion-NNNN.f32``, ``audio-NNNN.f32``, ``words-NNNN.jsonl``.
SHARD_RE = re.compile(r"^(motion|audio|words)-(\d+)\.(f32|jsonl)$")


class CorpusError(UserError):
    """A corpus on disk (or a clip given to a writer) is invalid."""


def check_entry(c: dict) -> None:
    """Rates, domain, lengths and duration agreement of one index entry / new clip."""
    if c["fps"] != FPS:
        raise CorpusError(f"motion is {c['fps']} fps, the corpus stores {FPS} fps (resample first)")
    if c["sr"] != SAMPLE_RATE:
        raise CorpusError(f"audio is {c['sr']} Hz, the corpus stores {SAMPLE_RATE} Hz (resample first)")
    if c["domain"] not in DOMAINS:
        raise CorpusError(f"domain {c['domain']!r} is not one of {', '.join(DOMAINS)}")
    for key in ("speaker", "split", "id"):
        if not isinstance(c[key], str) or not c[key]:
            raise CorpusError(f"{key} must be a non-empty string, got {c[key]!r}")
    if not (isinstance(c["n_frames"], int) and c["n_frames"] > 0
            and isinstance(c["n_samples"], int) and c["n_samples"] > 0):
        raise CorpusError(f"bad lengths: {c['n_frames']!r} frames, {c['n_samples']!r} samples")
    tm, ta = c["n_frames"] / FPS, c["n_samples"] / SAMPLE_RATE
    if abs(tm - ta) > DURATION_TOL:
        raise CorpusError(f"audio ({ta:.3f} s, {c['n_samples']} samples) and motion ({tm:.3f} s, "
                          f"{c['n_frames']} frames) disagree in length by more than {DURATION_TOL} s")


__all__ = ["DOMAINS", "DURATION_TOL", "F32", "FORMAT", "INDEX", "SHARD_RE", "VERSION", "CorpusError", "check_entry"]
