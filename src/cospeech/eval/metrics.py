"""Motion metrics that need no trained model."""

from __future__ import annotations

import numpy as np

from ..errors import UserError
from ..timebase import JITTER_CUTOFF_HZ  # noqa: F401  (re-exported: one value for the package)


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


def gesture_amplitude(x: np.ndarray, columns=None, *, window: int = 34, stride: int = 30) -> float:
    """How far the motion moves within each window: mean per-coordinate temporal s.d., dirvec units.

    ``x``: a (T, D) sequence (T >= 2); ``columns``: coordinates to keep (an
    index array or slice; None = all D).  The sequence is cut into
    ``window``-frame windows every ``stride`` frames (one window of all T
    frames when T < ``window``); for each, the s.d. over frames of every
    kept coordinate, averaged over coordinates; then the mean over windows.
    A still pose gives 0 and the posture (the per-window mean) does not count.
    Unlike :func:`mean_speed` it is not raised by frame-to-frame jitter:
    i.i.d. noise of s.d. σ on D coordinates adds about σ·sqrt(2D) to the
    speed but only about σ²/(2·amplitude) to the amplitude.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or len(x) < 2:
        raise UserError(f"amplitude needs a (T>=2, D) sequence, got shape {x.shape}")
    if window < 2 or stride < 1:
        raise UserError(f"amplitude needs window >= 2 and stride >= 1, got {window}, {stride}")
    if columns is not None:
        x = x[:, columns]
    starts = range(0, len(x) - window + 1, stride) if len(x) >= window else [0]
    return float(np.mean([x[a:a + window].std(axis=0).mean() for a in starts]))



def jitter_share(x: np.ndarray, columns=None, *, fps: float = 15.0, cutoff_hz: float = JITTER_CUTOFF_HZ) -> float:
    """Share of the motion's power above ``cutoff_hz`` (0..1): how much of the movement is jitter.

    ``x``: a (T, D) sequence (T >= 4) at ``fps`` frames per second;
    ``columns``: coordinates to keep (None = all).  The per-coordinate mean
    (posture) is removed, the power spectrum of each coordinate over time is
    summed over coordinates, and the power of the frequencies above
    ``cutoff_hz`` is divided by that of all frequencies above 0.  A still
    pose gives 0; i.i.d. noise gives about 1 - cutoff / Nyquist (0.73 at
    15 fps).  Mean speed cannot tell jitter from gesturing; this can.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or len(x) < 4:
        raise UserError(f"jitter share needs a (T>=4, D) sequence, got shape {x.shape}")
    if not (fps > 0 and 0 < cutoff_hz < fps / 2):
        raise UserError(f"jitter share needs fps > 0 and 0 < cutoff < fps/2, got fps {fps}, cutoff {cutoff_hz}")
    if columns is not None:
        x = x[:, columns]
    power = (np.abs(np.fft.rfft(x - x.mean(axis=0), axis=0)) ** 2).sum(axis=1)
    freqs = np.fft.rfftfreq(len(x), 1.0 / fps)
    total = power[freqs > 0].sum()
    return float(power[freqs > cutoff_hz].sum() / total) if total > 0 else 0.0


