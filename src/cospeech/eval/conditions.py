"""Evaluation machinery: load the models, enroll styles, generate a condition, score it.

A *condition* (paper Table I) is a way of producing motion for each
candidate i of a test set from their evaluation speech a_i:

* frozen prior:   x = G_prior(a_i), ε = ε0 + g_a(ε1 − ε0), no style at all
  (the prior network itself: the ``prior`` run, or the frozen prior inside
  the personalized model when no run is given; the two hold the same weights
  and :func:`load_models` checks their fingerprints);
* ours:           x = G(a_i; s_i), ε̂ = ε0 + g_a(ε1 − ε0) + g_s(ε2 − ε1);
* wrong style:    x = G(a_i; s_π(i)), π a fixed derangement;
* per-user LoRA:  x = G_LoRA,i(a_i), audio guidance only.

s_i = E_φ(enrollment_i) (one forward pass of the model's own encoder).
Generated sequences are cut into 34-frame windows and scored by a
:class:`Space` (a judge plus the test set's prototypes) and by FGD.
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from torch import nn

from ..checkpoint import load
from ..config import ddim_eta_options
from ..enrollment import enroll, enrollment_jitter
from ..errors import UserError
from ..generation import load_generator, n_frames_for, n_windows_for
from .protocol import EvalConfig, EvalModels, TestSet, windows_of
from .scorers import FGDScorer, Judge
from .sra import assign, prototypes, rate

#: What each section needs (attribute names of :class:`Loaded`).
NEEDS = {"main": ("model", "judge", "fgd"), "tts": ("model", "judge"), "sweep": ("model", "judge", "fgd"),
         "robot": ("model", "robot_judge"), "encoders": ("encoders",), "ablation": ("ablation", "judge", "fgd")}
_FLAGS = {"model": "--model", "judge": "--judge", "fgd": "--fgd", "robot_judge": "--robot-judge",
          "encoders": "--encoders", "ablation": "--ablation"}


@dataclass
class Net:
    """A generator network: a PersonalizedModel or a (prior / LoRA) Denoiser, with its checkpoint info."""

    module: nn.Module
    info: Any = None
    source: str = "<in memory>"

    def describe(self) -> dict:
        return {"path": self.source, "kind": self.info.kind if self.info is not None else type(self.module).__name__,
                "fingerprint": self.info.fingerprint if self.info is not None else None}


def load_net(obj: Any, kinds: tuple[str, ...], what: str, device: str = "cpu") -> Net:
    """A :class:`Net` from a run / checkpoint path (kind checked) or a module."""
    if isinstance(obj, Net):
        return obj
    if isinstance(obj, nn.Module):
        return Net(obj.to(device).eval())
    if isinstance(obj, (str, os.PathLike)):
        try:
            module, info = load(obj, device=device, kinds=kinds)
        except UserError as e:
            raise UserError(f"{what}: {e}") from None
        return Net(module, info, str(obj))
    raise UserError(f"{what} must be a run directory, a checkpoint or a module, got {type(obj).__name__}")


def _lora_runs(obj: Any, speakers: list[str], device: str) -> dict[str, Net]:
    if isinstance(obj, Mapping):
        runs = dict(obj)
    else:
        root = Path(obj)
        if not root.is_dir():
            raise UserError(f"ablation lora: {root} is not a directory of per-user LoRA runs")
        runs = {sp: root / sp for sp in speakers if (root / sp).exists()}
    missing = [sp for sp in speakers if sp not in runs]
    if missing:
        raise UserError(f"ablation lora: no LoRA run for {', '.join(missing)} (expected one run per test "
                        f"speaker, named by speaker, e.g. cospeech train lora --speaker {missing[0]})")
    return {sp: load_net(runs[sp], ("lora",), f"ablation lora ({sp})", device) for sp in speakers}


@dataclass
class Loaded:
    """The loaded networks (None / empty when absent)."""

    model: Net | None = None
    prior: Net | None = None
    prior_source: str = ""
    prior_matches_model: bool | None = None
    fgd: FGDScorer | None = None
    judge: Judge | None = None
    robot_judge: Judge | None = None
    encoders: dict[str, Judge] = field(default_factory=dict)
    ablation: dict[str, Any] = field(default_factory=dict)  # name -> Net, or speaker -> Net for lora

    def describe(self) -> dict:
        """Paths, kinds and fingerprints of every network, for ``metrics["config"]["models"]``."""
        def scorer(s):
            if s is None:
                return None
            return {"path": str(s.info.path) if s.info is not None else "<in memory>",
                    "fingerprint": s.info.fingerprint if s.info is not None else None}
        out = {"model": self.model.describe() if self.model else None,
               "prior": {**self.prior.describe(), "source": self.prior_source,
                         "matches_model": self.prior_matches_model} if self.prior else None,
               "fgd": scorer(self.fgd), "judge": scorer(self.judge), "robot_judge": scorer(self.robot_judge),
               "encoders": {k: scorer(v) for k, v in self.encoders.items()}, "ablation": {}}
        for k, v in self.ablation.items():
            out["ablation"][k] = {sp: n.describe() for sp, n in v.items()} if isinstance(v, dict) else v.describe()
        return out


def load_models(models: EvalModels, sections: tuple[str, ...], lora_speakers: list[str],
                cfg: EvalConfig) -> Loaded:
    """Load what ``sections`` need; a :class:`UserError` names every missing input and its flag."""
    missing = sorted({n for s in sections for n in NEEDS[s] if not getattr(models, n)})
    if missing:
        raise UserError("missing " + ", ".join(f"{_FLAGS[n]} (needed by "
                                               f"{', '.join(s for s in sections if n in NEEDS[s])})"
                                               for n in missing))
    need = {n for s in sections for n in NEEDS[s]}
    dev = cfg.device
    out = Loaded()
    if "model" in need or ("ablation" in sections and "ours" not in models.ablation and models.model):
        out.model = load_net(models.model, ("personalized", "distilled"), "--model", dev)
        if models.prior is not None:
            from ..checkpoint import fingerprint
            out.prior = load_net(models.prior, ("prior",), "--prior", dev)
            out.prior_source = "the prior run"
            out.prior_matches_model = fingerprint(out.prior.module.state_dict()) == fingerprint(
                out.model.module.prior.state_dict())
        elif out.model.info is not None and out.model.info.kind == "distilled":
            # the student's own prior copy is trained: the prior condition is the student with the null
            # style s∅, which was distilled from the frozen prior's audio-only guidance ε0 + g_a(ε1 − ε0)
            out.prior = Net(out.model.module, out.model.info, out.model.source + " (null style)")
            out.prior_source = "the distilled student with the null style (the prior's audio-only guidance)"
        else:
            out.prior = Net(out.model.module.prior, out.model.info, out.model.source + " (its frozen prior)")
            out.prior_source = "the frozen prior network inside the personalized model"
    if "fgd" in need:
        out.fgd = models.fgd if isinstance(models.fgd, FGDScorer) else FGDScorer(models.fgd)
    for key, space in (("judge", "human"), ("robot_judge", "robot")):
        if key in need:
            obj = getattr(models, key)
            j = obj if isinstance(obj, Judge) else Judge(obj, space=space)
            if j.space != space:
                raise UserError(f"{_FLAGS[key]} is a {j.space}-space judge; this needs a {space}-space one")
            setattr(out, key, j)
    if "encoders" in sections:
        out.encoders = {k: v if isinstance(v, Judge) else Judge(v, space="human") for k, v in models.encoders.items()}
    if "ablation" in sections:
        for k, v in models.ablation.items():
            out.ablation[k] = (_lora_runs(v, lora_speakers, dev) if k == "lora"
                               else load_net(v, ("personalized",), f"ablation {k}", dev))
    return out


def enroll_styles(net: Net, test_set: TestSet) -> np.ndarray:
    """s_i for every candidate: ``(|C|, 256)`` float32, one E_φ pass over each enrollment (144 frames)."""
    mean = net.info.mean_dir_vec if net.info is not None else None
    return np.stack([enroll(net.module, p.enroll, mean_dir_vec=mean) for p in test_set.people])


def enroll_jitters(test_set: TestSet) -> np.ndarray:
    """The enrollment motion's jitter share of every candidate, ``(|C|,)`` (what the matched smoothing of
    a style's generation caps each window by; model-free: the same for every model)."""
    return np.array([enrollment_jitter(p.enroll) for p in test_set.people])


