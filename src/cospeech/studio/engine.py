"""The studio's model: enroll people, speak text, and make generators — loaded once per server.

:class:`Engine` holds one :class:`cospeech.GesturePipeline` (the personalized
model, ``--model``) and answers for the page:

* :meth:`Engine.enroll` — a checked recording and a start time (s) -> a person
  in the store (style file, a 7.5-Hz preview of the 9.6-s span);
* :meth:`Engine.speech_from_upload` / :meth:`Engine.speech_from_text` — speech
  (16 kHz mono) stored for generation;
* :meth:`Engine.generator` — a :class:`~cospeech.generation.Generator` for one
  track: a stored person (composite guidance with their s) or ``"prior"``
  (the frozen prior network inside the model, audio guidance only), with the
  page's g_s, g_a, sampler, steps and seed.
"""

from __future__ import annotations

import json
import time

import numpy as np

from .. import FPS, SAMPLE_RATE
from ..config import SAMPLERS, ddim_eta_options, sampling_choice
from ..errors import UserError
from ..timebase import ENROLL_FRAMES
from .inputs import check_speech, read_speech_upload, safe_name
from .store import StudioStore

PRIOR = "prior"
#: TTS voices offered first in the page (any English espeak voice is accepted).
VOICES = ("en-us", "en-gb-x-rp", "en-us+f3", "en-gb-scotland+m7", "en-us+m3", "en-gb-x-rp+f4")
#: Largest number of steps the page may ask for (DDPM's full schedule is 500).
MAX_STEPS = 500


def positions(dirvec: np.ndarray) -> np.ndarray:
    """(T, 126) unit dirvecs -> (T, 43, 3) joint positions (skeleton units, TED frame: x left, y down,
    z back), rounded to 3 decimals for the page."""
    from ..skeleton import dirvec_to_positions
    return np.round(dirvec_to_positions(np.asarray(dirvec, np.float32)), 3)