def frechet_distance(mu1: np.ndarray, sigma1: np.ndarray, mu2: np.ndarray, sigma2: np.ndarray,
                     eps: float = 1e-6) -> float:
    """Fréchet distance between Gaussians N(mu1, sigma1) and N(mu2, sigma2).

    ``d² = |mu1 − mu2|² + tr(S1 + S2 − 2 (S1 S2)^½)``.  Numerically robust:
    when the product is near-singular (few samples, rank-deficient latents)
    ``eps·I`` is added to both covariances; tiny imaginary parts from
    ``sqrtm`` round-off are dropped (large ones are an error).
    """
    from scipy import linalg

    mu1, mu2 = np.atleast_1d(np.asarray(mu1, np.float64)), np.atleast_1d(np.asarray(mu2, np.float64))
    s1, s2 = np.atleast_2d(np.asarray(sigma1, np.float64)), np.atleast_2d(np.asarray(sigma2, np.float64))
    if mu1.shape != mu2.shape or s1.shape != s2.shape or s1.shape != (len(mu1), len(mu1)):
        raise UserError(f"Fréchet distance: shapes disagree ({mu1.shape}, {s1.shape}, {mu2.shape}, {s2.shape})")
    diff = mu1 - mu2
    covmean = linalg.sqrtm(s1 @ s2)
    if not np.isfinite(covmean).all() or np.abs(covmean.imag).max(initial=0) > 1e-3:
        offset = np.eye(len(s1)) * eps
        covmean = linalg.sqrtm((s1 + offset) @ (s2 + offset))
    if np.iscomplexobj(covmean):
        if np.abs(covmean.imag).max() > 1e-3 * max(1.0, np.abs(covmean.real).max()):
            raise ValueError(f"Fréchet distance: sqrtm has a large imaginary part {np.abs(covmean.imag).max():.3g}")
        covmean = covmean.real
    return float(max(diff @ diff + np.trace(s1) + np.trace(s2) - 2 * np.trace(covmean), 0.0))


def frechet_distance_of(real: np.ndarray, generated: np.ndarray) -> float:
    """Fréchet distance between the Gaussians fitted to two sample sets (N, D)."""
    real, generated = np.asarray(real, np.float64), np.asarray(generated, np.float64)
    if real.ndim != 2 or generated.ndim != 2 or len(real) < 2 or len(generated) < 2:
        raise UserError("Fréchet distance needs two (N>=2, D) sample sets")
    return frechet_distance(real.mean(0), np.cov(real, rowvar=False),
                            generated.mean(0), np.cov(generated, rowvar=False))


def l1_diversity(windows: np.ndarray) -> float:
    """Mean L1 distance of each window (N, T, D) from the mean window (DiffGesture's L1-div)."""
    w = np.asarray(windows, dtype=np.float64)
    if w.ndim != 3 or len(w) < 2:
        raise UserError(f"diversity needs (N>=2, T, D) windows, got {w.shape}")
    flat = w.reshape(len(w), -1)
    return float(np.abs(flat - flat.mean(0)).sum(1).mean() / w.shape[1])


def motion_beats(dirvec: np.ndarray, fps: float = 15.0) -> np.ndarray:
    """Kinematic beats (seconds): local minima of the normalised joint-angle speed.

    Follows DiffGesture/HA2G's beat consistency: for each bone pair in
    ``skeleton.BEAT_CONSISTENCY['angle_pairs']`` the angle between the two
    bones is tracked; its frame-to-frame change is divided by the dataset's
    typical change (``change_angle``) and averaged over pairs; local minima
    below ``thres`` relative level (i.e. moments where the motion pauses
    after moving) are beats.
    """
    from scipy.signal import argrelextrema

    from ..skeleton import BEAT_CONSISTENCY, N_BONES
    x = np.asarray(dirvec, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3 * N_BONES:
        raise UserError(f"motion_beats needs (T, 126) dirvecs, got {x.shape}")
    v = x.reshape(len(x), N_BONES, 3)
    v = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)
    # angle pairs index a 44-vector list in the original (42 bones + 2 palm normals)
    palms = BEAT_CONSISTENCY["palm_vectors"]
    extra = []
    for key in ("index_42_left_palm", "index_43_right_palm"):
        a, b = palms[key]
        n = np.cross(v[:, a], v[:, b])
        extra.append(n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-9))
    allv = np.concatenate([v, np.stack(extra, 1)], 1)
    pairs = np.asarray(BEAT_CONSISTENCY["angle_pairs"])
    change = np.asarray(BEAT_CONSISTENCY["change_angle"])
    cos = np.clip(np.sum(allv[:, pairs[:, 0]] * allv[:, pairs[:, 1]], -1), -1, 1)
    ang = np.arccos(cos)  # (T, P)
    speed = (np.abs(np.diff(ang, axis=0)) / change[None]).mean(1)  # (T-1,)
    if len(speed) < 3:
        return np.zeros(0)
    minima = argrelextrema(speed, np.less, order=1)[0]
    # keep pauses that follow real movement
    thres = BEAT_CONSISTENCY["thres"]
    minima = minima[speed[np.maximum(minima - 1, 0)] - speed[minima] > thres]
    return (minima + 1) / fps


