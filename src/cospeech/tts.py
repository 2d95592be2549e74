"""Offline text-to-speech with many voices (robot speech, the paper's TTS condition).

Speech comes from libespeak-ng as shipped in the ``espeakng-loader`` wheel,
driven through ctypes in synchronous mode (no audio device, no threads of
its own).  Output is float32 mono at 16 kHz (:data:`cospeech.SAMPLE_RATE`),
resampled with soxr from espeak's native 22,050 Hz.

Voices are ``"<language>"`` or ``"<language>+<variant>"``: the English
languages espeak ships (``en-us``, ``en`` = British, ``en-gb-x-rp``,
``en-gb-scotland``, ``en-029``, ...) combined with any of its voice variants
(``m1``–``m8``, ``f1``–``f5``, ``klatt``, ``Annie``, ...).
:func:`list_voices` lists them all; :data:`DEFAULT_TTS_VOICES` are the five
used for the TTS-voice evaluation condition.

Determinism.  espeak-ng keeps synthesis state in C statics that survive
``espeak_Terminate``/``espeak_Initialize`` (the pitch-flutter phase, the
automatic gain, the glottal cycle counter in ``wavegen.c``) plus a random
generator for breath noise, so synthesising the same text twice in one
library instance gives different samples (even different lengths).  Every
call therefore runs in a *fresh* instance: a private copy of the library is
``dlopen``-ed, initialised, used for one utterance and ``dlclose``-d (about
3 ms of overhead).  The random seeds (espeak's and libc's ``rand``) are fixed
before each utterance.  Same text + voice + parameters -> bit-identical audio.

Memory.  espeak-ng 1.52's ``espeak_Terminate`` does not free the voice it
loaded, so each utterance leaves about 2–3 KB of heap behind (measured:
≈1 MB per 500 utterances).  Thousands of sentences are harmless; for
10^5 or more, synthesise in worker processes.

Thread safety.  espeak-ng is a global C library: all use goes through one
module-level lock, and the ctypes callback object is a module global so it
can never be garbage-collected while C holds its pointer.
"""

from __future__ import annotations

import atexit
import bisect
import contextlib
import ctypes
import os
import re
import shutil
import tempfile
import threading
from typing import NamedTuple

import _ctypes
import espeakng_loader
import numpy as np

from . import SAMPLE_RATE
from .audio import resample
from .errors import UserError

#: Five distinct voices for the TTS-voice evaluation condition: two male,
#: two female (one US and one British each) and one other accent (Scottish
#: male with a darker timbre).  Median F0 / spectral centroid measured on a
#: 5.5 s sentence: 102 Hz / 2.2 kHz, 92 Hz / 2.0 kHz, 199 Hz / 2.3 kHz,
#: 173 Hz / 2.1 kHz, 104 Hz / 1.8 kHz.
DEFAULT_TTS_VOICES: tuple[str, ...] = (
    "en-us+m3",           # US English, male
    "en-gb-x-rp+m1",      # British (RP), male, lower pitch
    "en-us+f3",           # US English, female, high pitch
    "en-gb-x-rp+f4",      # British (RP), female
    "en-gb-scotland+m7",  # Scottish English, male, dark timbre
)

#: espeak's native output rate (Hz); audio is resampled to 16 kHz.
NATIVE_SAMPLE_RATE = 22050

RATE_RANGE = (80, 450)   # words per minute (espeak default 175)
PITCH_RANGE = (0, 100)   # 0-100, 50 = the voice's own pitch
INTONATION_RANGE = (0, 100)  # pitch range 0 (monotone) - 100, 50 = normal

# speak_lib.h constants
_AUDIO_OUTPUT_SYNCHRONOUS = 0x02
_INITIALIZE_DONT_EXIT = 0x8000
_POS_CHARACTER = 1
_CHARS_UTF8 = 1
_ENDPAUSE = 0x1000
_PARAM_RATE, _PARAM_PITCH, _PARAM_RANGE = 1, 3, 4
_EVENT_LIST_TERMINATED, _EVENT_WORD = 0, 1
_RAND_SEED = 1
# Languages espeak lists under English that do not read ordinary English text.
_EXCLUDED_LANGUAGES = frozenset({"en-shaw"})  # Shavian alphabet


