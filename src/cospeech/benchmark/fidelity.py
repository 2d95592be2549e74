"""How well the trained denoiser reconstructs real motion at each noise level, in one forward.

Every sampler ends on the network's clean-window estimate x̂0: DDPM-500 on
the estimate at t = 0 from an almost clean x_0, a trailing-grid DDIM-10 on
the one at t = 49 (noise s.d. 0.23).  This section shows what the network
makes of a real window at each noise level, with no sampling chain around
it.  It is a one-step view: on the demo models the prior hands a nearly
clean window back smoothed (a third of its variance lost, half its speed),
yet the 500-step chain without a style (audio guidance on the null-style
branches) still moves at the real speed: a chain compounds its steps, and
which chains smooth is for the quality section to measure (README, "Fast
sampling and the default sampler").

:func:`denoiser_fidelity`: real evaluation windows of the quality section's test speakers (34 frames,
stride 30, their own speech and their own first 4 frames as the seed, as in
training) are noised to x_t = √ᾱ_t x0 + √(1−ᾱ_t) ε at each t of ``ts`` (one
fixed ε draw, generator seed 0) and denoised in one forward, unguided:

* ``"prior"``: the frozen prior ε_θ(x_t, t, a);
* ``"ours"``: the personalized branch ε2, the adapter driven by the
  window's own speaker's enrollment embedding s_i.

Row per (model, t): ``noise_std`` √(1−ᾱ_t), ``x0_rel_mse`` ‖x̂0 − x0‖² /
‖x0 − x̄0‖² (x̄0 the windows' mean pose; 0 = perfect, 1 = no better than
the mean), ``speed_ratio`` and ``amplitude_ratio`` (mean speed and
:func:`~cospeech.eval.metrics.gesture_amplitude` of x̂0 over those of x0, in
model space; 1 = the real motion's).  A network that reconstructs its
input at t = 0 has ``x0_rel_mse`` near 0 and ratios near 1 there.
"""

from __future__ import annotations

import numpy as np

from ..timebase import AUDIO_WINDOW, SEED_FRAMES, WINDOW, audio_window, window_starts

#: timesteps probed (0-based, T = 500): the clean end, DDIM-10's last (49), the middle, the noisy end.
DEFAULT_TS = (0, 10, 25, 49, 100, 200, 300, 400, 499)
#: frames between the probed windows (no overlap beyond the seed's worth).
HOP = 30


def fidelity_windows(test_set, *, max_windows: int = 256):
    """``(x0 (N, 34, 126) model space, audio (N, 36267), seed (N, 4, 126), person index (N,))`` as numpy.

    Every evaluation span of every person, windows every :data:`HOP` frames,
    at most ``max_windows`` in all (evenly thinned, deterministic).
    """
    from ..skeleton import normalize

    xs, auds, who = [], [], []
    for i, p in enumerate(test_set.people):
        for motion, audio in zip(p.eval_motion, p.eval_audio):
            for a in window_starts(len(motion), WINDOW, HOP):
                xs.append(normalize(motion[a:a + WINDOW]))
                auds.append(audio_window(audio, int(a), AUDIO_WINDOW))
                who.append(i)
    if not xs:
        return None
    keep = np.unique(np.linspace(0, len(xs) - 1, min(max_windows, len(xs))).round().astype(int))
    x0 = np.stack([xs[k] for k in keep]).astype(np.float32)
    return x0, np.stack([auds[k] for k in keep]), x0[:, :SEED_FRAMES].copy(), np.array([who[k] for k in keep])


def _speed(x: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(x, axis=1), axis=2).mean())


def _amplitude(x: np.ndarray) -> float:
    return float(x.std(axis=1).mean())


def denoiser_fidelity(ctx, *, ts=DEFAULT_TS, max_windows: int = 256, say=None) -> list[dict]:
    """Rows ``{model, t, noise_std, x0_rel_mse, speed_ratio, amplitude_ratio, windows}`` (see the module doc).

    ``ctx``: a :class:`~cospeech.benchmark.quality.QualityContext` (its
    personalized network, test set and enrollment styles).
    """
    import torch

    from ..config import DiffusionConfig
    from ..diffusion import schedule_of

    data = fidelity_windows(ctx.test_set, max_windows=max_windows)
    if data is None:
        return []
    x0_np, audio_np, seed_np, who = data
    module = ctx.net.module
    den = module.denoiser
    prior = den.prior
    param = prior.parameterization
    sch = schedule_of(ctx.net.info.config if ctx.net.info is not None else DiffusionConfig())
    x0, seed = torch.from_numpy(x0_np), torch.from_numpy(seed_np)
    styles = torch.from_numpy(np.asarray(ctx.styles, np.float32)[who])
    spread = float(((x0_np - x0_np.mean(axis=0)) ** 2).mean())
    speed0, amp0 = _speed(x0_np), _amplitude(x0_np)
    gen = torch.Generator().manual_seed(0)
    noise = torch.randn(x0.shape, generator=gen)
    rows = []
    with torch.inference_mode():
        feat = prior.encode_audio(torch.from_numpy(audio_np))
        for t in ts:
            tt = torch.full((len(x0),), int(t), dtype=torch.long)
            x_t = sch.q_sample(x0, tt, noise)
            x_in = param.net_input(sch, x_t, tt)
            outs = {"prior": prior(x_in, tt, audio_feat=feat, seed=seed),
                    "ours": den(x_in, tt, style=styles, audio_feat=feat, seed=seed)}
            for name, out in outs.items():
                x0_hat = param.to_x0(sch, out, x_t, tt).numpy()
                rows.append({"model": name, "t": int(t), "noise_std": float(sch.sqrt_one_minus_alpha_bar[int(t)]),
                             "x0_rel_mse": float(((x0_hat - x0_np) ** 2).mean()) / spread,
                             "speed_ratio": _speed(x0_hat) / speed0, "amplitude_ratio": _amplitude(x0_hat) / amp0,
                             "windows": int(len(x0))})
            if say is not None:
                r = rows[-2:]
                say(f"denoiser t={t:3d} (noise s.d. {r[0]['noise_std']:.3f}): relative x0 error prior "
                    f"{r[0]['x0_rel_mse']:.3f} / ours {r[1]['x0_rel_mse']:.3f}, speed ratio {r[0]['speed_ratio']:.2f} / "
                    f"{r[1]['speed_ratio']:.2f}")
    return rows
