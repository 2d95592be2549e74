"""Checks that a synthetic world (:mod:`cospeech.data.world`) behaves like real co-speech data.

Three measurements, each made without the project's learned models:

* :func:`jerk_by_domain` — capture smoothness per domain (paper Eq. 1);
* :func:`identity_probe` — a nearest-centroid classifier on hand-made
  per-window statistics (wrist height, spread, speed per hand, elbow bend,
  finger curl, head motion) identifies speakers from windows of clips it
  never saw: identity must be in the motion, but not trivially;
* :func:`energy_speed_correlation` — across windows, motion speed should
  rise with audio energy (speech drives gesture).
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from ..skeleton import JOINT, dirvec_to_positions
from ..timebase import STRIDE, WINDOW, audio_start, motion_windows, window_starts
from .metrics import jerk


def jerk_by_domain(corpus, *, max_clips: int = 200) -> dict[str, float]:
    """Mean clip jerk per domain (averaged over at most ``max_clips`` clips each)."""
    acc: dict[str, list[float]] = defaultdict(list)
    for clip in corpus.clips():
        if len(acc[clip.domain]) < max_clips and len(clip.dirvec) >= 4:
            acc[clip.domain].append(jerk(clip.dirvec))
    return {d: float(np.mean(v)) for d, v in sorted(acc.items())}


def window_features(windows: np.ndarray) -> np.ndarray:
    """Hand-made statistics of motion windows (N, 34, 126) -> (N, F)."""
    N = len(windows)
    pos = dirvec_to_positions(windows.reshape(-1, 126)).reshape(N, WINDOW, 43, 3)
    feats = []
    for side in ("left", "right"):
        w = pos[:, :, JOINT[f"{side}_wrist"]] - pos[:, :, JOINT[f"{side}_shoulder"]]
        e = pos[:, :, JOINT[f"{side}_elbow"]]
        speed = np.linalg.norm(np.diff(w, axis=1), axis=-1)
        upper = e - pos[:, :, JOINT[f"{side}_shoulder"]]
        fore = pos[:, :, JOINT[f"{side}_wrist"]] - e
        cos_elbow = np.sum(upper * fore, -1) / (np.linalg.norm(upper, axis=-1) * np.linalg.norm(fore, axis=-1))
        tip = pos[:, :, JOINT[f"{side}_middle3"]] - pos[:, :, JOINT[f"{side}_wrist"]]
        feats += [w.mean(1), w.std(1), speed.mean(1, keepdims=True), speed.max(1, keepdims=True),
                  cos_elbow.mean(1, keepdims=True), np.linalg.norm(tip, axis=-1).mean(1, keepdims=True)]
    nose = pos[:, :, JOINT["nose"]] - pos[:, :, JOINT["neck"]]
    feats += [nose.mean(1), nose.std(1)]
    return np.concatenate(feats, axis=1)


def identity_probe(corpus, *, split: str = "val", domain: str = "mocap", seed: int = 0) -> dict:
    """Speaker identification from hand-made window statistics on disjoint clips.

    For each speaker of (split, domain), the windows of its first clip build
    the class centroid and the windows of its other clips are classified by
    the nearest centroid (features standardised on the centroid windows).
    Returns accuracy, chance (1 / #speakers) and counts.
    """
    by_spk: dict[str, list[np.ndarray]] = defaultdict(list)
    for clip in corpus.clips(split=split, domain=domain):
        w = motion_windows(np.asarray(clip.dirvec))
        if len(w):
            by_spk[clip.speaker].append(window_features(w))
    speakers = sorted(s for s, v in by_spk.items() if len(v) >= 2)
    if len(speakers) < 2:
        raise ValueError(f"identity probe needs >= 2 speakers with >= 2 clips in {split}/{domain}")
    proto = [by_spk[s][0] for s in speakers]
    allp = np.concatenate(proto)
    mu, sd = allp.mean(0), allp.std(0) + 1e-8
    cent = np.stack([((p - mu) / sd).mean(0) for p in proto])
    correct = total = 0
    for i, s in enumerate(speakers):
        test = (np.concatenate(by_spk[s][1:]) - mu) / sd
        d = ((test[:, None, :] - cent[None]) ** 2).sum(-1)
        correct += int((d.argmin(1) == i).sum())
        total += len(test)
    return {"accuracy": correct / total, "chance": 1 / len(speakers), "speakers": len(speakers),
            "windows": total}


def energy_speed_correlation(corpus, *, split: str | None = None, domain: str | None = "mocap",
                             max_clips: int = 100) -> float:
    """Pearson r between per-window audio RMS and per-window mean dirvec speed."""
    e, v = [], []
    for k, clip in enumerate(corpus.clips(split=split, domain=domain)):
        if k >= max_clips:
            break
        x = np.asarray(clip.dirvec, dtype=np.float64)
        a = np.asarray(clip.audio, dtype=np.float64)
        for s in window_starts(len(x), WINDOW, STRIDE):
            seg = a[audio_start(s):audio_start(s + WINDOW)]
            e.append(np.sqrt(np.mean(seg ** 2)) if seg.size else 0.0)
            v.append(np.linalg.norm(np.diff(x[s:s + WINDOW], axis=0), axis=1).mean())
    return float(np.corrcoef(e, v)[0, 1])


def calibration_report(corpus) -> dict:
    """All three checks in one dictionary (used by the world tests)."""
    out = {"jerk": jerk_by_domain(corpus),
           "energy_speed_r": energy_speed_correlation(corpus)}
    for dom in ("mocap", "quest"):
        try:
            out[f"identity_probe_{dom}"] = identity_probe(corpus, split="val", domain=dom)
        except ValueError:
            pass
    return out