def beat_consistency(dirvec: np.ndarray, audio: np.ndarray, sr: int = 16000, fps: float = 15.0,
                     sigma: float | None = None) -> float:
    """Beat consistency score in [0, 1] (higher: motion beats sit on audio onsets).

    ``BC = mean over motion beats b of exp(−min_a (b − a)² / (2σ²))`` with
    audio onsets a from :func:`cospeech.audio.onset_times` (spectral flux,
    instead of librosa's detector, which needs numba) and σ = 0.1 s as in
    DiffGesture.  Returns 0 when there are no motion beats or no onsets.
    """
    from ..audio import onset_times
    from ..skeleton import BEAT_CONSISTENCY

    sigma = BEAT_CONSISTENCY["sigma"] if sigma is None else sigma
    mb = motion_beats(dirvec, fps)
    ab = onset_times(np.asarray(audio, dtype=np.float32), sr)
    if len(mb) == 0 or len(ab) == 0:
        return 0.0
    d = np.abs(mb[:, None] - ab[None]).min(1)
    return float(np.exp(-d ** 2 / (2 * sigma ** 2)).mean())


#: per-window speech energy below this share of the sequence's 95th-percentile energy counts as a pause
PAUSE_LEVEL = 0.1


def speech_motion_coupling(sequences, audios, columns=None, *, fps: float = 15.0, sr: int = 16000,
                           window: int = 15, intervals: bool = True) -> dict:
    """How strongly the motion follows the speech: per-window speed against speech energy.

    ``sequences``: (T_k, D) motions at ``fps``; ``audios``: their (N_k,)
    speech at ``sr`` Hz (aligned at t = 0); ``columns``: coordinates to keep
    (e.g. :data:`~cospeech.skeleton.ARM_COLUMNS`).  Each pair is cut into
    ``window``-frame windows (1 s at 15 Hz); per window, the mean speed
    ||Δx|| per frame and the RMS of its speech.  Returns, pooled over every
    window of every pair: ``r`` (Pearson correlation of speed and RMS),
    ``speech_speed`` and ``pause_speed`` (mean speed of windows whose RMS
    is above / below :data:`PAUSE_LEVEL` × the pair's 95th-percentile RMS),
    ``pause_ratio`` (pause / speech speed; 0 = still in every pause, 1 =
    the speech makes no difference), ``windows`` / ``pause_windows``, and
    ``r_ci95``: a 95 % percentile-bootstrap interval of r that resamples
    whole sequences (windows of one sequence are not independent), from
    :data:`R_BOOTSTRAP` draws of a fixed generator (``[nan, nan]`` for a
    single sequence; ``intervals=False`` skips the bootstraps and gives
    ``[nan, nan]``, for callers that read r alone).  A 12-s sequence has 12
    windows, so r of a few people is uncertain by about ±0.1-0.2: read
    ratios of two r's with it.

    ``r_within`` (and ``r_within_ci95``): the same correlation after each
    sequence's speeds and energies are standardised on their own (sequences
    where either is constant are left out; nan if none is left).  The pooled
    ``r`` also counts between-person differences (a louder voice beside a
    livelier mover); ``r_within`` asks only whether a person moves more when
    they speak more.  On the validation people of worlds 0-2 real motion gave
    pooled 0.38 / 0.43 / 0.25 and within 0.25 / 0.28 / 0.31, the shipped "ours"
    0.29 / 0.24 / 0.00 and 0.13 / −0.01 / 0.08 (session 12).
    """
    if len(sequences) != len(audios) or not len(sequences):
        raise UserError(f"speech-motion coupling needs as many speech segments as motions (>= 1), got "
                        f"{len(audios)} and {len(sequences)}")
    if window < 2:
        raise UserError(f"speech-motion coupling needs window >= 2 frames, got {window}")
    speeds, rms, pause, owner = [], [], [], []
    zv, ze, zo = [], [], []  # per-sequence standardised speeds and energies, their sequence
    for k, (x, a) in enumerate(zip(sequences, audios)):
        x = np.asarray(x, dtype=np.float64)
        a = np.asarray(a, dtype=np.float64).reshape(-1)
        if x.ndim != 2:
            raise UserError(f"speech-motion coupling needs (T, D) motions, got shape {x.shape}")
        if columns is not None:
            x = x[:, columns]
        e = []
        for s in range(0, len(x) - window + 1, window):
            speeds.append(float(np.linalg.norm(np.diff(x[s:s + window], axis=0), axis=1).mean()))
            seg = a[int(round(s / fps * sr)):int(round((s + window) / fps * sr))]
            e.append(float(np.sqrt(np.mean(seg ** 2))) if seg.size else 0.0)
        if e:
            level = PAUSE_LEVEL * np.percentile(e, 95)
            rms += e
            pause += [v <= level for v in e]
            owner += [k] * len(e)
            sv, se = np.array(speeds[-len(e):]), np.array(e)
            if sv.std() > 0 and se.std() > 0:
                zv.append((sv - sv.mean()) / sv.std())
                ze.append((se - se.mean()) / se.std())
                zo += [k] * len(e)
    if len(speeds) < 3:
        raise UserError(f"speech-motion coupling needs >= 3 windows of {window} frames, got {len(speeds)}")
    v, e, p = np.array(speeds), np.array(rms), np.array(pause)
    r = float(np.corrcoef(v, e)[0, 1]) if v.std() > 0 and e.std() > 0 else 0.0
    speech = float(v[~p].mean()) if (~p).any() else float("nan")
    quiet = float(v[p].mean()) if p.any() else float("nan")
    if zv:
        vz, ez, oz = np.concatenate(zv), np.concatenate(ze), np.array(zo)
        within = float(np.corrcoef(vz, ez)[0, 1])
        within_ci = _r_interval(vz, ez, oz) if intervals else [float("nan"), float("nan")]
    else:
        within, within_ci = float("nan"), [float("nan"), float("nan")]
    return {"r": r, "speech_speed": speech, "pause_speed": quiet,
            "pause_ratio": quiet / speech if speech > 0 and p.any() else float("nan"),
            "windows": int(len(v)), "pause_windows": int(p.sum()),
            "r_ci95": _r_interval(v, e, np.array(owner)) if intervals else [float("nan"), float("nan")],
            "r_within": within, "r_within_ci95": within_ci}


#: bootstrap draws of :func:`speech_motion_coupling`'s interval of r
R_BOOTSTRAP = 1000


def _r_interval(v: np.ndarray, e: np.ndarray, owner: np.ndarray) -> list[float]:
    """95 % percentile interval of corr(v, e) over resamples of whole sequences (``owner``: sequence per window)."""
    ids = np.unique(owner)
    if len(ids) < 2:
        return [float("nan"), float("nan")]
    rows = [np.flatnonzero(owner == i) for i in ids]
    rng = np.random.default_rng(0)
    rs = []
    for _ in range(R_BOOTSTRAP):
        idx = np.concatenate([rows[i] for i in rng.integers(0, len(ids), len(ids))])
        vi, ei = v[idx], e[idx]
        rs.append(float(np.corrcoef(vi, ei)[0, 1]) if vi.std() > 0 and ei.std() > 0 else 0.0)
    lo, hi = np.percentile(rs, [2.5, 97.5])
    return [float(lo), float(hi)]
