"""Style files, style arithmetic, and the enroll -> generate API (paper §IV-B/C).

A person's style is the embedding s ∈ R^256 that the style encoder E_φ of one
personalized model maps 9.6 s of their motion to (:func:`enroll_style`, one
forward pass).  It is stored as ``NAME.style.npz`` (``numpy.load`` with
``allow_pickle=False`` reads it)::

    format             str    "cospeech-style"
    version            int    1
    embedding          float32 (256,)  s
    model_fingerprint  str    "sha256:<hex>" of the personalized checkpoint
                              that made s (:func:`cospeech.checkpoint.fingerprint`)
    provenance         str    JSON: {"kind": "enrollment" | "interpolation" | "mix",
                              "source": {"path", "kind", "fps_in", ...},
                              "frames": [start, end) at 15 Hz, "seconds": [..],
                              "speaker", "encoder": {"kind", "variational", "embed_dim"},
                              "model", "cospeech_version", "created", ...}

s only means something to the model that produced it (E_φ and the adapter
are trained together), so :func:`check_compatible` refuses a style file
whose fingerprint is not the model's; re-enroll with the new model instead.

Style arithmetic is linear in embedding space: :func:`interpolate` gives
``(1 − w)·s_a + w·s_b`` (w = 0 is exactly a, w = 1 exactly b; w outside
[0, 1] extrapolates, away from the styles the adapter was trained on) and
:func:`mix` the weighted mean ``Σ w_i s_i / Σ w_i`` (weights may be negative,
e.g. ``a + b − c`` as weights 1, 1, −1).  The mean of dissimilar styles has a
smaller norm than either; ``cospeech style info`` prints ‖s‖.

:func:`generate_personalized` samples gestures for speech ``audio: (N,) @
16 kHz`` -> ``(T, 126)`` unit dirvecs @ 15 Hz, ``T = floor(N·15/16000)``,
with the composite guidance ε̂ = ε0 + g_a(ε1 − ε0) + g_s(ε2 − ε1) (see
:mod:`cospeech.generation`).  With g_s = 0 the style term vanishes and the
style branch is not evaluated: the result is exactly the no-style path
(``style=None``: ε0 + g_a(ε1 − ε0) with the null style s∅).
"""

from __future__ import annotations

import datetime
import json
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from torch import nn

from . import FPS, __version__
from .errors import UserError

FORMAT = "cospeech-style"
VERSION = 1
#: Conventional file name ending of a style file.
SUFFIX = ".style.npz"
_KEYS = ("format", "version", "embedding", "model_fingerprint", "provenance")


class StyleError(UserError):
    """A style file is missing, corrupt, or does not belong to the model at hand."""


def _now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


@dataclass(frozen=True)
class Style:
    """A style embedding s with the identity of its model.

    ``embedding``: (D,) float32 (D = 256); ``model_fingerprint``: the
    personalized checkpoint's fingerprint; ``provenance``: JSON-serialisable
    dict (see the module doc); ``path``: the file it was read from, if any.
    """

    embedding: np.ndarray
    model_fingerprint: str
    provenance: dict = field(default_factory=dict)
    path: Path | None = None

    def __post_init__(self):
        e = np.asarray(self.embedding)
        if e.ndim != 1 or e.size == 0 or not np.issubdtype(e.dtype, np.floating):
            raise StyleError(f"style embedding must be a non-empty float vector, got {e.dtype} {e.shape}")
        if not np.all(np.isfinite(e)):
            raise StyleError("style embedding contains NaN or inf")
        if not (isinstance(self.model_fingerprint, str) and self.model_fingerprint.startswith("sha256:")):
            raise StyleError(f"model fingerprint must be 'sha256:<hex>', got {self.model_fingerprint!r}")
        object.__setattr__(self, "embedding", e.astype(np.float32))

    @property
    def norm(self) -> float:
        """‖s‖₂."""
        return float(np.linalg.norm(self.embedding.astype(np.float64)))

    @property
    def speaker(self) -> str | None:
        return self.provenance.get("speaker")

    @property
    def name(self) -> str:
        return self.path.name if self.path is not None else "<style in memory>"


# ----------------------------------------------------------------------------- files

