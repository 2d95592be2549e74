"""Self-describing model checkpoints.

A checkpoint is **one file**, ``NAME.safetensors``: the model's state dict
as safetensors tensors, and in the safetensors header metadata one key,
``"cospeech"``, whose value is a JSON object::

    {"format": "cospeech-checkpoint", "version": 1,
     "kind": "prior",                    # which builder rebuilds the model
     "cospeech_version": "0.1.0",        # package that wrote it
     "config": {...Config.to_dict()...},  # the full config, every section
     "normalizer": {"mean_dir_vec": [126 floats]},   # model space = dirvec - mean
     "state": {"epoch": 3, "step": 1200, ...},       # training state when saved
     "extra": {...},                     # builder arguments / free metadata
     "fingerprint": "sha256:<hex>",      # of the weights, see :func:`fingerprint`
     "created": "2026-01-01T12:00:00+00:00"}

The file is readable by any safetensors tool (``safe_open(f).metadata()``
gives the JSON).  :func:`load` rebuilds the model from the JSON alone: the
registry :data:`BUILDERS` maps ``kind`` to ``builder(cfg, extra) -> nn.Module``
and the weights load with ``strict=True`` (no flags, no key surgery).  Add a
new kind with :func:`register_kind` *in this module* (import the model class
lazily inside the builder) so that ``load`` finds it with no other import.
Writes are atomic (temp file + rename).  The normaliser is stored because a
model is tied to the mean it was trained with: consumers should use
``info.mean_dir_vec`` rather than the package constant.

``load`` also accepts a run directory (``cospeech train`` output) and then
reads its ``model.safetensors``, and the name of a model shipped with the
package (:mod:`cospeech.pretrained`: ``"model"``, ``"prior"``, ...).

A personalized run may ship its distilled student (issue #20): ``RUN/student/``
(``cospeech train distill --model RUN --out RUN/student``), and for the shipped
``model`` the shipped ``student``.  :func:`student_of` finds it; generation
then makes the ``distilled`` sampler the run's default.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from . import __version__
from .config import Config, config_from_dict
from .errors import UserError
from .io import atomic_path
from .skeleton import MEAN_DIR_VEC

FORMAT = "cospeech-checkpoint"
VERSION = 1
SUFFIX = ".safetensors"
#: File name of the model checkpoint inside a run directory.
RUN_MODEL = "model" + SUFFIX
#: The folder of a run directory that holds the run's distilled student (:func:`student_of`).
STUDENT_DIR = "student"
_META_KEY = "cospeech"

#: ``builder(cfg, extra) -> nn.Module`` rebuilding a freshly initialised model of a kind.
Builder = Callable[[Config, dict], nn.Module]
BUILDERS: dict[str, Builder] = {}


class CheckpointError(UserError):
    """A checkpoint file is missing, not a checkpoint, or does not match its model."""


def register_kind(kind: str, builder: Builder) -> None:
    """Register (or replace) the builder of checkpoint ``kind``."""
    if not kind or not kind.replace("-", "").replace("_", "").isalnum():
        raise ValueError(f"bad checkpoint kind {kind!r}")
    BUILDERS[kind] = builder


def _build_prior(cfg: Config, extra: dict) -> nn.Module:
    from .models.denoiser import build_denoiser
    return build_denoiser(cfg)


def _build_personalized(cfg: Config, extra: dict) -> nn.Module:
    from .models.personalized import build_personalized
    return build_personalized(cfg)


def _need(extra: dict, kind: str, *keys: str) -> None:
    missing = [k for k in keys if k not in extra]
    if missing:
        raise CheckpointError(f"a {kind!r} checkpoint needs {', '.join(missing)} in its extra metadata")


def _build_encoder(cfg: Config, extra: dict) -> nn.Module:
    """E_φ (``cfg.style``: kind, sizes, VAE head) + cosine speaker head over ``extra["n_speakers"]``."""
    from .models.style_encoder import SpeakerClassifier, build_style_encoder
    _need(extra, "encoder", "n_speakers")
    return SpeakerClassifier(build_style_encoder(cfg.style), int(extra["n_speakers"]), scale=extra.get("scale"))


def _build_lora(cfg: Config, extra: dict) -> nn.Module:
    """The prior ε_θ of ``cfg`` with LoRA factors of ``extra["rank"]`` (``alpha``, ``targets``) on its blocks."""
    from .models.denoiser import build_denoiser
    from .models.lora import DEFAULT_TARGETS, apply_lora
    _need(extra, "lora", "rank")
    return apply_lora(build_denoiser(cfg), int(extra["rank"]), alpha=extra.get("alpha"),
                      dropout=float(extra.get("dropout", 0.0)), targets=tuple(extra.get("targets", DEFAULT_TARGETS)))


def _build_distilled(cfg: Config, extra: dict) -> nn.Module:
    """The guidance-(and step-)distilled student of a personalized teacher + its style encoder E_φ;
    ``extra`` records the teacher (``teacher_fingerprint``), ``g_a``/``g_s``, the sampler ``steps`` and
    the student design ``student`` ("heads"; absent in the first run's checkpoints: "embedding")."""
    from .models.student import DESIGNS, build_distilled
    _need(extra, "distilled", "teacher_fingerprint", "steps")
    design = extra.get("student", "embedding")
    if design not in DESIGNS:
        raise CheckpointError(f"unknown distilled student design {design!r} (this cospeech knows "
                              f"{', '.join(DESIGNS)})")
    return build_distilled(cfg, design)


register_kind("prior", _build_prior)
register_kind("distilled", _build_distilled)
register_kind("personalized", _build_personalized)
register_kind("encoder", _build_encoder)
register_kind("lora", _build_lora)


def _build_fgd(cfg: Config, extra: dict) -> nn.Module:
    """The FGD motion autoencoder with the architecture in ``extra["ae"]`` (defaults when absent)."""
    from .models.motion_ae import build_motion_ae
    return build_motion_ae(extra.get("ae"))


def _build_judge(cfg: Config, extra: dict) -> nn.Module:
    """An SRA judge: E_φ-like encoder (``cfg.style``) over ``extra["space"]`` windows + cosine speaker head."""
    from .models.style_encoder import SpeakerClassifier, build_style_encoder
    _need(extra, "judge", "space", "n_speakers")
    widths = {"human": MEAN_DIR_VEC.shape[0], "robot": 8}
    if extra["space"] not in widths:
        raise CheckpointError(f"unknown judge space {extra['space']!r} (human or robot)")
    in_dim = int(extra.get("in_dim", widths[extra["space"]]))
    model = SpeakerClassifier(build_style_encoder(cfg.style, in_dim=in_dim), int(extra["n_speakers"]),
                              scale=extra.get("scale"))
    model.input_mean = None if extra.get("mean") is None else np.asarray(extra["mean"], dtype=np.float32)
    return model


register_kind("fgd", _build_fgd)
register_kind("judge", _build_judge)


@dataclass(frozen=True, kw_only=True)
class CheckpointInfo:
    """Everything a checkpoint says about itself (the JSON header, parsed).

    ``mean_dir_vec``: (126,) float32, the normaliser the model was trained with.
    ``state``: training state when saved (``epoch``, ``step``, ...).
    ``fingerprint``: ``"sha256:<64 hex>"`` of the weights (see :func:`fingerprint`).
    """

    path: Path
    kind: str
    config: Config
    mean_dir_vec: np.ndarray
    cospeech_version: str
    fingerprint: str
    created: str
    state: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)