class WordTiming(NamedTuple):
    """One spoken word: its text and [start, end) time in seconds."""

    word: str
    start: float
    end: float


class _Event(ctypes.Structure):
    _fields_ = [("type", ctypes.c_int), ("unique_identifier", ctypes.c_uint),
                ("text_position", ctypes.c_int), ("length", ctypes.c_int),
                ("audio_position", ctypes.c_int), ("sample", ctypes.c_int),
                ("user_data", ctypes.c_void_p), ("id", ctypes.c_void_p)]


class _Voice(ctypes.Structure):
    _fields_ = [("name", ctypes.c_char_p), ("languages", ctypes.c_char_p),
                ("identifier", ctypes.c_char_p), ("gender", ctypes.c_ubyte),
                ("age", ctypes.c_ubyte), ("variant", ctypes.c_ubyte), ("xx1", ctypes.c_ubyte),
                ("score", ctypes.c_int), ("spare", ctypes.c_void_p)]


_SynthCallback = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(ctypes.c_short), ctypes.c_int,
                                  ctypes.POINTER(_Event))

_LOCK = threading.RLock()
_chunks: list[np.ndarray] = []                 # int16 audio of the utterance in progress
_words: list[tuple[int, int, int]] = []        # (text_position, length, audio ms)
_private_lib: str | None = None               # this process's copy of libespeak-ng
_in_use = False                                # a library instance is loaded right now
_voice_cache: dict[str, object] = {}
_LIBC = ctypes.CDLL(None)


def _on_synth(wav, n_samples, events) -> int:
    """espeak's synth callback: collect audio and word events; 0 = continue."""
    if n_samples > 0 and wav:
        _chunks.append(np.ctypeslib.as_array(wav, shape=(n_samples,)).copy())
    i = 0
    while events[i].type != _EVENT_LIST_TERMINATED:
        ev = events[i]
        if ev.type == _EVENT_WORD:
            _words.append((ev.text_position, ev.length, ev.audio_position))
        i += 1
    return 0


_CALLBACK = _SynthCallback(_on_synth)  # module global: C keeps this pointer


# ----------------------------------------------------------------------------
# Library instances
# ----------------------------------------------------------------------------

def _library_path() -> str:
    """Path of a private copy of libespeak-ng (made on first use).

    A file nobody else in the process has open guarantees that ``dlclose``
    really unloads it, which is what resets espeak's statics.  Forked
    children reuse the parent's copy (it is unloaded between calls); only
    the creating process deletes it at exit.  Falls back to the wheel's own
    file when no loadable copy can be made (e.g. a ``noexec`` temp dir).
    """
    global _private_lib
    if _private_lib and os.path.exists(_private_lib):
        return _private_lib
    src = espeakng_loader.get_library_path()
    try:
        tmpdir = tempfile.mkdtemp(prefix="cospeech-espeak-")
        path = os.path.join(tmpdir, "libespeak-ng.so")
        shutil.copy2(src, path)
        _ctypes.dlclose(ctypes.CDLL(path)._handle)
    except OSError:
        return src
    _private_lib = path
    atexit.register(_remove_private_copy, os.getpid(), tmpdir)
    return path


def _remove_private_copy(pid: int, tmpdir: str) -> None:
    if os.getpid() == pid:
        shutil.rmtree(tmpdir, ignore_errors=True)


def _after_fork_in_child() -> None:
    """A fork can happen while another thread holds the lock (and a loaded
    instance): give the child a fresh lock and, if an instance was loaded,
    a fresh library copy so its state is not inherited."""
    global _LOCK, _private_lib, _in_use
    _LOCK = threading.RLock()
    _chunks.clear()
    _words.clear()
    if _in_use:
        _private_lib, _in_use = None, False


