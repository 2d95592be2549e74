"""The evaluation protocol's inputs (paper §V): settings, models, and the test sets.

**Test sets.**  Every speaker of corpus split ``EvalConfig.split`` (default
``"test"``) in a domain (``mocap``: the 7 unseen motion-capture speakers of
the synthetic world; ``quest``: the 10 Quest 3 participants) is one
candidate of that test set; the candidate set C is all of them, so chance
is 1/|C|.  Each speaker's recordings (clips in corpus order) are split into
three disjoint parts, by the same rule for every speaker of every corpus:

* **enrollment**: frames [0, 144) of the first clip (12 windows, 9.6 s):
  the style s = E_φ(enrollment) and the per-user LoRA's training data;
* **evaluation** (own-voice speech and the real motion it came with): the
  last ⌊n/3⌋ (at least one) of the speaker's n ≥ 2 clips, or the second
  half of what follows the enrollment in a single clip; optionally capped
  at ``max_eval_seconds``;
* **prototype**: everything else (the first clip after frame 144 and the
  middle clips), whose real windows give the judge prototypes p_c.

Windows are 34 frames with stride ``EvalConfig.stride`` (10) inside each
part.  Generated motion for an evaluation span has the span's length and
is windowed the same way, so real and generated windows correspond.

**Models** (:class:`EvalModels`): run directories / checkpoints or modules
for the personalized model (ours), the prior, the FGD scorer, the human and
robot judges, the encoder-selection encoders and the ablation variants;
:meth:`EvalModels.from_dir` reads the conventional layout::

    DIR/model/        personalized run (ours)       DIR/fgd/          FGD autoencoder run
    DIR/prior/        prior run                     DIR/judge/        human-space judge run
    DIR/encoder/      CE warm-up run (attention)    DIR/judge_robot/  robot-space judge run
    DIR/encoders/{tcn,gru,attention}/               encoder-selection runs
    DIR/ablation/{frozen_ce,vae_scratch,det_scratch,ours}/   personalized runs
    DIR/ablation/lora/<speaker>/                    per-user LoRA runs

Missing entries are simply absent (the sections that need them say so).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import FPS, SAMPLE_RATE
from ..config import (DEFAULT_SAMPLER, JITTER_MATCH_FACTOR, MATCH_SMOOTH, check_jitter_factor, check_lowpass,
                      check_smoothing, sampling_choice)
from ..errors import UserError
from ..timebase import ENROLL_FRAMES, STRIDE, WINDOW, audio_start, motion_windows
from ..tts import DEFAULT_TTS_VOICES

#: Report sections, in report order.
SECTIONS = ("main", "tts", "sweep", "robot", "encoders", "ablation")
#: Sections run when ``only`` is not given (plus encoders / ablation when their models are).
DEFAULT_SECTIONS = ("main", "tts", "sweep", "robot")
#: The paper's ablation variants, in table order.
ABLATIONS = ("frozen_ce", "vae_scratch", "det_scratch", "ours", "lora")
#: The paper's encoder-selection candidates, in table order.
ENCODERS = ("tcn", "gru", "attention")


@dataclass(frozen=True, kw_only=True)
class EvalConfig:
    """Settings of one evaluation (every field lands in ``metrics["config"]``).

    ``seeds``: generation-noise seeds (five in the paper; the derangement and
    the data split do not depend on them).  ``sampler``/``steps``/``eta``: the
    reverse process (``"ddpm"`` 500 steps is the paper's; steps and η None =
    the sampler's defaults, :data:`cospeech.config.DEFAULT_STEPS` and
    ``DEFAULT_ETA``: SDE-DPM-Solver++(2M), 15 steps, by default).  ``g_a``/``g_s``: guidance of "ours" (None: the model's
    config, by default ``DiffusionConfig``'s, the paper's).  ``g_s_max_t``: the style
    guidance interval (g_s only at timesteps t <= g_s_max_t, 1 above; None: every step; ``"model"``:
    the model's ``diffusion.g_s_max_t``), for every styled condition.  ``guidance_lowpass``: σ in frames of
    the low-pass guidance (0: none; ``"model"``: the model's ``diffusion.guidance_lowpass``), for every
    guided condition.  ``sweep``: the g_s values of the
    trade-off plot.  ``primary``: the test set (domain) of the TTS, robot,
    stats, ablation and encoder-selection headline numbers.  ``tts_*``:
    the TTS condition's voices and text (``SentenceGenerator(tts_text_seed)
    .paragraph(tts_sentences)``, the same text for every voice).  ``precision``:
    the denoiser's arithmetic (``fp32``, ``bf16`` or ``int8``: see
    :class:`~cospeech.generation.WindowGenerator`).  ``eta``: DDIM's η (0 =
    deterministic; 1 with every step = DDPM's ancestral noise).  ``smooth``: the temporal smoothing of
    every generated window: ``"match"`` (default; a personalized condition matched to the jitter of the
    style's owner's enrollment motion, the prior the fixed :data:`~cospeech.config.DEFAULT_SMOOTH`) or
    a fixed σ in frames for every condition (:func:`cospeech.generation.load_generator`; the real
    motion is never smoothed); ``jitter_factor``: c of the matched cap, c x the enrollment jitter share.
    """

    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    sampler: str = DEFAULT_SAMPLER
    steps: int | None = None
    g_a: float | None = None
    g_s: float | None = None
    g_s_max_t: int | None | str = "model"
    guidance_lowpass: float | str = "model"
    sweep: tuple[float, ...] = (4.0, 5.0, 6.0, 7.0)
    split: str = "test"
    domains: tuple[str, ...] = ("mocap", "quest")
    primary: str = "mocap"
    stride: int = STRIDE
    max_eval_seconds: float | None = None
    tts_voices: tuple[str, ...] = DEFAULT_TTS_VOICES
    tts_sentences: int = 3
    tts_text_seed: int = 0
    derangement_seed: int = 0
    device: str = "cpu"
    precision: str = "fp32"
    eta: float | None = None
    smooth: float | str = MATCH_SMOOTH
    jitter_factor: float = JITTER_MATCH_FACTOR

    def __post_init__(self):
        # None = the sampler's default (cospeech.config.DEFAULT_STEPS / DEFAULT_ETA), filled in here so
        # that metrics["config"] records what ran
        # (sampling_choice also rejects an unknown sampler, steps < 1 and a bad η)
        steps, eta = sampling_choice(self.sampler, self.steps, self.eta, "eta", "steps")
        object.__setattr__(self, "steps", steps)
        object.__setattr__(self, "eta", eta)
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise UserError(f"seeds must be distinct and at least one, got {list(self.seeds)}")
        if self.precision not in ("fp32", "bf16", "int8"):
            raise UserError(f"unknown precision {self.precision!r} (fp32, bf16, int8)")
        if not (self.g_s_max_t is None or self.g_s_max_t == "model"
                or (isinstance(self.g_s_max_t, int) and not isinstance(self.g_s_max_t, bool) and self.g_s_max_t >= 0)):
            raise UserError(f"g_s_max_t must be a timestep index, None or 'model', got {self.g_s_max_t!r}")
        object.__setattr__(self, "smooth", check_smoothing(self.smooth, "smooth"))
        object.__setattr__(self, "jitter_factor", check_jitter_factor(self.jitter_factor))
        if self.guidance_lowpass != "model":
            check_lowpass(self.guidance_lowpass, "guidance_lowpass")
        if self.primary not in self.domains:
            raise UserError(f"primary test set {self.primary!r} is not among the domains {list(self.domains)}")
        if self.stride < 1 or not self.sweep or not self.tts_voices or self.tts_sentences < 1:
            raise UserError("stride, sweep, tts_voices and tts_sentences must be non-empty / positive")
        if self.max_eval_seconds is not None and not self.max_eval_seconds * FPS >= WINDOW:
            raise UserError(f"max_eval_seconds must allow one window ({WINDOW / FPS:.2f} s)")


def sweep_around(g_s: float) -> tuple[float, ...]:
    """A g_s sweep bracketing an operating point: g_s − 1, g_s, g_s + 1 and 2·g_s (values > 0).

    The paper sweeps {4, 5, 6, 7} around its g_s = 6; a model whose g_s was chosen elsewhere needs the
    sweep where its own curve turns: both neighbours, and the over-guided side at twice the scale.
    ``sweep_around(3) == (2.0, 3.0, 4.0, 6.0)``.
    """
    g = float(g_s)
    if not (math.isfinite(g) and g > 0):
        raise UserError(f"the sweep needs an operating point g_s > 0, got {g_s}")
    return tuple(sorted({v for v in (g - 1.0, g, g + 1.0, 2.0 * g) if v > 0}))


def sweep_key(g: float) -> str:
    """The metrics key of a guidance value: 4.0 -> "4", 6.5 -> "6.5"."""
    return f"{float(g):g}"


@dataclass(kw_only=True)
class EvalModels:
    """The networks an evaluation uses (paths or loaded modules; None = absent).

    ``model``: the personalized model (ours).  ``prior``: the prior run
    (None: the frozen prior network inside ``model``, the same weights).
    ``fgd``: the FGD autoencoder (or an :class:`~.scorers.FGDScorer`);
    ``judge`` / ``robot_judge``: the SRA judges (or :class:`~.scorers.Judge`).
    ``encoders``: name -> encoder run (``tcn``, ``gru``, ``attention``).
    ``ablation``: name -> personalized run (``frozen_ce``, ``vae_scratch``,
    ``det_scratch``, ``ours``), ``lora`` -> a directory of per-user LoRA runs
    named by speaker (or a mapping speaker -> run).
    """

    model: Any = None
    prior: Any = None
    fgd: Any = None
    judge: Any = None
    robot_judge: Any = None
    encoders: Mapping[str, Any] = field(default_factory=dict)
    ablation: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def shipped(cls) -> "EvalModels":
        """The models shipped with the package (:mod:`cospeech.pretrained`), hash-checked."""
        from .. import pretrained

        have = pretrained.available()
        if "model" not in have:
            raise UserError("this cospeech ships no trained model; pass --models-dir or --model")
        get = lambda n: str(pretrained.path(n)) if n in have else None  # noqa: E731
        return cls(model=get("model"), prior=get("prior"), fgd=get("fgd"), judge=get("judge"),
                   robot_judge=get("judge_robot"))

    @classmethod
    def from_dir(cls, root: str | Path) -> "EvalModels":
        """The runs found in the conventional layout under ``root`` (see the module doc)."""
        root = Path(root)
        if not root.is_dir():
            raise UserError(f"no such models directory: {root}")

        def run(p: Path):
            found = (p / "model.safetensors").is_file() or (p.suffix == ".safetensors" and p.is_file())
            return p if found else None

        enc = {n: run(root / "encoders" / n) for n in ENCODERS}
        enc = {n: p for n, p in enc.items() if p is not None}
        if "attention" not in enc and run(root / "encoder"):
            enc["attention"] = root / "encoder"
        abl = {n: run(root / "ablation" / n) for n in ABLATIONS if n != "lora"}
        abl = {n: p for n, p in abl.items() if p is not None}
        if (root / "ablation" / "lora").is_dir():
            abl["lora"] = root / "ablation" / "lora"
        return cls(model=run(root / "model"), prior=run(root / "prior"), fgd=run(root / "fgd"),
                   judge=run(root / "judge"), robot_judge=run(root / "judge_robot"), encoders=enc, ablation=abl)


@dataclass(frozen=True)
class Span:
    """Frames [start, stop) of one clip (15 Hz)."""

    clip: str
    start: int
    stop: int

    @property
    def frames(self) -> int:
        return self.stop - self.start

    def to_json(self) -> list:
        return [self.clip, self.start, self.stop]


@dataclass
class Person:
    """One candidate of a test set with the three disjoint parts of their recordings.

    ``enroll``: (144, 126) unit dirvecs; ``proto_motion`` / ``eval_motion``:
    lists of (T_k, 126) unit dirvecs, one per span; ``eval_audio``: the
    matching 16 kHz speech, ``ceil(T_k · 16000 / 15)`` samples each (zero
    padded), so generation returns exactly T_k frames.
    """

    name: str
    enroll_span: Span
    proto_spans: list[Span]
    eval_spans: list[Span]
    enroll: np.ndarray
    proto_motion: list[np.ndarray]
    eval_motion: list[np.ndarray]
    eval_audio: list[np.ndarray]

    def proto_windows(self, stride: int = STRIDE) -> np.ndarray:
        """Real prototype windows (n, 34, 126)."""
        return windows_of(self.proto_motion, stride)

    def eval_windows(self, stride: int = STRIDE) -> np.ndarray:
        """Real evaluation windows (n, 34, 126)."""
        return windows_of(self.eval_motion, stride)


@dataclass
class TestSet:
    """The candidates of one domain; candidate index = position in ``people``."""

    name: str
    people: list[Person]

    @property
    def names(self) -> list[str]:
        return [p.name for p in self.people]

    @property
    def chance(self) -> float:
        return 1.0 / len(self.people)

    def describe(self, stride: int = STRIDE) -> dict:
        """JSON summary: per person, the spans of each part and the window counts."""
        return {p.name: {"enroll": p.enroll_span.to_json(), "prototype": [s.to_json() for s in p.proto_spans],
                         "evaluation": [s.to_json() for s in p.eval_spans],
                         "prototype_windows": len(p.proto_windows(stride)),
                         "evaluation_windows": len(p.eval_windows(stride))} for p in self.people}


def windows_of(sequences: list[np.ndarray], stride: int = STRIDE) -> np.ndarray:
    """Concatenated 34-frame windows (stride ``stride``) of each (T_k, D) sequence -> (n, 34, D)."""
    ws = [motion_windows(np.asarray(s), WINDOW, stride) for s in sequences if len(s) >= WINDOW]
    if not ws:
        d = sequences[0].shape[1] if sequences else 0
        return np.zeros((0, WINDOW, d), np.float32)
    return np.concatenate(ws).astype(np.float32)


def partition(entries: list[dict], *, max_eval_frames: int | None = None) -> tuple[Span, list[Span], list[Span]]:
    """(enrollment, prototype spans, evaluation spans) of one speaker's clips (see the module doc)."""
    who = entries[0]["speaker"] if entries else "?"
    first = entries[0]
    if first["n_frames"] < ENROLL_FRAMES:
        raise UserError(f"test speaker {who}: the first clip {first['id']} has {first['n_frames']} frames; "
                        f"enrollment needs {ENROLL_FRAMES} ({ENROLL_FRAMES / FPS:.1f} s)")
    enroll = Span(first["id"], 0, ENROLL_FRAMES)
    n = len(entries)
    if n >= 2:
        k = max(1, n // 3)
        ev = [Span(e["id"], 0, e["n_frames"]) for e in entries[n - k:]]
        proto = [Span(first["id"], ENROLL_FRAMES, first["n_frames"])]
        proto += [Span(e["id"], 0, e["n_frames"]) for e in entries[1:n - k]]
    else:
        mid = ENROLL_FRAMES + (first["n_frames"] - ENROLL_FRAMES) // 2
        proto, ev = [Span(first["id"], ENROLL_FRAMES, mid)], [Span(first["id"], mid, first["n_frames"])]
    proto = [s for s in proto if s.frames >= WINDOW]
    if max_eval_frames is not None:
        kept, left = [], int(max_eval_frames)
        for s in ev:
            if left >= WINDOW:
                kept.append(Span(s.clip, s.start, s.start + min(s.frames, left)))
                left -= kept[-1].frames
        ev = kept
    ev = [s for s in ev if s.frames >= WINDOW]
    if not proto or not ev:
        raise UserError(f"test speaker {who}: too little motion for disjoint enrollment ({ENROLL_FRAMES} frames), "
                        f"prototype and evaluation parts (>= {WINDOW} frames each); clips: "
                        + ", ".join(f"{e['id']} ({e['n_frames']})" for e in entries))
    return enroll, proto, ev


def _audio_for(clip, span: Span) -> np.ndarray:
    n = math.ceil(span.frames * SAMPLE_RATE / FPS)
    a0 = audio_start(span.start)
    out = np.zeros(n, dtype=np.float32)
    seg = np.asarray(clip.audio_slice(a0, a0 + n), dtype=np.float32)
    out[:len(seg)] = seg
    return out


def build_test_set(corpus, domain: str, *, split: str = "test", max_eval_seconds: float | None = None) -> TestSet:
    """The :class:`TestSet` of ``domain`` in ``split`` (speakers sorted by name); arrays read now."""
    cap = None if max_eval_seconds is None else int(math.floor(max_eval_seconds * FPS))
    people = []
    for name in corpus.speakers(split=split, domain=domain):
        entries = corpus.select(split=split, domain=domain, speaker=name)
        enroll, proto, ev = partition(entries, max_eval_frames=cap)
        people.append(person_from_spans(corpus, name, enroll, proto, ev))
    return TestSet(domain, people)


def person_from_spans(corpus, name: str, enroll: Span, proto: list[Span], ev: list[Span]) -> Person:
    """A :class:`Person` with the motion (and evaluation speech) of its spans read now."""
    def motion(s: Span) -> np.ndarray:
        return np.array(corpus.clip(s.clip).motion(s.start, s.stop), dtype=np.float32)

    return Person(name=name, enroll_span=enroll, proto_spans=proto, eval_spans=ev, enroll=motion(enroll),
                  proto_motion=[motion(s) for s in proto], eval_motion=[motion(s) for s in ev],
                  eval_audio=[_audio_for(corpus.clip(s.clip), s) for s in ev])
