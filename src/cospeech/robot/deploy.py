"""Real-time deployment loop (paper §IV-D, §V-C): text → speech → gesture windows → robot.

One conversational turn::

    user audio ──asr──► user text ──llm──► reply text ──tts──► speech (16 kHz)
        speech ──gesture source, window by window──► dirvecs (15 Hz)
        dirvecs ──retarget──► NAO arm angles ──NaoPlayer──► robot (+ the speech)

Every step is a plain Python callable, so any engine plugs in:

* ``asr(audio: (N,) float32 @ 16 kHz) -> str`` (optional: turns may start from text);
* ``llm(text: str) -> str`` (optional; default: say the text itself).
  :class:`OpenAIChat` is an optional client for any OpenAI-compatible
  ``/chat/completions`` endpoint (standard library HTTP; never required);
* the gesture source: an object with ``push(chunk (n,) @ 16 kHz) -> (T_new,
  126)`` unit dirvecs @ 15 Hz and ``flush() -> (T_rest, 126)``, i.e.
  :class:`cospeech.generation.WindowStream`, or a plain callable ``chunk ->
  frames`` (wrapped by :class:`CallableSource`).  A new source is made per
  utterance by ``source_factory()``;
* speech: :func:`cospeech.tts.speak` (the project's offline voices).

Latency equation.  Window k's gestures must be ready before the robot
finishes window k−1, so per window the budget is the paper's 2.27-s window
(34 frames at 15 Hz)::

    margin_k = 2.27 s − (t_generate,k + t_retarget,k)    (> 0 for real time)

:func:`gesture_windows` measures both terms per window (wall clock around
``push``/``flush`` and around :func:`cospeech.robot.retarget.retarget`) and
attaches them to each :class:`~cospeech.robot.nao.TrajectoryWindow`; the
player adds when each window left and the slack the robot actually had.
The speech is pushed in the chunks that complete each generation window
(36,267 samples, then 32,000 = the 30-frame hop), so window k's frames
appear as soon as its audio exists.

This module never imports :mod:`cospeech.training`.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .. import FPS, SAMPLE_RATE
from ..errors import UserError
from ..skeleton import DIM
from .nao.report import PlayReport
from .nao.windows import WINDOW_S, TrajectoryWindow

#: Audio samples that complete generation window 0 (34 frames: 36,267) and each later one (30 frames: 32,000).
FIRST_CHUNK = round(34 / FPS * SAMPLE_RATE)
HOP_CHUNK = round(30 / FPS * SAMPLE_RATE)


class CallableSource:
    """Adapt ``fn(chunk (n,) @ 16 kHz) -> (T_new, 126) dirvecs`` to the push/flush source interface."""

    def __init__(self, fn: Callable[[np.ndarray], np.ndarray], flush: Callable[[], np.ndarray] | None = None):
        self.fn, self._flush = fn, flush

    def push(self, chunk: np.ndarray) -> np.ndarray:
        return self.fn(chunk)

    def flush(self) -> np.ndarray:
        return self._flush() if self._flush is not None else np.zeros((0, DIM), dtype=np.float32)


def as_source(source):
    """A push/flush object as is; a plain callable wrapped in :class:`CallableSource`."""
    if hasattr(source, "push") and hasattr(source, "flush"):
        return source
    if callable(source):
        return CallableSource(source)
    raise UserError(f"a gesture source needs push()/flush() or must be callable, got {type(source).__name__}")


def _frames(x, what: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float32)
    if a.size == 0:
        return np.zeros((0, DIM), dtype=np.float32)
    if a.ndim != 2 or a.shape[1] != DIM:
        raise UserError(f"gesture source {what} returned shape {a.shape}, expected (T, {DIM})")
    return a


def retarget_window(dirvec: np.ndarray, *, prev=None, t0: float = 0.0):
    """Retarget one generated window (TED-frame dirvecs at 15 Hz) continuing from ``prev`` (8,) rad.

    :func:`cospeech.robot.retarget.retarget` with ``check=False``: model output
    is in the TED frame by construction, and a 2-s window of generated motion
    is too short for the clip-level handedness test (its cue, the nose, may
    move freely).  Smoothing, limits and speed limits apply as always.
    """
    from .retarget import retarget

    return retarget(dirvec, prev=prev, t0=t0, check=False)


def gesture_windows(audio: np.ndarray, source, *, retarget_fn: Callable | None = None, prev=None,
                    first_chunk: int = FIRST_CHUNK, hop_chunk: int = HOP_CHUNK,
                    pace: bool = False) -> Iterator[TrajectoryWindow]:
    """Stream ``audio`` (N,) @ 16 kHz through ``source``; yield retargeted windows as they are ready.

    Each yielded :class:`~cospeech.robot.nao.TrajectoryWindow` holds the new
    frames' NAO angles (rad) at times ``frame / 15`` s from the utterance
    start, and ``timing = {"generate_s", "retarget_s", "first_frame"}`` (wall
    seconds spent in the source and in ``retarget_fn``).  ``retarget_fn``
    defaults to :func:`cospeech.robot.retarget.retarget`; it receives
    ``(dirvec, prev=last angles, t0=first frame time)`` so velocity limits and
    held singular angles continue across windows.  ``pace=True`` waits
    before each chunk until that much speech would have been synthesised in
    real time (a streaming TTS); the default pushes as fast as the consumer
    pulls, which is how the offline TTS delivers it (all at once).
    """
    if retarget_fn is None:
        retarget_fn = retarget_window
    a = np.asarray(audio, dtype=np.float32).reshape(-1)
    if len(a) == 0:
        raise UserError("no speech to gesture to (empty audio)")
    src = as_source(source)
    frame = 0
    last = None if prev is None else np.asarray(prev, dtype=np.float64)
    bounds = [0, min(first_chunk, len(a))]
    while bounds[-1] < len(a):
        bounds.append(min(bounds[-1] + hop_chunk, len(a)))
    t_start = time.monotonic()
    steps = [(bounds[i], bounds[i + 1]) for i in range(len(bounds) - 1)] + [None]
    for step in steps:
        if pace and step is not None:
            wait = step[1] / SAMPLE_RATE - (time.monotonic() - t_start)
            if wait > 0:
                time.sleep(wait)
        t = time.monotonic()
        out = _frames(src.push(a[step[0]:step[1]]) if step is not None else src.flush(),
                      "push()" if step is not None else "flush()")
        gen = time.monotonic() - t
        if len(out) == 0:
            continue
        t = time.monotonic()
        traj = retarget_fn(out, prev=last, t0=frame / FPS)
        ret = time.monotonic() - t
        last = traj.angles[-1]
        yield TrajectoryWindow(traj.times, traj.angles,
                               {"generate_s": gen, "retarget_s": ret, "first_frame": frame})
        frame += len(out)


def ready_pose(retarget_fn: Callable | None = None) -> np.ndarray:
    """The arms' pose to get ready in while the speech is synthesised: ``(8,)`` rad.

    The retargeted mean pose :data:`cospeech.skeleton.MEAN_DIR_VEC`, which is
    the generator's window-0 seed (model space zero), so window 0 starts near
    it and :meth:`~cospeech.robot.nao.NaoPlayer.play` blends it in from there.
    """
    from ..skeleton import MEAN_DIR_VEC
    from ..timebase import WINDOW

    fn = retarget_window if retarget_fn is None else retarget_fn
    # one window of the held pose; its last frame is past any start-up of the retargeter's smoothing
    mean = np.tile(np.asarray(MEAN_DIR_VEC, dtype=np.float32), (WINDOW, 1))
    return np.asarray(fn(mean).angles[-1], dtype=np.float64)


def warm_up(source_factory: Callable[[], object]) -> float:
    """Run one generation window on silence so the first real window does not pay torch's start-up.

    (Measured on this machine's CPU with the tiny model: the first window of a
    process took 5.2 s, later ones ~0.1 s at DDIM-50.)  Returns the seconds spent.
    """
    t = time.monotonic()
    src = as_source(source_factory())
    src.push(np.zeros(FIRST_CHUNK, dtype=np.float32))
    return time.monotonic() - t


# ----------------------------------------------------------------------------
# LLM client (optional)
# ----------------------------------------------------------------------------

class LLMError(UserError):
    """The LLM endpoint failed or answered something unusable."""


class OpenAIChat:
    """``llm(text) -> reply`` over an OpenAI-compatible ``POST {base_url}/chat/completions``.

    ``base_url`` e.g. ``http://127.0.0.1:8000/v1``; ``api_key`` sent as a
    Bearer token when given; ``system``: the system prompt; ``history``:
    keep the conversation (user and assistant turns) across calls;
    ``timeout`` in seconds.  Standard library only.
    """

    def __init__(self, base_url: str, model: str, *, api_key: str | None = None,
                 system: str | None = "You are a friendly robot. Answer in one or two short spoken sentences.",
                 history: bool = True, timeout: float = 30.0, temperature: float | None = None,
                 max_tokens: int | None = 200):
        if not base_url.startswith(("http://", "https://")):
            raise UserError(f"LLM URL must start with http:// or https://, got {base_url!r}")
        self.url = base_url.rstrip("/") + "/chat/completions"
        self.model, self.api_key, self.timeout = model, api_key, timeout
        self.temperature, self.max_tokens = temperature, max_tokens
        self.keep_history = history
        self.messages: list[dict] = [{"role": "system", "content": system}] if system else []

    def __call__(self, text: str) -> str:
        msgs = self.messages + [{"role": "user", "content": text}]
        body = {"model": self.model, "messages": msgs}
        if self.temperature is not None:
            body["temperature"] = self.temperature
        if self.max_tokens is not None:
            body["max_tokens"] = self.max_tokens
        headers = {"Content-Type": "application/json"}
        if self.api_key:
            headers["Authorization"] = f"Bearer {self.api_key}"
        req = urllib.request.Request(self.url, data=json.dumps(body).encode(), headers=headers, method="POST")
        try:
            with urllib.request.urlopen(req, timeout=self.timeout) as r:
                data = json.loads(r.read().decode("utf-8"))
        except urllib.error.HTTPError as e:
            raise LLMError(f"{self.url}: HTTP {e.code} {e.reason}") from None
        except (urllib.error.URLError, TimeoutError, OSError) as e:
            raise LLMError(f"{self.url}: {getattr(e, 'reason', e)}") from None
        except json.JSONDecodeError as e:
            raise LLMError(f"{self.url}: answer is not JSON ({e})") from None
        try:
            reply = data["choices"][0]["message"]["content"]
        except (KeyError, IndexError, TypeError):
            raise LLMError(f"{self.url}: no choices[0].message.content in the answer") from None
        if not isinstance(reply, str) or not reply.strip():
            raise LLMError(f"{self.url}: empty reply")
        if self.keep_history:
            self.messages = msgs + [{"role": "assistant", "content": reply}]
        return reply.strip()


# ----------------------------------------------------------------------------
# The loop
# ----------------------------------------------------------------------------

@dataclass
class WindowLatency:
    """One window of the latency equation (seconds): margin = 2.27 − (generate + retarget)."""

    index: int
    first_frame: int
    frames: int
    generate_s: float
    retarget_s: float
    margin_s: float


@dataclass
class TurnReport:
    """One turn: the texts, step times (s), per-window latency, and the playback report if a robot played it."""

    user_text: str
    reply_text: str
    asr_s: float | None
    llm_s: float | None
    tts_s: float
    speech_s: float
    windows: list[WindowLatency] = field(default_factory=list)
    play: PlayReport | None = None

    @property
    def real_time(self) -> bool:
        """Every window met the latency equation (margin > 0)."""
        return all(w.margin_s > 0 for w in self.windows)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["play"] = self.play.to_dict() if self.play is not None else None
        d["real_time"] = self.real_time
        return d

    def lines(self) -> list[str]:
        out = [f"turn: asr {_ms(self.asr_s)}  llm {_ms(self.llm_s)}  tts {_ms(self.tts_s)}  "
               f"speech {self.speech_s:.2f} s  {len(self.windows)} windows"]
        for w in self.windows:
            out.append(f"  window {w.index:3d} frames {w.first_frame:4d}+{w.frames:2d}: generate "
                       f"{w.generate_s * 1e3:8.1f} ms  retarget {w.retarget_s * 1e3:6.2f} ms  "
                       f"margin {w.margin_s:+.3f} s (of {WINDOW_S:.2f} s)")
        if self.windows:
            m = min(w.margin_s for w in self.windows)
            out.append(f"  min margin {m:+.3f} s: {'real time' if self.real_time else 'NOT real time'}")
        return out


def _ms(x) -> str:
    return "-" if x is None else f"{x * 1e3:.1f} ms"


class Deployment:
    """The turn loop: (asr) → (llm) → tts → gesture windows → retarget → robot.

    ``source_factory()``: a fresh gesture source per utterance (e.g.
    ``lambda: WindowStream(model, style=s, sampler="ddim", steps=50)``).
    ``player``: a connected :class:`~cospeech.robot.nao.NaoPlayer`, or None
    for a dry run (windows are produced and timed, nothing moves).
    ``asr``/``llm``: callables (see the module doc).  ``voice``: offline TTS
    voice.  ``speech``: ``"audio"`` plays the synthesised WAV through
    ``ALAudioPlayer`` (the gestures were timed to exactly this audio),
    ``"robot-tts"`` lets the robot say the text with its own voice
    (``ALTextToSpeech``; its timing differs from the gestures').  WAVs go to
    ``audio_dir`` (default: a temporary folder removed by :meth:`close`);
    ``robot_audio_dir`` is where the robot sees that folder (default: the
    same path — right for a virtual NAO on this machine; for a real robot
    mount or sync the folder).  ``ready``: ``(8,)`` rad (e.g. :func:`ready_pose`):
    at each turn's start the arms head there while the reply is made and
    synthesised (:meth:`~cospeech.robot.nao.NaoPlayer.get_ready`), so window 0
    leaves as soon as it exists; None: the blocking get-ready move after it.
    """

    def __init__(self, source_factory: Callable[[], object], *, player=None, asr: Callable | None = None,
                 llm: Callable | None = None, voice: str = "en-us", speech: str = "audio",
                 audio_dir: str | os.PathLike | None = None, robot_audio_dir: str | None = None,
                 retarget_fn: Callable | None = None, log: Callable[[str], None] | None = None,
                 ready: np.ndarray | None = None):
        if speech not in ("audio", "robot-tts"):
            raise UserError(f"speech must be 'audio' or 'robot-tts', got {speech!r}")
        self.source_factory, self.player, self.asr, self.llm = source_factory, player, asr, llm
        self.voice, self.speech, self.retarget_fn = voice, speech, retarget_fn
        self.log = log or (lambda s: None)
        self._tmp = None
        if audio_dir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="cospeech-deploy-")
            audio_dir = self._tmp.name
        self.audio_dir = Path(audio_dir)
        self.robot_audio_dir = robot_audio_dir
        self.ready = None if ready is None else np.asarray(ready, dtype=np.float64)
        self.turns = 0

    def respond(self, *, text: str | None = None, audio: np.ndarray | None = None) -> TurnReport:
        """Run one turn from user ``text`` or user ``audio`` ((N,) @ 16 kHz, needs ``asr``)."""
        from .. import tts
        from ..audio import save_wav

        if (text is None) == (audio is None):
            raise UserError("a turn starts from text or from audio (one of them)")
        asr_s = llm_s = None
        if audio is not None and self.asr is None:
            raise UserError("a spoken turn needs an asr callable")
        if self.player is not None and self.ready is not None:
            self.player.get_ready(self.ready)  # the arms move while the reply is thought of and synthesised
        if audio is not None:
            t = time.monotonic()
            text = self.asr(np.asarray(audio, dtype=np.float32))
            asr_s = time.monotonic() - t
        if not isinstance(text, str) or not text.strip():
            raise UserError("nothing to answer: the user text is empty")
        reply = text
        if self.llm is not None:
            t = time.monotonic()
            reply = self.llm(text)
            llm_s = time.monotonic() - t
        t = time.monotonic()
        speech, sr = tts.speak(reply, self.voice)
        tts_s = time.monotonic() - t
        report = TurnReport(user_text=text, reply_text=reply, asr_s=asr_s, llm_s=llm_s, tts_s=tts_s,
                            speech_s=len(speech) / sr)
        self.turns += 1
        windows = self._timed(gesture_windows(speech, self.source_factory(), retarget_fn=self.retarget_fn),
                              report)
        if self.player is None:
            for _ in windows:
                pass
        elif self.speech == "robot-tts":
            report.play = self.player.play(windows, text=reply)
        else:
            wav = save_wav(self.audio_dir / f"turn_{self.turns:03d}.wav", speech, sr)
            robot_path = (str(wav.resolve()) if self.robot_audio_dir is None
                          else f"{self.robot_audio_dir.rstrip('/')}/{wav.name}")
            report.play = self.player.play(windows, audio=robot_path)
        for line in report.lines():
            self.log(line)
        return report

    @staticmethod
    def _timed(windows: Iterator[TrajectoryWindow], report: TurnReport) -> Iterator[TrajectoryWindow]:
        for k, w in enumerate(windows):
            gen, ret = w.timing["generate_s"], w.timing["retarget_s"]
            report.windows.append(WindowLatency(index=k, first_frame=int(w.timing["first_frame"]),
                                                frames=len(w.times), generate_s=gen, retarget_s=ret,
                                                margin_s=WINDOW_S - (gen + ret)))
            yield w

    def close(self) -> None:
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> "Deployment":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def latency_summary(windows: list[WindowLatency]) -> dict:
    """Mean / max generation and retarget time and min margin over windows (seconds)."""
    if not windows:
        return {"windows": 0}
    g = np.array([w.generate_s for w in windows])
    r = np.array([w.retarget_s for w in windows])
    m = np.array([w.margin_s for w in windows])
    return {"windows": len(windows), "generate_mean_s": float(g.mean()), "generate_max_s": float(g.max()),
            "retarget_mean_s": float(r.mean()), "retarget_max_s": float(r.max()),
            "margin_min_s": float(m.min()), "window_s": WINDOW_S, "real_time": bool(np.all(m > 0)),
            "finite": bool(all(math.isfinite(x) for x in m))}


__all__ = ["FIRST_CHUNK", "HOP_CHUNK", "CallableSource", "Deployment", "LLMError", "OpenAIChat", "TurnReport",
           "WindowLatency", "as_source", "gesture_windows", "latency_summary", "retarget_window", "warm_up"]