os.register_at_fork(after_in_child=_after_fork_in_child)


def _declare(lib) -> None:
    lib.espeak_Initialize.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_char_p, ctypes.c_int]
    lib.espeak_Initialize.restype = ctypes.c_int
    lib.espeak_SetSynthCallback.argtypes = [_SynthCallback]
    lib.espeak_SetSynthCallback.restype = None
    lib.espeak_SetVoiceByName.argtypes = [ctypes.c_char_p]
    lib.espeak_SetVoiceByName.restype = ctypes.c_int
    lib.espeak_SetParameter.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int]
    lib.espeak_SetParameter.restype = ctypes.c_int
    lib.espeak_Synth.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_uint, ctypes.c_int,
                                 ctypes.c_uint, ctypes.c_uint, ctypes.c_void_p, ctypes.c_void_p]
    lib.espeak_Synth.restype = ctypes.c_int
    lib.espeak_Synchronize.restype = ctypes.c_int
    lib.espeak_Terminate.restype = ctypes.c_int
    lib.espeak_ListVoices.argtypes = [ctypes.POINTER(_Voice)]
    lib.espeak_ListVoices.restype = ctypes.POINTER(ctypes.POINTER(_Voice))
    lib.espeak_ng_SetRandSeed.argtypes = [ctypes.c_long]
    lib.espeak_ng_SetRandSeed.restype = ctypes.c_int


@contextlib.contextmanager
def _engine():
    """A freshly loaded and initialised espeak-ng, unloaded on exit.  Hold _LOCK."""
    global _in_use
    lib = ctypes.CDLL(_library_path())
    _in_use = True
    try:
        _declare(lib)
        rate = lib.espeak_Initialize(_AUDIO_OUTPUT_SYNCHRONOUS, 0,
                                     espeakng_loader.get_data_path().encode(), _INITIALIZE_DONT_EXIT)
        if rate != NATIVE_SAMPLE_RATE:
            raise RuntimeError(f"espeak-ng failed to initialise (returned {rate}); "
                               f"data path {espeakng_loader.get_data_path()}")
        try:
            lib.espeak_SetSynthCallback(_CALLBACK)
            yield lib
        finally:
            lib.espeak_Terminate()
    finally:
        _ctypes.dlclose(lib._handle)
        _in_use = False


# ----------------------------------------------------------------------------
# Voices
# ----------------------------------------------------------------------------

def _voice_list(lib, spec) -> list[_Voice]:
    arr = lib.espeak_ListVoices(spec)
    out, i = [], 0
    while arr[i]:
        out.append(arr[i].contents)
        i += 1
    return out


def _catalogue() -> tuple[tuple[str, ...], dict[str, str]]:
    """(English language names, {lowercase variant: file name}); cached."""
    if "languages" not in _voice_cache:
        with _LOCK, _engine() as lib:
            langs = set()
            for v in _voice_list(lib, None):
                base = v.identifier.decode().rsplit("/", 1)[-1].lower()
                first_language = (v.languages or b"")[1:].decode(errors="replace")
                if first_language.startswith("en") and base not in _EXCLUDED_LANGUAGES:
                    langs.add(base)
            spec = _Voice()
            spec.languages = b"variant"
            variants = {}
            for v in _voice_list(lib, ctypes.byref(spec)):
                name = v.identifier.decode().rsplit("/", 1)[-1]
                variants[name.lower()] = name
        _voice_cache["variants"] = variants
        _voice_cache["languages"] = tuple(sorted(langs))
    return _voice_cache["languages"], _voice_cache["variants"]


def list_voices(*, variants: bool = True) -> list[str]:
    """All English voice names: languages, then ``language+variant`` pairs (sorted).

    With ``variants=False`` only the languages (``en``, ``en-us``, ...).
    """
    langs, var = _catalogue()
    out = list(langs)
    if variants:
        out += [f"{lang}+{name}" for lang in langs for name in sorted(var.values(), key=str.lower)]
    return out