def save_style(path: str | os.PathLike, style: Style) -> Path:
    """Write ``style`` to ``path`` (must end in ``.npz``; ``NAME.style.npz`` by convention), atomically."""
    from .io import atomic_write

    path = Path(path)
    if path.suffix != ".npz":
        raise StyleError(f"{path.name}: style files end in {SUFFIX}")
    try:
        prov = json.dumps(style.provenance, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise TypeError(f"style provenance must be JSON-serialisable ({e})") from None
    with atomic_write(path) as f:
        np.savez(f, format=np.array(FORMAT), version=np.array(VERSION, dtype=np.int64),
                 embedding=style.embedding, model_fingerprint=np.array(style.model_fingerprint),
                 provenance=np.array(prov))
    return path


def load_style(path: str | os.PathLike) -> Style:
    """Read a style file; :class:`StyleError` (a UserError) if it is missing, not one, or corrupt."""
    path = Path(path)
    if not path.is_file():
        raise StyleError(f"no such style file: {path}")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except Exception as e:  # zipfile / format / pickle errors
        raise StyleError(f"{path}: not a readable style file ({type(e).__name__}: {e})") from None
    if "format" not in data or data["format"].shape != () or str(data["format"]) != FORMAT:
        hint = " (it looks like a motion file)" if "dirvec" in data else ""
        raise StyleError(f"{path}: not a cospeech style file{hint}")
    missing = [k for k in _KEYS if k not in data]
    if missing:
        raise StyleError(f"{path}: corrupt style file (lacks {', '.join(missing)})")
    try:
        version = int(data["version"])
    except (TypeError, ValueError):
        raise StyleError(f"{path}: corrupt style file (bad version)") from None
    if version != VERSION:
        raise StyleError(f"{path}: style format version {version}; this cospeech reads {VERSION} (upgrade?)")
    try:
        prov = json.loads(str(data["provenance"]))
    except json.JSONDecodeError as e:
        raise StyleError(f"{path}: corrupt style file (provenance is not JSON: {e})") from None
    if not isinstance(prov, dict):
        raise StyleError(f"{path}: corrupt style file (provenance is not a JSON object)")
    try:
        return Style(data["embedding"], str(data["model_fingerprint"]), prov, path)
    except StyleError as e:
        raise StyleError(f"{path}: corrupt style file ({e})") from None


def check_compatible(style: Style, model: Any) -> None:
    """Refuse ``style`` unless it was enrolled with ``model``.

    ``model``: a :class:`~cospeech.checkpoint.CheckpointInfo`, a fingerprint
    string, or a :class:`~cospeech.personalize.PersonalizedModel` (hashed).
    The :class:`StyleError` names both fingerprints and how to re-enroll.
    """
    from .checkpoint import CheckpointInfo

    where = "the model"
    dim = None
    if isinstance(model, CheckpointInfo):
        fp, where, dim = model.fingerprint, str(model.path), model.config.style.embed_dim
    elif isinstance(model, str):
        fp = model
    else:
        fp, dim = model_fingerprint(model), model.encoder.embed_dim
    if style.model_fingerprint != fp:
        src = (style.provenance.get("source") or {}).get("path")
        redo = f": re-enroll, e.g. cospeech enroll {src} --model {where} --out NEW{SUFFIX}" if src else ""
        raise StyleError(f"{style.name} belongs to another model: it was enrolled with {style.model_fingerprint} "
                         f"but {where} is {fp}{redo}")
    if dim is not None and style.embedding.shape != (dim,):
        raise StyleError(f"{style.name}: embedding has {style.embedding.size} dims, the model's has {dim}")


def model_fingerprint(model: nn.Module) -> str:
    """The checkpoint fingerprint of an in-memory model (equals its saved checkpoint's)."""
    from .checkpoint import fingerprint
    return fingerprint(model.state_dict())


# ----------------------------------------------------------------------------- arithmetic

def _ref(s: Style) -> dict:
    return {"path": str(s.path) if s.path else None, "provenance": s.provenance}


def _same_model(styles: Sequence[Style]) -> str:
    fp = styles[0].model_fingerprint
    for s in styles[1:]:
        if s.model_fingerprint != fp:
            raise StyleError(f"cannot combine styles of different models: {styles[0].name} is {fp}, "
                             f"{s.name} is {s.model_fingerprint}")
    return fp


def _derived(kind: str, embedding: np.ndarray, fp: str, first: Style, **extra) -> Style:
    prov = {"kind": kind, **extra, "speaker": None, "encoder": first.provenance.get("encoder"),
            "model": first.provenance.get("model"), "cospeech_version": __version__, "created": _now()}
    return Style(embedding.astype(np.float32), fp, prov)


def interpolate(a: Style, b: Style, w: float) -> Style:
    """``(1 − w)·s_a + w·s_b`` (computed in float64); both styles from the same model.

    w = 0 returns exactly a's embedding, w = 1 exactly b's; w outside [0, 1]
    extrapolates.
    """
    if not (isinstance(w, (int, float, np.floating)) and math.isfinite(w)):
        raise StyleError(f"interpolation weight must be a finite number, got {w!r}")
    fp = _same_model([a, b])
    e = (1.0 - w) * a.embedding.astype(np.float64) + w * b.embedding.astype(np.float64)
    return _derived("interpolation", e, fp, a, w=float(w), formula="(1 - w) * a + w * b", a=_ref(a), b=_ref(b))


def mix(styles: Sequence[Style], weights: Sequence[float] | None = None) -> Style:
    """Weighted mean ``Σ w_i s_i / Σ w_i`` of styles from one model (equal weights by default)."""
    styles = list(styles)
    if not styles:
        raise StyleError("mix needs at least one style")
    w = np.ones(len(styles)) if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
    if len(w) != len(styles):
        raise StyleError(f"{len(w)} weights for {len(styles)} styles")
    if not np.all(np.isfinite(w)) or abs(w.sum()) < 1e-12:
        raise StyleError(f"mix weights must be finite with a non-zero sum, got {w.tolist()}")
    fp = _same_model(styles)
    e = sum(wi * s.embedding.astype(np.float64) for wi, s in zip(w, styles)) / w.sum()
    return _derived("mix", e, fp, styles[0], weights=w.tolist(),
                    formula="sum(w_i * s_i) / sum(w_i)", sources=[_ref(s) for s in styles])


# ----------------------------------------------------------------------------- models

def load_model(run: str | os.PathLike, *, device: str = "cpu", kinds: Sequence[str] = ("personalized", "prior")):
    """``(model, info)`` of a checkpoint or run directory, refusing kinds other than ``kinds``."""
    from .checkpoint import load

    model, info = load(run, device=device)
    if info.kind not in kinds:
        need = ("a personalized model (style encoder + adapter: cospeech train refine)"
                if tuple(kinds) == ("personalized",) else f"a {' or '.join(kinds)} model")
        raise UserError(f"{run} is a {info.kind!r} checkpoint; this needs {need}")
    return model, info


def _resolve(model, info, device: str, kinds: Sequence[str]):
    """(module, info or None) from a run path, or an in-memory model and its optional info."""
    if isinstance(model, (str, os.PathLike)):
        return load_model(model, device=device, kinds=kinds)
    return model, info


def _encoder_info(model) -> dict:
    from .models.style_encoder import AttentionStyleEncoder, GRUStyleEncoder, TCNStyleEncoder

    enc = model.encoder
    kind = {AttentionStyleEncoder: "attention", GRUStyleEncoder: "gru", TCNStyleEncoder: "tcn"}.get(
        type(enc), type(enc).__name__)
    return {"kind": kind, "variational": bool(enc.variational), "embed_dim": int(enc.embed_dim)}


def enroll_style(model: Any, recording: Any, *, start_s: float | None = None,
                 speaker: str | None = None, info=None, device: str = "cpu") -> Style:
    """Enroll a person: 144 frames (9.6 s @ 15 Hz) of ``recording`` -> :class:`Style`.

    ``model``: a personalized run/checkpoint path or a loaded
    :class:`~cospeech.personalize.PersonalizedModel`.  ``recording``: a
    :class:`~cospeech.recording.Recording`, a (T, 126) unit-dirvec array at
    15 Hz, or anything :func:`~cospeech.recording.load_recording` takes.
    ``start_s``: where the span starts (s; default: the first valid span).
    One forward pass of E_φ over the 12 windows, no optimisation;
    ``provenance["enroll_seconds"]`` is its wall time.  ``speaker``
    overrides the recording's own speaker id.
    ``info``: the :class:`~cospeech.checkpoint.CheckpointInfo` of an
    in-memory model (its fingerprint and normaliser; without it the weights
    are hashed and the package mean is used).
    """
    from .personalize import PersonalizedModel, enroll
    from .recording import Recording, enrollment_start, load_recording
    from .skeleton import MEAN_DIR_VEC
    from .timebase import ENROLL_FRAMES

    net, info = _resolve(model, info, device, ("personalized",))
    if not isinstance(net, PersonalizedModel):
        raise UserError(f"enrollment needs a PersonalizedModel, got {type(net).__name__}")
    if isinstance(recording, np.ndarray):
        from .io import validate_dirvec
        rec = Recording(validate_dirvec(recording), "array", "<array>")
    else:
        rec = recording if isinstance(recording, Recording) else load_recording(recording)
    start = enrollment_start(rec, start_s)
    mean = info.mean_dir_vec if info is not None else MEAN_DIR_VEC
    t0 = time.perf_counter()
    s = enroll(net, rec.dirvec, start=start, mean_dir_vec=mean)
    dt = time.perf_counter() - t0
    fp = info.fingerprint if info is not None else model_fingerprint(net)
    end = start + ENROLL_FRAMES
    prov = {"kind": "enrollment",
            "source": {"path": rec.source, "kind": rec.kind, "fps_in": rec.fps_in, **rec.meta},
            "frames": [start, end], "seconds": [round(start / FPS, 4), round(end / FPS, 4)],
            "speaker": speaker if speaker is not None else rec.speaker, "encoder": _encoder_info(net),
            "model": str(info.path) if info is not None else None, "cospeech_version": __version__,
            "created": _now(), "enroll_seconds": round(dt, 6)}
    return Style(s, fp, prov)


def generate_personalized(model: Any, audio: Any, style: Any = None, *, g_a: float | None = None,
                          g_s: float | None = None, sampler: str = "ddpm", steps: int | None = None,
                          seed: int = 0, prefix: Any = None, device: str = "cpu", progress: bool = False,
                          callback=None, return_info: bool = False, schedule=None, info=None,
                          precision: str = "fp32", compile: bool = False, sampler_options=None):
    """Gestures in a person's style: ``audio: (N,) @ 16 kHz`` -> ``(T, 126)`` unit dirvecs @ 15 Hz.

    ``model``: a run/checkpoint path (kind ``personalized``; or ``prior`` /
    ``lora``, a Denoiser without style, for the frozen prior / the per-user
    LoRA baseline with ``style=None``), or a loaded
    :class:`~cospeech.personalize.PersonalizedModel` / prior
    :class:`~cospeech.models.Denoiser`.  ``style``: a :class:`Style` or a
    style-file path (checked against the model's fingerprint), a raw (256,)
    embedding s (not checked), or None (no style: ε0 + g_a(ε1 − ε0) with
    the null style).  ``g_a``, ``g_s``: guidance scales (default: the
    model's config, the paper's 1.15 and 6); g_s = 0 drops the style
    branch, giving exactly the ``style=None`` output.  ``sampler``,
    ``steps``, ``seed``, ``prefix``, ``progress`` (tqdm bar per window),
    ``callback``, ``return_info``, ``precision``, ``compile``: as :func:`cospeech.generation.generate`;
    ``schedule``: default the training schedule of the model's config when
    that is known (a path, or ``info``), else the paper's 500-step linear one.  ``info``: the checkpoint info of an
    in-memory model (as :func:`enroll_style`).  T = floor(N·15/16000), any length.
    """
    from .config import DiffusionConfig
    from .diffusion import linear_schedule
    from .generation import generate
    from .models import Denoiser
    from .personalize import PersonalizedModel
    from .skeleton import MEAN_DIR_VEC

    net, info = _resolve(model, info, device, ("personalized", "prior", "lora"))
    if info is not None and not np.allclose(info.mean_dir_vec, MEAN_DIR_VEC, atol=1e-6):
        raise UserError(f"{info.path} was trained with its own normaliser mean_dir_vec; generation "
                        "(cospeech.generation) normalises with the package MEAN_DIR_VEC")
    diff = info.config.diffusion if info is not None else DiffusionConfig()
    g_a = diff.g_a if g_a is None else float(g_a)
    g_s = diff.g_s if g_s is None else float(g_s)
    if schedule is None and info is not None:
        schedule = linear_schedule(diff.steps, diff.beta_start, diff.beta_end)
    if isinstance(style, (str, os.PathLike)):
        style = load_style(style)
    if isinstance(net, PersonalizedModel):
        if isinstance(style, Style):
            check_compatible(style, info if info is not None else net)
        denoiser = net.denoiser
    elif isinstance(net, Denoiser):
        if style is not None:
            where = info.path if info is not None else "this model"
            raise UserError(f"{where} is a Denoiser without a style encoder/adapter (the prior alone): "
                            "a style needs a personalized model")
        denoiser = net
    else:
        raise UserError(f"model must be a PersonalizedModel or a prior Denoiser, got {type(net).__name__}")
    s = style.embedding if isinstance(style, Style) else style
    if g_s == 0.0:
        s = None  # ε̂ = ε0 + g_a(ε1 − ε0) + 0·(ε2 − ε1): the style branch contributes nothing
    return generate(denoiser, audio, style=s, sampler=sampler, steps=steps, g_a=g_a, g_s=g_s, seed=seed,
                    prefix=prefix, device=device, progress=progress, callback=callback,
                    return_info=return_info, schedule=schedule, precision=precision,
                    compile=compile, sampler_options=sampler_options)
