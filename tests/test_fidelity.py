"""Denoiser fidelity (cospeech.benchmark.fidelity) and the quality bar against DDPM-500 (benchmark.quality)."""

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from cospeech.benchmark.fidelity import DEFAULT_TS, denoiser_fidelity, fidelity_windows
from cospeech.benchmark.quality import BAR, bar_check, bar_summary
from cospeech.diffusion import Parameterization
from cospeech.skeleton import DIM, MEAN_DIR_VEC
from cospeech.timebase import AUDIO_WINDOW


def _person(frames: int, phase: float):
    t = np.arange(frames)[:, None]
    motion = MEAN_DIR_VEC[None] + 0.1 * np.sin(2 * np.pi * t / 20 + phase + np.arange(DIM)[None] / 7)
    audio = np.zeros(int(np.ceil(frames * 16000 / 15)), np.float32)
    return SimpleNamespace(eval_motion=[motion.astype(np.float32)], eval_audio=[audio])


class _Net(torch.nn.Module):
    """An ε- or x0-network with a fixed answer: the true noise (oracle) or zeros (the mean pose)."""

    def __init__(self, kind: str, answer: str):
        super().__init__()
        self.parameterization = Parameterization(kind)
        self.answer = answer
        self.noise = None

    def encode_audio(self, audio):
        assert audio.shape[1] == AUDIO_WINDOW
        return torch.zeros(audio.shape[0], 34, 4)

    def forward(self, x, t, *, audio_feat=None, seed=None, style=None):
        assert seed.shape == (x.shape[0], 4, DIM) and audio_feat.shape[0] == x.shape[0]
        if self.answer == "oracle":
            if self.noise is None:  # the draw fidelity uses: generator seed 0, shaped like the windows
                self.noise = torch.randn(x.shape, generator=torch.Generator().manual_seed(0))
            return self.noise
        return torch.zeros_like(x)


class _Personalized:
    """The personalized branch of a fake network: the style is ignored, so it answers as the prior does."""

    def __init__(self, prior):
        self.prior = prior

    def __call__(self, x, t, *, style, audio_feat, seed):
        assert style.shape == (x.shape[0], 256)
        return self.prior(x, t, audio_feat=audio_feat, seed=seed)


def _ctx(net, n_people=2):
    module = SimpleNamespace(denoiser=_Personalized(net))
    return SimpleNamespace(test_set=SimpleNamespace(people=[_person(100, k) for k in range(n_people)]),
                           styles=np.zeros((n_people, 256), np.float32), net=SimpleNamespace(info=None, module=module),
                           train_steps=500)


def test_windows_cover_every_person_every_30_frames():
    people = [_person(100, 0), _person(64, 1)]
    x0, audio, seed, who = fidelity_windows(SimpleNamespace(people=people))
    assert x0.shape == (3 + 2, 34, DIM) and audio.shape == (5, AUDIO_WINDOW) and seed.shape == (5, 4, DIM)
    assert who.tolist() == [0, 0, 0, 1, 1]
    np.testing.assert_allclose(x0[1] + MEAN_DIR_VEC, people[0].eval_motion[0][30:64], atol=1e-6)
    np.testing.assert_array_equal(seed, x0[:, :4])
    x0, *_ = fidelity_windows(SimpleNamespace(people=people), max_windows=2)
    assert len(x0) == 2
    assert fidelity_windows(SimpleNamespace(people=[_person(20, 0)])) is None


def test_an_oracle_denoiser_is_perfect_at_every_t():
    rows = denoiser_fidelity(_ctx(_Net("eps", "oracle")))
    assert [(r["model"], r["t"]) for r in rows] == [(m, t) for t in DEFAULT_TS for m in ("prior", "ours")]
    for r in rows:
        assert r["x0_rel_mse"] < 1e-6 * (1 + 1e3 * r["noise_std"])  # float error grows as √ᾱ_t shrinks
        assert r["speed_ratio"] == pytest.approx(1.0, abs=2e-3) and r["amplitude_ratio"] == pytest.approx(1.0, abs=2e-3)
    by_t = {r["t"]: r["noise_std"] for r in rows}
    assert by_t[0] == pytest.approx(1e-2, rel=1e-6) and 0.99 < by_t[499] < 1.0


def test_a_mean_pose_denoiser_has_no_motion_and_no_skill():
    rows = denoiser_fidelity(_ctx(_Net("x0", "zeros")))
    for r in rows:
        assert r["speed_ratio"] == 0.0 and r["amplitude_ratio"] == 0.0 and r["x0_rel_mse"] >= 1.0


def _row(fgd, sra, speed, steps=10, s=0.01, amp=0.05):
    return {"sampler": "ddim", "steps": steps, "precision": "fp32", "fgd": fgd, "sra": sra, "speed": speed,
            "arm_amplitude": amp, "s_per_window": s}


@pytest.mark.parametrize("row, passes", [
    (_row(40.0, 0.60, 0.50), True),
    (_row(43.9, 0.571, 0.549, amp=0.0549), True),  # just inside every bound, above
    (_row(36.1, 0.629, 0.451, amp=0.0451), True),  # just inside every bound, below
    (_row(44.1, 0.60, 0.50), False),  # FGD 10.25 % worse
    (_row(35.9, 0.60, 0.50), False),  # FGD 10.25 % better: not the same distribution either
    (_row(40.0, 0.565, 0.50), False),  # 3.5 points lower
    (_row(40.0, 0.79, 0.50), False),  # 19 points higher: it does not reproduce the reference
    (_row(40.0, 0.60, 0.56), False),  # 12 % faster
    (_row(40.0, 0.60, 0.44), False),  # 12 % slower
    (_row(40.0, 0.60, 0.50, amp=0.04), False),  # gestures 20 % smaller
    (_row(40.0, 0.60, 0.50, amp=0.056), False),  # 12 % larger
    (_row(40.0, None, 0.50), False),
])
def test_bar_check_golden(row, passes):
    ref = _row(40.0, 0.60, 0.50, steps=500)
    b = bar_check(row, ref)
    assert b["passes"] is passes
    if row["sra"] is not None:
        assert b["fgd_ratio"] == pytest.approx(row["fgd"] / 40.0)
        assert b["sra_points"] == pytest.approx(100 * (row["sra"] - 0.60))
        assert b["speed_ratio"] == pytest.approx(row["speed"] / 0.50)
        assert b["amplitude_ratio"] == pytest.approx(row["arm_amplitude"] / 0.05)


def test_bar_summary_picks_the_fewest_steps_then_the_faster():
    ref = dict(_row(40.0, 0.6, 0.5, steps=500), reference=True, bar=None)
    rows = [ref]
    for steps, s, ok in ((20, 0.02, True), (10, 0.02, False), (20, 0.01, True), (50, 0.05, True)):
        r = dict(_row(40.0, 0.6, 0.5, steps=steps, s=s), precision="bf16" if s == 0.01 else "fp32")
        r["bar"] = {"passes": ok}
        rows.append(r)
    summ = bar_summary(rows)
    assert summ["bar"] == BAR
    assert summ["fastest_passing"] == {"sampler": "ddim", "steps": 20, "precision": "bf16", "eta": 0.0}
    assert len(summ["passing"]) == 3
    assert bar_summary([ref])["fastest_passing"] is None