def fingerprint(state_dict: Mapping[str, torch.Tensor]) -> str:
    """``"sha256:<hex>"`` over the weights, independent of file layout and metadata.

    Hashes, for each key in sorted order: the key, the dtype, the shape and
    the raw little-endian bytes of the tensor.  Identical weights give the
    same fingerprint on any machine; any changed value changes it.
    """
    h = hashlib.sha256()
    for k in sorted(state_dict):
        t = state_dict[k].detach().to("cpu").contiguous()
        h.update(f"{k}\0{str(t.dtype).removeprefix('torch.')}\0{tuple(t.shape)}\0".encode())
        if t.numel():
            h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return "sha256:" + h.hexdigest()


def _cpu_state(model: nn.Module | Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    sd = model.state_dict() if isinstance(model, nn.Module) else dict(model)
    # clone: safetensors refuses tensors sharing storage; contiguous CPU copies are always accepted
    return {k: v.detach().to("cpu").contiguous().clone() for k, v in sd.items()}


def save(path: str | os.PathLike, model: nn.Module | Mapping[str, torch.Tensor], *, kind: str, cfg: Config,
         extra: dict | None = None, state: dict | None = None,
         mean_dir_vec: np.ndarray | None = None) -> Path:
    """Write ``model`` (a module or its state dict) as a checkpoint at ``path``, atomically.

    ``path`` must end in ``.safetensors``.  ``kind`` must be registered
    (:data:`BUILDERS`) so that :func:`load` can rebuild the model.  ``extra``
    (JSON-serialisable dict) is handed to the builder at load time and kept
    as metadata; ``state`` records training progress (``epoch``, ``step``).
    ``mean_dir_vec`` defaults to :data:`cospeech.skeleton.MEAN_DIR_VEC`.
    Returns the path.
    """
    from safetensors.torch import save_file

    path = Path(path)
    if path.suffix != SUFFIX:
        raise CheckpointError(f"{path.name}: checkpoint files end in {SUFFIX}")
    if kind not in BUILDERS:
        raise CheckpointError(f"unknown checkpoint kind {kind!r} (registered: {', '.join(sorted(BUILDERS))})")
    tensors = _cpu_state(model)
    mean = np.asarray(MEAN_DIR_VEC if mean_dir_vec is None else mean_dir_vec, dtype=np.float32).reshape(-1)
    header = {
        "format": FORMAT, "version": VERSION, "kind": kind, "cospeech_version": __version__,
        "config": cfg.to_dict(), "normalizer": {"mean_dir_vec": [float(v) for v in mean]},
        "state": dict(state or {}), "extra": dict(extra or {}), "fingerprint": fingerprint(tensors),
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }
    try:
        text = json.dumps(header, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise TypeError(f"checkpoint extra/state must be JSON-serialisable ({e})") from None
    with atomic_path(path) as tmp:
        save_file(tensors, str(tmp), metadata={_META_KEY: text})
    return path


def _resolve(path: str | os.PathLike) -> Path:
    from . import pretrained

    if pretrained.is_name(path):  # a shipped model's name ("model", "prior", ...), hash-checked
        return pretrained.path(str(path))
    path = Path(path)
    if path.is_dir():
        if (path / RUN_MODEL).is_file():
            return path / RUN_MODEL
        raise CheckpointError(f"{path} is a directory without a {RUN_MODEL} (not a finished or checkpointed run)")
    if not path.exists():
        raise CheckpointError(f"no such checkpoint: {path}")
    return path


def _read_header(path: Path) -> dict:
    from safetensors import safe_open

    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
    except Exception as e:  # SafetensorError, OSError, header parse errors
        raise CheckpointError(f"{path}: not a safetensors checkpoint ({type(e).__name__}: {e})") from None
    if _META_KEY not in meta:
        raise CheckpointError(f"{path}: a safetensors file but not a cospeech checkpoint (no {_META_KEY!r} metadata)")
    try:
        d = json.loads(meta[_META_KEY])
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{path}: corrupt checkpoint header ({e})") from None
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a {FORMAT} header")
    if d.get("version") != VERSION:
        raise CheckpointError(f"{path}: unknown checkpoint format version {d.get('version')!r} "
                              f"(this cospeech reads version {VERSION}; upgrade cospeech?)")
    missing = {"kind", "config", "normalizer", "fingerprint"} - set(d)
    if missing:
        raise CheckpointError(f"{path}: checkpoint header lacks {', '.join(sorted(missing))}")
    return d


def read_info(path: str | os.PathLike) -> CheckpointInfo:
    """Parse a checkpoint's header without reading its weights or building the model."""
    path = _resolve(path)
    d = _read_header(path)
    try:
        cfg = config_from_dict(d["config"])
    except UserError as e:
        raise CheckpointError(f"{path}: its config does not fit this cospeech ({e})") from None
    mean = np.asarray(d["normalizer"].get("mean_dir_vec", []), dtype=np.float32)
    if mean.shape != MEAN_DIR_VEC.shape or not np.all(np.isfinite(mean)):
        raise CheckpointError(f"{path}: normaliser mean_dir_vec must be {MEAN_DIR_VEC.shape[0]} finite floats")
    return CheckpointInfo(path=path, kind=str(d["kind"]), config=cfg, mean_dir_vec=mean,
                          cospeech_version=str(d.get("cospeech_version", "?")), fingerprint=str(d["fingerprint"]),
                          created=str(d.get("created", "")), state=dict(d.get("state") or {}),
                          extra=dict(d.get("extra") or {}))


def load_state(path: str | os.PathLike, *, verify: bool = True) -> tuple[dict[str, torch.Tensor], CheckpointInfo]:
    """The raw state dict (CPU tensors) and info; ``verify`` checks the fingerprint."""
    from safetensors.torch import load_file

    info = read_info(path)
    try:
        sd = load_file(str(info.path), device="cpu")
    except Exception as e:
        raise CheckpointError(f"{info.path}: cannot read the weights ({type(e).__name__}: {e})") from None
    if verify and fingerprint(sd) != info.fingerprint:
        raise CheckpointError(f"{info.path}: weights do not match the checkpoint's fingerprint (file corrupted?)")
    return sd, info


def load(path: str | os.PathLike, *, device: str | torch.device = "cpu",
         verify: bool = True, kinds: tuple[str, ...] | None = None) -> tuple[nn.Module, CheckpointInfo]:
    """Rebuild the model of a checkpoint (or run directory) and load its weights.

    Returns ``(model, info)`` with the model on ``device`` in eval mode.
    :class:`CheckpointError` (a :class:`UserError`) for a missing file, a
    file that is not a checkpoint, an unknown format version or kind, or
    weights that do not fit the rebuilt model.  ``kinds``: the kinds the
    caller accepts (None: any); another kind is a :class:`UserError` naming
    what is needed, raised before the weights are read.
    """
    if kinds is not None:
        kind = read_info(path).kind
        if kind not in kinds:
            need = ("a personalized model (style encoder + adapter: cospeech train refine)"
                    if tuple(kinds) == ("personalized",) else f"a {' or '.join(kinds)} model")
            raise UserError(f"{path} is a {kind!r} checkpoint; this needs {need}")
    sd, info = load_state(path, verify=verify)
    builder = BUILDERS.get(info.kind)
    if builder is None:
        raise CheckpointError(f"{info.path}: unknown checkpoint kind {info.kind!r} "
                              f"(this cospeech knows {', '.join(sorted(BUILDERS))}; upgrade cospeech?)")
    model = builder(info.config, info.extra)
    own = model.state_dict()
    missing = sorted(set(own) - set(sd))
    unexpected = sorted(set(sd) - set(own))
    shapes = [f"{k} {tuple(sd[k].shape)} vs {tuple(own[k].shape)}" for k in sorted(set(sd) & set(own))
              if sd[k].shape != own[k].shape]
    if missing or unexpected or shapes:
        parts = [f"missing {', '.join(missing[:5])}" if missing else "",
                 f"unexpected {', '.join(unexpected[:5])}" if unexpected else "",
                 f"shape mismatch {'; '.join(shapes[:5])}" if shapes else ""]
        raise CheckpointError(f"{info.path}: weights do not fit a {info.kind!r} model built from its config "
                              f"({'; '.join(p for p in parts if p)})")
    model.load_state_dict(sd, strict=True)
    return model.to(device).eval(), info


def student_of(info: CheckpointInfo | None) -> Path | None:
    """The distilled student a personalized run ships, or None.

    ``info``: the run's checkpoint info.  The shipped ``model``'s student is the shipped
    ``student`` (hash-checked); a run directory's is ``RUN/student/model.safetensors``.  A student
    distilled from another teacher (its ``extra["teacher_fingerprint"]`` is not ``info``'s
    fingerprint) is a one-line :class:`UserError`: it would not gesture like this run.
    """
    from . import pretrained

    if info is None or info.kind != "personalized" or info.path is None:
        return None
    path = Path(info.path)
    if path.parent.resolve() == pretrained.root().resolve():  # one of the shipped models
        if path.name != pretrained.file_of(pretrained.DEFAULT) or "student" not in pretrained.available():
            return None
        student = pretrained.path("student")
    elif path.name == RUN_MODEL:  # a run directory's model
        student = path.parent / STUDENT_DIR / RUN_MODEL
        if not student.is_file():
            return None
    else:  # a lone checkpoint file: no run directory to ship a student in
        return None
    sinfo = read_info(student)
    if sinfo.kind != "distilled" or sinfo.extra.get("teacher_fingerprint") != info.fingerprint:
        raise UserError(f"{student} is not a student of {path} (distilled from "
                        f"{sinfo.extra.get('teacher_fingerprint')}, the run is {info.fingerprint}): "
                        f"re-run cospeech train distill --model {path.parent} --out {student.parent}")
    return student
