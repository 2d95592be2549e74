"""Helpers shared by the source adapters: finding companion files, trimming, words, CLI.

Adapters use :func:`index_files` / :func:`companion` to pair a motion file
with its audio (same folder first, else a unique name anywhere under the
root), :func:`trim_to_shorter` for the motion/audio length rule,
:func:`clip_words` for word timings, and :func:`add_common_args` /
:func:`finish` for the options and output every ``prepare`` command shares.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from pathlib import Path

import numpy as np

from ... import FPS, SAMPLE_RATE
from ...errors import UserError
from ...io import atomic_write
from .pipeline import PrepareReport, default_workers

#: A length mismatch between motion and audio above this is reported (seconds).
MISMATCH_WARN_S = 0.5


def trim_to_shorter(dirvec: np.ndarray, audio: np.ndarray, *, fps: int = FPS,
                    sr: int = SAMPLE_RATE, warn_s: float = MISMATCH_WARN_S):
    """Cut motion (T, 126) at ``fps`` and audio (N,) at ``sr`` to the shorter duration.

    Returns ``(dirvec, audio, mismatch_s)``; warns (``UserWarning``) when the
    durations differ by more than ``warn_s`` seconds.
    """
    tm, ta = len(dirvec) / fps, len(audio) / sr
    mismatch = abs(tm - ta)
    if mismatch > warn_s:
        warnings.warn(f"motion ({tm:.2f} s) and audio ({ta:.2f} s) differ by {mismatch:.2f} s; "
                      "trimmed to the shorter", stacklevel=2)
    n_frames = min(len(dirvec), int(math.floor(len(audio) / sr * fps + 1e-9)))
    n_samples = min(len(audio), int(round(n_frames / fps * sr)))
    if n_frames < 1 or n_samples < 1:
        raise UserError(f"nothing left after trimming motion ({tm:.2f} s) and audio ({ta:.2f} s) "
                        "to the shorter")
    return dirvec[:n_frames], audio[:n_samples], round(mismatch, 4)


def clip_words(words, start: float, stop: float):
    """Words ``(word, s, e)`` (seconds) overlapping [start, stop), shifted to start at 0."""
    out = []
    for w, s, e in words:
        s, e = float(s), float(e)
        if e <= start or s >= stop or not (math.isfinite(s) and math.isfinite(e)) or e < s:
            continue
        out.append((str(w), max(s, start) - start, min(e, stop) - start))
    return out


def index_files(root: Path, suffixes) -> dict[str, dict[str, list[Path]]]:
    """Files under ``root`` (one walk) by lower-case suffix, then by stem: ``{".wav": {stem: [paths]}}``."""
    out: dict[str, dict[str, list[Path]]] = {s: {} for s in suffixes}
    for dirpath, _, files in os.walk(root):
        for name in sorted(files):
            p = Path(dirpath) / name
            if p.suffix.lower() in out:
                out[p.suffix.lower()].setdefault(p.stem, []).append(p)
    return out


def companion(path: Path, index: dict[str, list[Path]]) -> Path | None:
    """The file in ``index`` for ``path``'s stem: same folder first, else the only one.

    Raises :class:`UserError` when several folders hold one of that name.
    """
    cands = index.get(path.stem, [])
    same = [c for c in cands if c.parent == path.parent]
    if same:
        return same[0]
    if len(cands) > 1:
        raise UserError(f"several files match {path.stem}: {', '.join(str(c) for c in cands[:3])}")
    return cands[0] if cands else None


def add_common_args(p, *, split: str, mirrored: bool = True) -> None:
    """``--out --split --workers --no-progress --report [--mirrored]`` of every adapter."""
    from ..bvh.to_ted import MIRROR_POLICIES

    p.add_argument("--out", required=True, metavar="CORPUS",
                   help="corpus directory (created, or appended to: items already in it are skipped)")
    p.add_argument("--split", default=split, help=f"split name given to the clips (default {split})")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help=f"worker processes (default: CPUs, at most 8; here {default_workers()})")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--report", metavar="FILE", help="also write the run's report as JSON")
    if mirrored:
        p.add_argument("--mirrored", choices=MIRROR_POLICIES, default="error",
                       help="mirrored takes (left-handed axes or swapped Left/Right names): "
                            "error = skip and report (default), reflect = reflect them, "
                            "swap = swap Left/Right joints")


def finish(report: PrepareReport, args) -> int:
    """Print the summary (and write ``--report``); exit code 0, or 1 if any item failed."""
    print(report.summary())
    if getattr(args, "report", None):
        with atomic_write(Path(args.report), "w") as f:
            json.dump(report.to_json(), f, indent=1)
    return 0 if report.ok else 1