class Engine:
    """The loaded model (``model``: a run, checkpoint or shipped name) and the studio's ``store``."""

    def __init__(self, store: StudioStore, model: str | None = None) -> None:
        from ..api import GesturePipeline

        self.store = store
        self.pipe = GesturePipeline.load(model)
        self.model_name = str(self.pipe.info.path)

    # -- what the page shows ---------------------------------------------------
    def describe(self) -> dict:
        d = self.pipe.info.config.diffusion
        from ..skeleton import PARENT
        from ..render.canvas import HEAD_JOINTS, HEAD_RADIUS
        return {"head": HEAD_JOINTS.tolist(), "head_radius": round(float(HEAD_RADIUS), 4), "model": self.model_name, "g_s": float(d.g_s), "g_a": float(d.g_a),
                "g_s_max_t": d.g_s_max_t, "sampler": self.pipe.sampler, "samplers": list(SAMPLERS),
                "steps": self.pipe.steps, "voices": list(VOICES), "fps": FPS,
                "sr": SAMPLE_RATE, "parents": PARENT.tolist(),
                "enroll_s": ENROLL_FRAMES / FPS}

    # -- people ----------------------------------------------------------------
    def enroll(self, rec, name: str, start_s: float | None) -> dict:
        """Enroll ``rec`` (a checked Recording) from ``start_s`` (None: the first valid span) as ``name``."""
        from ..enrollment import enrollment_start
        from ..style import save_style

        name = " ".join(str(name or rec.speaker or "person").split())[:40] or "person"
        start = enrollment_start(rec, start_s)
        style = self.pipe.enroll(rec, start_s=start / FPS, speaker=name)
        pid = self.store.new_id("people", name)
        span = rec.dirvec[start:start + ENROLL_FRAMES:2]
        person = {"id": pid, "name": name, "source": rec.source, "kind": rec.kind,
                  "start_s": round(start / FPS, 4), "seconds": round(rec.n_frames / FPS, 3),
                  "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        preview = {"fps": FPS / 2, "positions": positions(span).tolist()}
        self.store.write("people", pid, {"preview.json": preview, "person.json": person},
                         writers={"style.npz": lambda p: save_style(p, style)})
        return person

    def style_of(self, person: str):
        from ..style import load_style
        return load_style(self.store.path("people", person) / "style.npz")

    # -- speech ----------------------------------------------------------------
    def store_speech(self, audio: np.ndarray, meta: dict, stem: str) -> dict:
        from ..audio import save_wav

        sid = self.store.new_id("speech", stem)
        meta = {"id": sid, "seconds": round(len(audio) / SAMPLE_RATE, 3), **meta}
        self.store.write("speech", sid, {"speech.json": meta},
                         writers={"speech.wav": lambda p: save_wav(p, audio)})
        return meta

    def speech_from_upload(self, data: bytes, filename: str, source: str = "upload") -> dict:
        audio = read_speech_upload(data, filename)
        name = safe_name(filename, "speech")
        return self.store_speech(audio, {"source": source, "name": name}, name.rsplit(".", 1)[0])

    def speech_from_text(self, text: str, voice: str) -> dict:
        from ..tts import resolve_voice, speak

        if not isinstance(text, str) or not text.strip():
            raise UserError("type something for the voice to say")
        if len(text) > 2000:
            raise UserError(f"the text is {len(text)} characters long; keep it under 2000")
        voice = resolve_voice(voice or "en-us")
        audio, _ = speak(text.strip(), voice)
        audio = check_speech(audio, "the spoken text")
        return self.store_speech(audio, {"source": "tts", "text": text.strip(), "voice": voice}, "tts")

    def speech_audio(self, speech: str) -> np.ndarray:
        from ..audio import load_audio
        return load_audio(self.store.path("speech", speech) / "speech.wav")

    # -- generation ------------------------------------------------------------
    def settings(self, body: dict) -> dict:
        """The page's generation settings, checked: ``g_s``, ``g_a`` (None: the model's), ``sampler``,
        ``steps`` (None: the sampler's default), ``seed``."""
        def number(key, lo, hi):
            v = body.get(key)
            if v is None or v == "":
                return None
            try:
                v = float(v)
            except (TypeError, ValueError):
                raise UserError(f"{key} must be a number, got {str(v)[:20]!r}") from None
            if not (lo <= v <= hi):
                raise UserError(f"{key} must be between {lo:g} and {hi:g}, got {v:g}")
            return v

        sampler = body.get("sampler") or self.pipe.sampler  # the run's own: its student's, where it ships one
        asked = number("steps", 1, MAX_STEPS)
        steps, eta = sampling_choice(sampler, None if asked is None else int(asked))
        if asked is None and sampler == self.pipe.sampler:
            steps = self.pipe.steps  # e.g. the student's own step count
        seed = number("seed", 0, 2**31 - 1)
        return {"g_s": number("g_s", 0, 50), "g_a": number("g_a", 0, 50), "sampler": sampler, "steps": steps,
                "eta": eta, "seed": 0 if seed is None else int(seed)}

    def generator(self, person, s: dict):
        """A :class:`~cospeech.generation.Generator` for one track: a person id, :data:`PRIOR`, or a
        ``(label, Style)`` pair (a style not in the store, e.g. a report's)."""
        from ..generation import load_generator

        # the distilled sampler runs the run's student (every track: the prior's is its null style s∅)
        student = self.pipe.student if s["sampler"] == "distilled" else None
        net, info = student if student is not None else (self.pipe.model, self.pipe.info)
        common = dict(info=info, g_a=s["g_a"], sampler=s["sampler"], steps=s["steps"], seed=s["seed"],
                      sampler_options=ddim_eta_options(s["eta"], s["sampler"]))
        if person == PRIOR:
            return load_generator(net.prior if student is None else net, None, **common)
        style = person[1] if isinstance(person, tuple) else self.style_of(person)
        return load_generator(net, style, g_s=s["g_s"], **common)

    def label(self, person) -> str:
        if isinstance(person, tuple):
            return person[0]
        if person == PRIOR:
            return "prior"
        return json.loads((self.store.path("people", person) / "person.json").read_text())["name"]


__all__ = ["PRIOR", "VOICES", "Engine", "positions"]
