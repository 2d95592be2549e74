import numpy as np
import pytest

from cospeech.eval.metrics import jerk, mean_speed
from cospeech.errors import UserError


def test_jerk_on_known_cubic():
    t = np.arange(20, dtype=np.float64)
    a = np.array([0.5, -2.0, 1.0])
    x = np.outer(t ** 3, a) + np.outer(t ** 2, [1, 1, 1]) + 3.0  # Δ³ of t³ is 6; lower terms vanish
    assert jerk(x) == pytest.approx(6 * np.linalg.norm(a))


def test_jerk_constant_and_linear_is_zero():
    t = np.arange(10.0)
    assert jerk(np.outer(t, [1, 2])) == pytest.approx(0, abs=1e-12)


def test_speed_and_errors():
    x = np.outer(np.arange(5.0), [3, 4])
    assert mean_speed(x) == pytest.approx(5.0)
    with pytest.raises(UserError):
        jerk(np.zeros((3, 4)))


def test_frechet_distance_analytic():
    from cospeech.eval.metrics import frechet_distance, frechet_distance_of
    # 1-D: (m1-m2)^2 + (s1-s2)^2
    assert frechet_distance([0.0], [[4.0]], [3.0], [[1.0]]) == pytest.approx(9 + 1)
    # diagonal covariances
    d = frechet_distance(np.zeros(3), np.diag([1.0, 4, 9]), np.ones(3), np.diag([4.0, 4, 1]))
    assert d == pytest.approx(3 + (1 - 2) ** 2 + 0 + (3 - 1) ** 2)
    rng = np.random.default_rng(0)
    a = rng.normal(size=(4000, 5))
    assert frechet_distance_of(a, rng.normal(size=(4000, 5))) < 0.02
    assert frechet_distance_of(a, rng.normal(size=(4000, 5)) + 1) == pytest.approx(5, rel=0.05)
    # rank-deficient covariances (fewer samples than dims) stay finite and >= 0
    few = rng.normal(size=(3, 16))
    assert np.isfinite(frechet_distance_of(few, few + 0.1)) and frechet_distance_of(few, few) >= 0


def test_l1_diversity():
    from cospeech.eval.metrics import l1_diversity
    w = np.zeros((4, 2, 3))
    assert l1_diversity(w) == 0
    w[0] += 1.0
    w[1] -= 1.0
    assert l1_diversity(w) == pytest.approx((2 * 6 / 2) / 4)


