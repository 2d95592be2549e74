"""Offline espeak-ng TTS: output format, voices, determinism, word timings, errors."""

import threading

import numpy as np
import pytest

from cospeech import SAMPLE_RATE
from cospeech import tts
from cospeech.errors import UserError

SHORT = "Hello there, how are you?"


def _f0_median(x, sr=SAMPLE_RATE):
    """Median F0 (Hz) of voiced 40 ms frames, by autocorrelation."""
    n, f0 = int(0.04 * sr), []
    for s in range(0, len(x) - n, n // 2):
        w = x[s:s + n].astype(np.float64)
        if np.sqrt(np.mean(w ** 2)) < 0.02:
            continue
        w = w - w.mean()
        r = np.correlate(w, w, "full")[n - 1:]
        lo, hi = sr // 400, sr // 60
        k = lo + int(np.argmax(r[lo:hi]))
        if r[k] > 0.4 * r[0]:
            f0.append(sr / k)
    return float(np.median(f0))


def _centroid(x, sr=SAMPLE_RATE):
    spec = np.abs(np.fft.rfft(x.astype(np.float64)))
    return float((spec * np.fft.rfftfreq(len(x), 1 / sr)).sum() / spec.sum())


def test_speak_format_and_duration():
    a, sr = tts.speak("Hi there.")
    b, _ = tts.speak("Hi there. So yesterday I walked down to the market, and it was packed.")
    assert sr == SAMPLE_RATE == 16000
    assert a.dtype == np.float32 and a.ndim == 1
    assert np.sqrt(np.mean(a ** 2)) > 0.01 and np.abs(a).max() <= 1.0
    assert 0.3 < len(a) / sr < 2.0
    assert len(b) > 2.5 * len(a)


def test_deterministic_across_calls_and_voices():
    first, _ = tts.speak(SHORT, "en-us+f3")
    tts.speak("Something completely different in between.", "en+m2")
    tts.speak("And another one.", "en-gb-scotland+m7")
    again, _ = tts.speak(SHORT, "en-us+f3")
    assert first.shape == again.shape and np.array_equal(first, again)


def test_default_voices_work_and_differ():
    voices = tts.DEFAULT_TTS_VOICES
    assert len(voices) == len(set(voices)) == 5
    assert set(voices) <= set(tts.list_voices())
    text = "So yesterday I walked down to the market, and honestly, it was packed."
    feats = []
    for v in voices:
        a, sr = tts.speak(text, v)
        assert sr == SAMPLE_RATE and np.sqrt(np.mean(a ** 2)) > 0.01
        feats.append((np.log(_f0_median(a)), np.log(_centroid(a))))
    feats = np.array(feats)
    # two low-pitched male-range and two high-pitched female-range voices among them
    f0 = np.exp(feats[:, 0])
    assert (f0 < 130).sum() >= 2 and (f0 > 150).sum() >= 2
    dist = np.linalg.norm(feats[:, None] - feats[None], axis=-1)
    assert dist[np.triu_indices(5, 1)].min() > 0.08


def test_rate_and_pitch_parameters():
    base, _ = tts.speak(SHORT)
    fast, _ = tts.speak(SHORT, rate=350)
    high, _ = tts.speak(SHORT, pitch=90)
    assert len(fast) < 0.75 * len(base)
    assert _f0_median(high) > 1.2 * _f0_median(base)
    flat, _ = tts.speak(SHORT, intonation=0)
    assert not np.array_equal(flat, base)


def test_word_timings():
    text = "I paid 42 dollars for the café, right?"
    audio, sr, words = tts.speak_with_words(text, "en-us+m3")
    assert [w.word for w in words] == ["I", "paid", "42", "dollars", "for", "the", "café", "right"]
    starts = np.array([w.start for w in words])
    ends = np.array([w.end for w in words])
    assert starts[0] < 0.1 and np.all(np.diff(starts) > 0)
    assert np.all(ends > starts) and np.all(ends[:-1] <= starts[1:] + 1e-9)
    assert ends[-1] <= len(audio) / sr
    a2, _ = tts.speak(text, "en-us+m3")
    assert np.array_equal(a2, audio)


def test_list_voices_and_resolution():
    voices = tts.list_voices()
    for v in ("en-us", "en", "en-us+f3", "en+m2", "en-gb-x-rp", "en-029+Annie"):
        assert v in voices
    langs = tts.list_voices(variants=False)
    assert "en-us" in langs and all("+" not in v for v in langs)
    assert tts.resolve_voice("EN-US+F3") == "en-us+f3"
    assert tts.resolve_voice("en+annie") == "en+Annie"


@pytest.mark.parametrize("voice", ["xx-yy", "en-us+nope", "fr", "en-shaw"])
def test_unknown_voice(voice):
    with pytest.raises(UserError, match="en-us"):
        tts.speak("hello", voice)


@pytest.mark.parametrize("kwargs", [{"rate": 10}, {"rate": 1000}, {"pitch": -1}, {"pitch": 101},
                                    {"intonation": 200}, {"rate": 1.5}])
def test_bad_parameters(kwargs):
    with pytest.raises(UserError):
        tts.speak("hello", **kwargs)


@pytest.mark.parametrize("text", ["", "   \n", None, "nul\x00byte"])
def test_bad_text(text):
    with pytest.raises(UserError):
        tts.speak(text)


def test_threads_get_the_same_audio():
    texts = [f"Sentence number {i}, spoken from a thread." for i in range(6)]
    expected = [tts.speak(t, "en-us+f3")[0] for t in texts]
    results: dict[int, np.ndarray] = {}

    def work(offset):
        for i in range(offset, len(texts), 3):
            results[i] = tts.speak(texts[i], "en-us+f3")[0]

    threads = [threading.Thread(target=work, args=(k,)) for k in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert all(np.array_equal(results[i], expected[i]) for i in range(len(texts)))