def resolve_voice(voice: str) -> str:
    """Canonical espeak name for ``voice`` (case-insensitive), or :class:`UserError`."""
    if not isinstance(voice, str) or not voice.strip():
        raise UserError(f"voice must be a non-empty string, got {voice!r}")
    langs, var = _catalogue()
    lang, _, variant = voice.strip().partition("+")
    lang = lang.lower()
    if lang not in langs or (variant and variant.lower() not in var):
        examples = ", ".join(("en-us", "en", "en-gb-x-rp") + DEFAULT_TTS_VOICES)
        raise UserError(f"unknown TTS voice {voice!r}: use an English language ({', '.join(langs)}) "
                        f"optionally with '+variant' (e.g. {examples}); list_voices() has all "
                        f"{len(langs) * (len(var) + 1)}")
    return f"{lang}+{var[variant.lower()]}" if variant else lang


# ----------------------------------------------------------------------------
# Synthesis
# ----------------------------------------------------------------------------

def _check_param(name: str, value, bounds: tuple[int, int]) -> int | None:
    if value is None:
        return None
    is_int = isinstance(value, (int, np.integer)) and not isinstance(value, bool)
    if not (is_int and bounds[0] <= value <= bounds[1]):
        raise UserError(f"{name} must be an integer in [{bounds[0]}, {bounds[1]}], got {value!r}")
    return int(value)


def _check_text(text) -> str:
    if not isinstance(text, str):
        raise UserError(f"text must be a string, got {type(text).__name__}")
    if not text.strip():
        raise UserError("cannot speak empty text")
    if "\x00" in text:
        raise UserError("text contains a NUL character")
    return text


def _synthesize(text: str, voice: str, rate, pitch, intonation) -> tuple[np.ndarray, list]:
    """Native-rate int16 audio and raw word events (position, length, ms)."""
    text = _check_text(text)
    params = [(_PARAM_RATE, _check_param("rate", rate, RATE_RANGE)),
              (_PARAM_PITCH, _check_param("pitch", pitch, PITCH_RANGE)),
              (_PARAM_RANGE, _check_param("intonation", intonation, INTONATION_RANGE))]
    name = resolve_voice(voice)
    data = text.encode("utf-8") + b"\x00"
    with _LOCK, _engine() as lib:
        if lib.espeak_SetVoiceByName(name.encode()) != 0:
            raise UserError(f"espeak-ng could not load voice {name!r}")
        for param, value in params:
            if value is not None:
                lib.espeak_SetParameter(param, value, 0)
        lib.espeak_ng_SetRandSeed(_RAND_SEED)
        _LIBC.srand(_RAND_SEED)  # wavegen's breath noise uses libc rand()
        _chunks.clear()
        _words.clear()
        try:
            status = lib.espeak_Synth(data, len(data), 0, _POS_CHARACTER, 0,
                                      _CHARS_UTF8 | _ENDPAUSE, None, None)
            lib.espeak_Synchronize()
            if status != 0:
                raise RuntimeError(f"espeak_Synth failed with status {status}")
            audio = np.concatenate(_chunks) if _chunks else np.zeros(0, dtype=np.int16)
            return audio, list(_words)
        finally:
            _chunks.clear()
            _words.clear()


def speak(text: str, voice: str = "en-us", *, rate: int | None = None, pitch: int | None = None,
          intonation: int | None = None) -> tuple[np.ndarray, int]:
    """Synthesise ``text``: returns (audio (N,) float32 in [-1, 1], 16000).

    ``voice``: see :func:`list_voices`.  ``rate``: words per minute (80–450,
    espeak default 175).  ``pitch``: 0–100, 50 keeps the voice's own pitch.
    ``intonation``: pitch range 0 (monotone) – 100, 50 = normal.  ``None``
    keeps espeak's default.  Ends with a short sentence-final pause.
    Deterministic; thread-safe.  Raises :class:`UserError` for empty text, an
    unknown voice or an out-of-range parameter.
    """
    native, _ = _synthesize(text, voice, rate, pitch, intonation)
    return _to_output(native), SAMPLE_RATE