def generate_for(net: Net, audios: list[np.ndarray], *, style: np.ndarray | None, g_a: float, g_s: float,
                 cfg: EvalConfig, seed: int, tick=None, jitter: float | None = None) -> tuple[list[np.ndarray], float, int]:
    """Motion for each 16 kHz speech segment -> (sequences (T_k, 126), seconds, windows generated).

    ``style=None`` or ``g_s = 0``: audio guidance only (the style branch is
    not evaluated).  Noise seed ``seed`` for every segment (common random
    numbers across conditions).  ``tick()`` after each segment.  The style-guidance interval is
    ``cfg.g_s_max_t`` and the low-pass guidance ``cfg.guidance_lowpass`` (default ``"model"``: the
    model's; :func:`cospeech.generation.load_generator`).  ``jitter``: the enrollment jitter share of the
    person generated for (the style's owner, :func:`enroll_jitters`), for ``cfg.smooth = "match"``; None
    (the prior: no person): the fixed :data:`~cospeech.config.DEFAULT_SMOOTH`.
    """
    gen = load_generator(net.module, style, info=net.info, device=cfg.device, g_a=g_a,
                         reference_jitter=jitter, jitter_factor=cfg.jitter_factor,
                         g_s=g_s if style is not None else 0.0, g_s_max_t=cfg.g_s_max_t,
                         guidance_lowpass=cfg.guidance_lowpass, smooth=cfg.smooth, sampler=cfg.sampler,
                         steps=cfg.steps, seed=seed,
                         precision=cfg.precision, sampler_options=ddim_eta_options(cfg.eta, cfg.sampler, "eta"))
    seqs, secs, wins = [], 0.0, 0
    for a in audios:
        t0 = time.perf_counter()
        seqs.append(gen.generate(a))
        secs += time.perf_counter() - t0
        wins += n_windows_for(n_frames_for(len(a)))
        if tick is not None:
            tick()
    return seqs, secs, wins


