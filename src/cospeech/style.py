"""Style files and style arithmetic (paper §IV-B/C).

A person's style is the embedding s ∈ R^256 that the style encoder E_φ of one
personalized model maps 9.6 s of their motion to
(:func:`cospeech.enrollment.enroll_style`, one forward pass).  It is stored as ``NAME.style.npz`` (``numpy.load`` with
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
    jitter             float64 ()  optional: the jitter share of the enrolled motion
                              (:func:`cospeech.eval.metrics.jitter_share` of its 144 frames), which
                              the matched smoothing caps each generated window by
                              (:mod:`cospeech.generation.smoothing`); a file without it is
                              smoothed with the fixed σ

s only means something to the model that produced it (E_φ and the adapter
are trained together), so :func:`check_compatible` refuses a style file
whose fingerprint is not the model's; re-enroll with the new model instead.

Style arithmetic is linear in embedding space: :func:`interpolate` gives
``(1 − w)·s_a + w·s_b`` (w = 0 is exactly a, w = 1 exactly b; w outside
[0, 1] extrapolates, away from the styles the adapter was trained on) and
:func:`mix` the weighted mean ``Σ w_i s_i / Σ w_i`` (weights may be negative,
e.g. ``a + b − c`` as weights 1, 1, −1).  The mean of dissimilar styles has a
smaller norm than either; ``cospeech style info`` prints ‖s‖.  The enrolled
jitter shares combine by the same weights in log space (a geometric mean),
clipped to [1e-6, 1]; None when any source lacks one.

Generation with a style: :func:`cospeech.generation.load_generator`.
"""

from __future__ import annotations

import datetime
import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from torch import nn

from . import __version__
from .checkpoint import CheckpointInfo, fingerprint
from .config import check_share
from .errors import UserError
from .io import atomic_write

FORMAT = "cospeech-style"
VERSION = 1
#: Conventional file name ending of a style file.
SUFFIX = ".style.npz"
_KEYS = ("format", "version", "embedding", "model_fingerprint", "provenance")


class StyleError(UserError):
    """A style file is missing, corrupt, or does not belong to the model at hand."""


def utc_timestamp() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


@dataclass(frozen=True)
class Style:
    """A style embedding s with the identity of its model.

    ``embedding``: (D,) float32 (D = 256); ``model_fingerprint``: the
    personalized checkpoint's fingerprint; ``provenance``: JSON-serialisable
    dict (see the module doc); ``path``: the file it was read from, if any;
    ``jitter``: the jitter share (0..1) of the enrolled motion, or None.
    """

    embedding: np.ndarray
    model_fingerprint: str
    provenance: dict = field(default_factory=dict)
    path: Path | None = None
    jitter: float | None = None

    def __post_init__(self):
        e = np.asarray(self.embedding)
        if e.ndim != 1 or e.size == 0 or not np.issubdtype(e.dtype, np.floating):
            raise StyleError(f"style embedding must be a non-empty float vector, got {e.dtype} {e.shape}")
        if not np.all(np.isfinite(e)):
            raise StyleError("style embedding contains NaN or inf")
        if not (isinstance(self.model_fingerprint, str) and self.model_fingerprint.startswith("sha256:")):
            raise StyleError(f"model fingerprint must be 'sha256:<hex>', got {self.model_fingerprint!r}")
        object.__setattr__(self, "embedding", e.astype(np.float32))
        if self.jitter is not None:
            try:
                object.__setattr__(self, "jitter", check_share(self.jitter, "style jitter"))
            except UserError as e:
                raise StyleError(str(e)) from None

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
                 provenance=np.array(prov),
                 **({} if style.jitter is None else {"jitter": np.array(style.jitter, dtype=np.float64)}))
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
        jitter = None
        if "jitter" in data:
            if data["jitter"].shape != () or not np.issubdtype(data["jitter"].dtype, np.floating):
                raise StyleError(f"jitter must be a float scalar, got {data['jitter'].dtype} {data['jitter'].shape}")
            jitter = float(data["jitter"])
        return Style(data["embedding"], str(data["model_fingerprint"]), prov, path, jitter)
    except StyleError as e:
        raise StyleError(f"{path}: corrupt style file ({e})") from None


def check_compatible(style: Style, model: Any) -> None:
    """Refuse ``style`` unless it was enrolled with ``model``.

    ``model``: a :class:`~cospeech.checkpoint.CheckpointInfo`, a fingerprint
    string, or a :class:`~cospeech.models.PersonalizedModel` (hashed).  A
    ``distilled`` checkpoint also takes the styles of its teacher
    (``extra["teacher_fingerprint"]``: the same style encoder E_φ).
    The :class:`StyleError` names both fingerprints and how to re-enroll.
    """
    where = "the model"
    dim = None
    if isinstance(model, CheckpointInfo):
        fp, where, dim = model.fingerprint, str(model.path), model.config.style.embed_dim
        if model.kind == "distilled" and style.model_fingerprint == model.extra.get("teacher_fingerprint"):
            fp = style.model_fingerprint  # a distilled run keeps its teacher's E_φ: the teacher's styles hold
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


def _combined_jitter(styles: Sequence[Style], w: np.ndarray) -> float | None:
    """The sources' jitter shares by weights ``w`` (summing to 1) in log space, clipped to [1e-6, 1]."""
    if any(s.jitter is None for s in styles):
        return None
    if np.count_nonzero(w) == 1:  # a source itself (w = 0 or 1 of an interpolation): its jitter exactly
        return styles[int(np.flatnonzero(w)[0])].jitter
    logs = np.log(np.clip([s.jitter for s in styles], 1e-6, 1.0))
    return float(np.clip(np.exp(float(np.dot(w, logs))), 1e-6, 1.0))


def _derived(kind: str, embedding: np.ndarray, fp: str, first: Style, jitter: float | None, **extra) -> Style:
    prov = {"kind": kind, **extra, "speaker": None, "encoder": first.provenance.get("encoder"),
            "model": first.provenance.get("model"), "cospeech_version": __version__, "created": utc_timestamp()}
    return Style(embedding.astype(np.float32), fp, prov, jitter=jitter)


def interpolate(a: Style, b: Style, w: float) -> Style:
    """``(1 − w)·s_a + w·s_b`` (computed in float64); both styles from the same model.

    w = 0 returns exactly a's embedding, w = 1 exactly b's; w outside [0, 1]
    extrapolates.
    """
    if not (isinstance(w, (int, float, np.floating)) and math.isfinite(w)):
        raise StyleError(f"interpolation weight must be a finite number, got {w!r}")
    fp = _same_model([a, b])
    e = (1.0 - w) * a.embedding.astype(np.float64) + w * b.embedding.astype(np.float64)
    return _derived("interpolation", e, fp, a, _combined_jitter([a, b], np.array([1.0 - w, w])), w=float(w), formula="(1 - w) * a + w * b", a=_ref(a), b=_ref(b))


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
    return _derived("mix", e, fp, styles[0], _combined_jitter(styles, w / w.sum()), weights=w.tolist(),
                    formula="sum(w_i * s_i) / sum(w_i)", sources=[_ref(s) for s in styles])
