import numpy as np
import pytest

from cospeech import timebase as tb
from cospeech.enrollment import enrollment_windows
from cospeech.errors import UserError
from conftest import smooth_dirvec


def test_constants():
    assert tb.AUDIO_WINDOW == 36267
    assert tb.ENROLL_FRAMES == 144


def test_resample_sinusoid_120_to_15():
    fps = 120
    t = np.arange(1200) / fps  # 10 s
    x = np.stack([np.sin(2 * np.pi * 1.0 * t), np.cos(2 * np.pi * 0.5 * t)], -1)[:, None, :]
    x = np.concatenate([x, np.zeros((1200, 1, 1))], -1)  # (T, 1, 3) "positions"
    y = tb.resample_motion(x, fps, 15)
    assert len(y) == 150  # 0 .. 9.933 s at 15 Hz
    t15 = np.arange(150) / 15
    assert np.abs(y[:, 0, 0] - np.sin(2 * np.pi * t15)).max() < 1e-5  # samples coincide
    assert np.abs(y[:, 0, 1] - np.cos(np.pi * t15)).max() < 1e-5


def test_resample_non_integer_ratio_and_renormalise():
    dv = smooth_dirvec(100)
    y = tb.resample_motion(dv, 60, 15 * 1.3)
    n = np.linalg.norm(y.reshape(len(y), 42, 3), axis=-1)
    assert np.allclose(n, 1, atol=1e-5)
    t = np.arange(100) / 60
    assert len(y) == int(t[-1] * 19.5) + 1


def test_resample_errors():
    with pytest.raises(UserError):
        tb.resample_motion(np.zeros((0, 126)), 30)
    with pytest.raises(UserError):
        tb.resample_motion(np.zeros((3, 126)), 0)


@pytest.mark.parametrize("T,n", [(33, 0), (34, 1), (43, 1), (44, 2), (100, 7), (144, 12)])
def test_window_counts(T, n):
    assert len(tb.window_starts(T)) == n
    assert tb.motion_windows(np.zeros((T, 126))).shape == (n, 34, 126)


def test_audio_window_alignment():
    audio = np.arange(16000 * 10, dtype=np.float32)
    w = tb.audio_window(audio, 30)
    assert len(w) == 36267 and w[0] == 32000
    tail = tb.audio_window(audio, 130)  # runs past the end -> zero padded
    assert tail[-1] == 0 and tail[0] == round(130 / 15 * 16000)


def test_enrollment():
    dv = smooth_dirvec(150)
    w = enrollment_windows(dv)
    assert w.shape == (12, 34, 126)
    assert np.array_equal(w[1], dv[10:44]) and np.array_equal(w[11], dv[110:144])
    with pytest.raises(UserError, match="144 frames"):
        enrollment_windows(dv[:143])