def speak_with_words(text: str, voice: str = "en-us", *, rate: int | None = None,
                     pitch: int | None = None, intonation: int | None = None
                     ) -> tuple[np.ndarray, int, list[WordTiming]]:
    """Like :func:`speak`, plus word timings: (audio, 16000, [WordTiming, ...]).

    Each word's ``start`` is espeak's word event (seconds from the start of
    the audio); its ``end`` is where the audio falls silent before the next
    word starts (or before the end).  ``word`` is the text as written
    (``"42"`` stays one word, spoken "forty-two").
    """
    native, events = _synthesize(text, voice, rate, pitch, intonation)
    audio = _to_output(native)
    return audio, SAMPLE_RATE, _word_timings(text, events, audio)


def _to_output(native: np.ndarray) -> np.ndarray:
    return resample(native.astype(np.float32) / 32768.0, NATIVE_SAMPLE_RATE, SAMPLE_RATE)


_WORD_PUNCTUATION = ".,!?;:\"'()[]{}<>…—–-“”‘’«»"


def _spoken_tokens(text: str) -> list[tuple[int, str]]:
    """(character offset, word) of each whitespace token that has a letter or digit."""
    out = []
    for m in re.finditer(r"\S+", text):
        if any(ch.isalnum() for ch in m.group()):
            out.append((m.start(), m.group().strip(_WORD_PUNCTUATION) or m.group()))
    return out


def _word_timings(text: str, events: list, audio: np.ndarray, sr: int = SAMPLE_RATE,
                  frame_s: float = 0.005, floor_db: float = -40.0) -> list[WordTiming]:
    """One [start, end) per written word, from espeak's word events.

    espeak emits several events for a token it expands ("42" -> "forty two")
    — merged — and sometimes none for a short word it joins to a neighbour
    ("for the café") — such words share the span of the preceding event,
    split in proportion to their lengths.  A span ends where the audio last
    rises above ``floor_db`` (relative to the loudest 5 ms frame) before the
    next span starts.
    """
    tokens = _spoken_tokens(text)
    if not events or not tokens:
        return []
    duration = len(audio) / sr
    hop = max(int(round(frame_s * sr)), 1)
    n = len(audio) // hop
    rms = np.sqrt((audio[:n * hop].astype(np.float64).reshape(n, hop) ** 2).mean(axis=1))
    active = rms > (rms.max() if n else 0.0) * 10 ** (floor_db / 20)

    offsets = [off for off, _ in tokens]
    groups: list[tuple[int, float]] = []  # (first token index, start s)
    for pos, _, ms in events:  # text_position is 1-based, in characters
        tok = max(bisect.bisect_right(offsets, max(pos - 1, 0)) - 1, 0)
        if not groups or tok > groups[-1][0]:
            groups.append((tok, min(ms / 1000.0, duration)))
    groups[0] = (0, groups[0][1])

    out = []
    for g, (tok, start) in enumerate(groups):
        last_tok = groups[g + 1][0] if g + 1 < len(groups) else len(tokens)
        limit = groups[g + 1][1] if g + 1 < len(groups) else duration
        f0, f1 = int(start / frame_s), min(int(limit / frame_s), n)  # frames wholly before limit
        on = np.flatnonzero(active[f0:f1])
        end = (f0 + on[-1] + 1) * frame_s if len(on) else limit
        end = min(max(end, start + frame_s), max(limit, start + frame_s))
        words = [w for _, w in tokens[tok:last_tok]]
        cuts = start + (end - start) * np.cumsum([0] + [len(w) for w in words]) / sum(len(w) for w in words)
        out += [WordTiming(w, float(a), float(b)) for w, a, b in zip(words, cuts[:-1], cuts[1:])]
    return out
