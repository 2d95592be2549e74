"""The short Python API: load a model, enroll a person, generate for speech, retarget to a NAO.

    from cospeech import GesturePipeline

    pipe = GesturePipeline.load()                      # the shipped model (or a run directory / checkpoint)
    alice = pipe.enroll("alice.bvh")                   # 9.6 s of motion -> a Style, one forward pass
    motion = pipe.generate(text="Nice to meet you.", style=alice)   # (T, 126) unit dirvecs at 15 Hz
    robot = pipe.retarget(motion)                      # NAO arm Trajectory: 8 joints, radians

Each call is a thin door onto the module that does the work
(:func:`cospeech.enrollment.enroll_style`, :func:`cospeech.generation.load_generator`,
:func:`cospeech.robot.retarget`); the pipeline holds the loaded network and
its defaults (the package's sampler, the model's tuned g_s, g_a and
g_s_max_t), so nothing is loaded twice.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from . import SAMPLE_RATE
from .config import DEFAULT_SAMPLER, ddim_eta_options, sampling_choice
from .errors import UserError


@dataclass
class Generation:
    """What :meth:`GesturePipeline.generate` returns: the motion and the speech it goes with."""

    motion: np.ndarray  # (T, 126) float32 unit dirvecs at 15 Hz
    audio: np.ndarray  # (N,) float32 speech at 16 kHz, N = ceil(T * 16000 / 15) or more
    sr: int = SAMPLE_RATE

    def save(self, path) -> Any:
        """Write a motion ``.npz`` with its audio (``cospeech render`` / ``export`` read it)."""
        from .io import save_motion
        return save_motion(path, self.motion, audio=self.audio, sr=self.sr)


class GesturePipeline:
    """A personalized gesture model, loaded once: enroll people, generate for their speech, retarget."""

    def __init__(self, model, info, *, sampler: str | None = None, steps: int | None = None,
                 eta: float | None = None, device: str = "cpu", student=None) -> None:
        self.model, self.info, self.device = model, info, device
        # sampler None: the run's own -- distilled at the student's steps for a distilled run or one that
        # ships a student, else DEFAULT_SAMPLER
        own = student[1] if student is not None else info
        distilled = own is not None and own.kind == "distilled"
        self.sampler = sampler if sampler is not None else ("distilled" if distilled else DEFAULT_SAMPLER)
        self.steps, self.eta = sampling_choice(self.sampler, steps, eta, "eta", "steps")
        if distilled and self.sampler == "distilled" and steps is None:
            self.steps = int(own.extra["steps"])
        #: the student ``(module, info)`` that :meth:`generate` runs (the model still enrolls), or None:
        #: only the ``distilled`` sampler uses it
        self.student = student if self.sampler == "distilled" else None

    @classmethod
    def load(cls, model: str | None = None, **options) -> "GesturePipeline":
        """``model``: a run directory, a checkpoint or a shipped model's name (default: the shipped
        ``model``, with its distilled student).  ``options``: ``sampler``, ``steps``, ``eta``, ``device``.
        A run that ships a student (:func:`cospeech.checkpoint.student_of`) generates with it unless
        ``sampler`` names another; it enrolls with the run's own style encoder."""
        from .checkpoint import load, student_of
        from .pretrained import resolve

        device = options.get("device", "cpu")
        net, info = load(resolve(model), device=device, kinds=("personalized", "distilled"))
        found = student_of(info) if options.get("sampler") in (None, "distilled") else None
        student = load(found, device=device, kinds=("distilled",)) if found is not None else None
        return cls(net, info, student=student, **options)

    @property
    def g_s(self) -> float:
        """The model's style guidance (tuned on validation people for the shipped model)."""
        return float(self.info.config.diffusion.g_s)

    @property
    def g_s_max_t(self) -> int | None:
        """The model's style-guidance interval: g_s only at timesteps t <= g_s_max_t (None: every step)."""
        return self.info.config.diffusion.g_s_max_t

    def enroll(self, recording, *, start_s: float | None = None, speaker: str | None = None):
        """A person's :class:`~cospeech.style.Style` from 144 frames (9.6 s) of ``recording``: a motion
        ``.npz``, a ``.bvh``, a Quest session folder, ``CORPUS::CLIP_ID`` or a (T, 126) array."""
        from .enrollment import enroll_style
        return enroll_style(self.model, recording, start_s=start_s, speaker=speaker, info=self.info,
                            device=self.device)

    def generate(self, audio=None, *, text: str | None = None, voice: str = "en-us", style=None,
                 g_s: float | None = None, g_a: float | None = None, g_s_max_t: int | None | str = "model",
                 seed: int = 0, smooth: float | str | None = None) -> Generation:
        """Gestures for ``audio`` (a path, or 16 kHz float samples) or for ``text`` spoken by the offline
        TTS ``voice``; with ``style`` (a Style, a style file or None for the prior's motion).

        ``g_s``, ``g_a``: the guidance of ε̂ = ε0 + g_a(ε1 − ε0) + g_s(ε2 − ε1) (None: the model's);
        ``g_s_max_t``: apply g_s only at denoising timesteps t <= g_s_max_t (weight 1 above; None: at
        every step; ``"model"``: the model's ``diffusion.g_s_max_t``); ``smooth``: each window's
        temporal smoothing (None or ``"match"``: matched to the style's enrolled jitter, else
        :data:`cospeech.config.DEFAULT_SMOOTH`; a number: that σ in frames, 0: none)."""
        from .audio import load_audio
        from .generation import load_generator

        if (audio is None) == (text is None):
            raise UserError("generate needs exactly one of audio= or text=")
        if text is not None:
            from .tts import speak
            audio, _ = speak(text, voice)
        elif not isinstance(audio, np.ndarray):
            audio = load_audio(audio)
        net, info = self.student if self.student is not None else (self.model, self.info)
        gen = load_generator(net, style, info=info, device=self.device, g_a=g_a, g_s=g_s,
                             g_s_max_t=g_s_max_t, sampler=self.sampler, steps=self.steps, seed=seed, smooth=smooth,
                             sampler_options=ddim_eta_options(self.eta, self.sampler, "eta"))
        motion = gen.generate(audio)
        return Generation(motion=motion, audio=np.asarray(audio, dtype=np.float32))

    @staticmethod
    def retarget(motion):
        """NAO arm angles of a motion (or a :class:`Generation`): a :class:`~cospeech.io.Trajectory`
        (8 joints, radians, 15 Hz; smoothed, within the joint and velocity limits)."""
        from .robot import retarget
        x = motion.motion if isinstance(motion, Generation) else motion
        return retarget(np.asarray(x), check=False)