def to_robot(seq: np.ndarray) -> np.ndarray:
    """NAO arm angles (T, 8) rad of a (T, 126) dirvec sequence: the deployment retargeting
    (closed form, SG(2, 5), joint limits, velocity cap), the same for real and generated motion."""
    from ..robot import retarget
    return retarget(seq, check=False).angles.astype(np.float32)


class Space:
    """A judge with the prototypes of one test set, in human or robot space.

    ``protos``: (|C|, D) unit prototypes p_c from each candidate's real
    prototype windows; ``real``: per candidate, the judge embeddings of its
    real evaluation windows (the ceiling's input).
    """

    def __init__(self, judge: Judge, test_set: TestSet, *, stride: int) -> None:
        self.judge, self.test_set, self.stride = judge, test_set, stride
        self.robot = judge.space == "robot"
        self.protos = prototypes([judge.embed(self._windows(p.proto_motion)) for p in test_set.people])
        self.real = [judge.embed(self._windows(p.eval_motion)) for p in test_set.people]

    def _windows(self, seqs: list[np.ndarray]) -> np.ndarray:
        return windows_of([to_robot(s) for s in seqs] if self.robot else seqs, self.stride)

    def embed_sequences(self, seqs_per_person: list[list[np.ndarray]]) -> list[np.ndarray]:
        """Judge embeddings of the windows of each candidate's (T, 126) sequences."""
        out = []
        for s in seqs_per_person:
            w = self._windows(s)
            out.append(self.judge.embed(w) if len(w) else np.zeros((0, self.protos.shape[1])))
        return out

    def score(self, emb_per_person: list[np.ndarray], owner: np.ndarray | None = None) -> dict:
        """Pooled ``{"sra"}`` with target i for candidate i's windows (+ ``"owner"`` for owner[i])."""
        a = [assign(e, self.protos) for e in emb_per_person]
        flat = np.concatenate(a)
        tgt = np.concatenate([np.full(len(x), i) for i, x in enumerate(a)])
        out = {"sra": rate(flat, tgt)}
        if owner is not None:
            out["owner"] = rate(flat, np.concatenate([np.full(len(x), owner[i]) for i, x in enumerate(a)]))
        return out

    def ceiling(self) -> float:
        """SRA of the real evaluation windows (the empirical ceiling)."""
        return self.score(self.real)["sra"]


def fgd_of(scorer: FGDScorer, real_latents: np.ndarray, windows: list[np.ndarray]) -> float:
    """FGD of the pooled generated windows against the pooled real evaluation latents."""
    from .metrics import frechet_distance_of
    return frechet_distance_of(real_latents, scorer.latents(np.concatenate(windows)))
