"""Audio I/O, resampling and the per-frame speech features."""

import numpy as np
import pytest
import soundfile as sf

from cospeech import audio as A
from cospeech.errors import UserError
from cospeech.timebase import AUDIO_WINDOW, WINDOW, audio_start

SR = 16000


def _sine(freq, sr, seconds, amp=0.5):
    t = np.arange(int(sr * seconds)) / sr
    return (amp * np.sin(2 * np.pi * freq * t)).astype(np.float32)


def _peak_hz(x, sr):
    spec = np.abs(np.fft.rfft(x * np.hanning(len(x))))
    return np.fft.rfftfreq(len(x), 1 / sr)[np.argmax(spec)]


def _clicks(times, seconds=3.0, noise=1e-3, seed=0):
    x = np.random.default_rng(seed).normal(0, noise, int(SR * seconds)).astype(np.float32)
    for t in times:
        i = int(t * SR)
        x[i:i + 4] += [0.5, -0.8, 0.6, -0.3]
    return x


# --- I/O -----------------------------------------------------------------------

def test_wav_round_trip(tmp_path):
    x = _sine(220, SR, 0.5)
    path = A.save_wav(tmp_path / "a.wav", x)
    y = A.load_audio(path)
    assert y.dtype == np.float32 and y.shape == x.shape
    assert np.max(np.abs(y - x)) <= 1.0 / 32768 + 1e-6
    info = sf.info(str(path))
    assert (info.samplerate, info.channels, info.subtype) == (SR, 1, "PCM_16")
    assert [p.name for p in tmp_path.iterdir()] == ["a.wav"]  # no temp file left behind


def test_save_wav_clips_and_rejects_bad_input(tmp_path):
    A.save_wav(tmp_path / "loud.wav", np.array([2.0, -2.0, 0.0], dtype=np.float32))
    assert np.allclose(A.load_audio(tmp_path / "loud.wav"), [32767 / 32768, -1.0, 0.0], atol=1e-4)
    with pytest.raises(UserError):
        A.save_wav(tmp_path / "nan.wav", np.array([np.nan], dtype=np.float32))
    with pytest.raises(UserError):
        A.save_wav(tmp_path / "missing-dir" / "x.wav", np.zeros(10, dtype=np.float32))


def test_load_downmixes_and_resamples(tmp_path):
    left, right = _sine(440, 48000, 1.0), _sine(440, 48000, 1.0, amp=0.1)
    sf.write(str(tmp_path / "st.wav"), np.stack([left, right], axis=1), 48000)
    y = A.load_audio(tmp_path / "st.wav")
    assert y.dtype == np.float32 and abs(len(y) - SR) <= 1
    assert abs(_peak_hz(y, SR) - 440) < 2
    assert np.max(np.abs(y[1000:-1000])) == pytest.approx(0.3, abs=0.01)  # mean of the channels


def test_load_errors(tmp_path):
    with pytest.raises(UserError, match="no such audio file"):
        A.load_audio(tmp_path / "nope.wav")
    (tmp_path / "junk.wav").write_bytes(b"this is not a wav file at all" * 10)
    with pytest.raises(UserError, match="not a readable audio file"):
        A.load_audio(tmp_path / "junk.wav")
    with pytest.raises(UserError):
        A.load_audio(tmp_path / "junk.wav", sr=0)


def test_resample_keeps_frequency():
    x = _sine(440, 48000, 1.0)
    y = A.resample(x, 48000, 16000)
    assert y.dtype == np.float32 and abs(len(y) - 16000) <= 1
    assert abs(_peak_hz(y, 16000) - 440) < 2
    assert np.array_equal(A.resample(y, SR, SR), y)
    assert A.resample(np.zeros(0, np.float32), 48000, SR).shape == (0,)


# --- motion-frame grid -------------------------------------------------------------

def test_frame_grid_matches_timebase():
    assert A.n_motion_frames(AUDIO_WINDOW) == WINDOW  # 36,267 samples -> 34 frames
    b = A.frame_bounds(50)
    assert all(b[k] == audio_start(k) for k in range(51))
    assert A.n_motion_frames(AUDIO_WINDOW + 1) == WINDOW + 1
    assert A.n_motion_frames(0) == 0 and A.n_motion_frames(1) == 1
    assert list(A.times_to_frames([0.0, 0.06, 0.07, 1.0])) == [0, 1, 15]


def test_frame_energy_length_and_levels():
    silence = np.zeros(SR, dtype=np.float32)
    speechy = _sine(300, SR, 1.0, amp=0.3) * (1 + 0.5 * _sine(4, SR, 1.0, amp=1.0))
    x = np.concatenate([silence, speechy])
    e = A.frame_energy(x)
    assert e.shape == (A.n_motion_frames(len(x)),) == (30,) and e.dtype == np.float32
    assert e[:15].max() == 0.0 and e[16:].min() > 0.05
    assert np.allclose(A.frame_energy(_sine(300, SR, 1.0, amp=0.3))[2:-2], 0.3 / np.sqrt(2), rtol=0.02)
    padded = A.frame_energy(x, n_frames=40)
    assert padded.shape == (40,) and np.allclose(padded[:30], e) and np.all(padded[30:] == 0)
    assert A.frame_energy(np.zeros(AUDIO_WINDOW, np.float32)).shape == (WINDOW,)


# --- onsets and syllables ------------------------------------------------------------

def test_onsets_near_clicks():
    times = [0.5, 1.23, 2.0, 2.71]
    x = _clicks(times)
    found = A.onset_frames(x)
    expected = [int(t * 15) for t in times]
    assert len(found) == len(expected)
    assert np.all(np.abs(found - expected) <= 1)
    assert np.allclose(A.onset_times(x), times, atol=1 / 15)


def test_onset_strength_peaks_at_clicks():
    times = [0.5, 1.23, 2.0, 2.71]
    s = A.onset_strength(_clicks(times))
    assert s.shape == (A.n_motion_frames(3 * SR),) and s.dtype == np.float32 and s.min() >= 0
    top = np.sort(np.argsort(s)[-4:])
    assert np.all(np.abs(top - [int(t * 15) for t in times]) <= 1)


def test_silence_has_no_events():
    z = np.zeros(SR, dtype=np.float32)
    assert len(A.onset_frames(z)) == 0 and len(A.syllable_peaks(z)) == 0
    assert np.all(A.onset_strength(z) == 0)
    assert A.onset_frames(np.zeros(0, np.float32)).shape == (0,)


def test_syllable_peaks_on_amplitude_modulated_tone():
    # a 4 Hz train of tone bursts ("syllables") with a silent pause in the middle
    t = np.arange(3 * SR) / SR
    env = np.clip(np.sin(2 * np.pi * 4 * t), 0, None) ** 2
    env[(t > 1.0) & (t < 2.0)] = 0
    x = (0.5 * np.sin(2 * np.pi * 800 * t) * env).astype(np.float32)
    peaks = A.syllable_peaks(x)
    centres = np.arange(12) / 4 + 1 / 16  # burst maxima every 0.25 s
    centres = centres[(centres < 1.0) | (centres > 2.0)]
    assert len(peaks) == len(centres)
    assert np.allclose(peaks, centres, atol=0.03)
    assert A.speech_envelope(x).shape == (300,)


def test_mono_required():
    with pytest.raises(UserError):
        A.frame_energy(np.zeros((100, 2), np.float32))
    with pytest.raises(UserError):
        A.frame_energy(np.zeros(100, np.float32), n_frames=-1)