def test_beat_consistency_rewards_aligned_beats():
    from conftest import smooth_dirvec
    from cospeech import skeleton
    from cospeech.eval.metrics import beat_consistency, motion_beats
    fps, sr, T = 15, 16000, 150
    # motion that moves and pauses: pauses at frames 20, 50, 80, 110
    base = smooth_dirvec(T, seed=1, scale=0.0)
    phase = np.zeros(T)
    stops = [20, 50, 80, 110]
    for k in range(T):
        phase[k] = np.sin(np.pi * k / 30.0) ** 2
    x = skeleton.MEAN_DIR_VEC[None] + 0.4 * np.cumsum(phase)[:, None] / 20 * np.sin(np.arange(126))[None]
    x = skeleton.normalize_vectors(x)
    beats = motion_beats(x, fps)
    assert len(beats) >= 3
    clicks = np.zeros(T * sr // fps, np.float32)
    for b in beats:
        i = int(b * sr)
        clicks[i:i + 160] = np.hanning(160)
    aligned = beat_consistency(x, clicks, sr, fps)
    shifted = np.roll(clicks, int(0.25 * sr))
    assert aligned > 0.8 and beat_consistency(x, shifted, sr, fps) < aligned - 0.3


def test_gesture_amplitude_of_known_signals():
    from cospeech.eval.metrics import gesture_amplitude
    t = np.arange(68, dtype=np.float64)
    # a sine with a whole number of periods per 34-frame window: s.d. = A / sqrt(2)
    x = np.stack([2.0 * np.sin(2 * np.pi * t / 17), np.zeros_like(t)], 1) + [5.0, -1.0]
    assert gesture_amplitude(x) == pytest.approx(np.mean([2 / np.sqrt(2), 0.0]))
    assert gesture_amplitude(x, [0]) == pytest.approx(2 / np.sqrt(2))
    assert gesture_amplitude(np.full((50, 3), 0.7)) == pytest.approx(0.0, abs=1e-12)  # a still pose, any pose
    # shorter than a window: one window of all frames
    assert gesture_amplitude(np.array([[0.0], [2.0]])) == pytest.approx(1.0)


def test_gesture_amplitude_ignores_jitter_that_inflates_speed():
    from cospeech.eval.metrics import gesture_amplitude
    t = np.arange(200, dtype=np.float64)
    smooth = np.sin(2 * np.pi * t / 30)[:, None] * np.ones((1, 126)) * 0.1
    noisy = smooth + np.random.default_rng(0).normal(0, 0.01, smooth.shape)
    assert mean_speed(noisy) > 1.4 * mean_speed(smooth)  # +50 % from 1 % noise
    assert gesture_amplitude(noisy) == pytest.approx(gesture_amplitude(smooth), rel=0.02)


@pytest.mark.parametrize("x, kw", [(np.zeros((1, 3)), {}), (np.zeros(5), {}), (np.zeros((10, 2)), {"window": 1}),
                                   (np.zeros((10, 2)), {"stride": 0})])
def test_gesture_amplitude_errors(x, kw):
    from cospeech.eval.metrics import gesture_amplitude
    with pytest.raises(UserError, match="amplitude"):
        gesture_amplitude(x, **kw)


def test_jitter_share_of_known_signals():
    from cospeech.eval.metrics import jitter_share
    t = np.arange(150, dtype=np.float64)  # 10 s at 15 fps: 1 Hz and 5 Hz fall on FFT bins exactly
    slow = np.sin(2 * np.pi * 1.0 * t / 15)[:, None] * [1.0, 0.5] + [3.0, -2.0]
    fast = np.sin(2 * np.pi * 5.0 * t / 15)[:, None] * [1.0, 0.5]
    assert jitter_share(slow) == pytest.approx(0.0, abs=1e-12)
    assert jitter_share(fast) == pytest.approx(1.0)
    # equal power at 1 Hz and 5 Hz: half; only the coordinates asked for count
    mix = np.concatenate([slow[:, :1], fast[:, :1]], axis=1)
    assert jitter_share(mix) == pytest.approx(0.5)
    assert jitter_share(mix, [0]) == pytest.approx(0.0, abs=1e-12)
    assert jitter_share(mix, cutoff_hz=6.0) == pytest.approx(0.0, abs=1e-12)
    assert jitter_share(np.full((40, 3), 0.7)) == 0.0  # a still pose
    noise = np.random.default_rng(0).normal(size=(3000, 4))
    assert jitter_share(noise) == pytest.approx(1 - 2.0 / 7.5, abs=0.02)


def test_jitter_share_tells_jitter_from_gesturing():
    from cospeech.eval.metrics import gesture_amplitude, jitter_share
    t = np.arange(300, dtype=np.float64)
    big = 0.3 * np.sin(2 * np.pi * t / 30)[:, None] * np.ones((1, 12))
    small_jittery = big / 3 + np.random.default_rng(1).normal(0, 0.04, big.shape)
    assert mean_speed(small_jittery) > mean_speed(big)  # faster, though it moves a third as far
    assert gesture_amplitude(small_jittery) < 0.5 * gesture_amplitude(big)
    assert jitter_share(big) < 0.01 < 0.1 < jitter_share(small_jittery)


@pytest.mark.parametrize("x, kw", [(np.zeros((3, 2)), {}), (np.zeros(8), {}), (np.zeros((10, 2)), {"fps": 0}),
                                   (np.zeros((10, 2)), {"cutoff_hz": 7.5}), (np.zeros((10, 2)), {"cutoff_hz": 0})])
def test_jitter_share_errors(x, kw):
    from cospeech.eval.metrics import jitter_share
    with pytest.raises(UserError, match="jitter share"):
        jitter_share(x, **kw)
