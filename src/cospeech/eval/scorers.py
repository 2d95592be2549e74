"""Trained scorers of the evaluation (paper §V-A): the FGD feature extractor and the SRA judges.

Both wrap a frozen network and take motion *windows* as the rest of the
toolkit produces them (no normalisation by the caller):

* :class:`FGDScorer` — ``latents(windows (N, 34, 126) unit dirvecs) -> (N, 128)``
  from the encoder of a motion autoencoder trained on real motion, and
  ``fgd(real, generated)``, the Fréchet distance between the Gaussians fitted
  to the two latent sets (:func:`cospeech.eval.metrics.frechet_distance_of`).
  The wrapped module must have ``encode(x: (B, 34, 126)) -> (B, 128)`` on
  model-space windows ``x = dirvec − mean_dir_vec``.
* :class:`Judge` — ``embed(windows) -> (N, D)`` L2-normalised identity
  embeddings from a style-encoder-like network trained only on held-in
  identities.  ``space`` is ``"human"`` (windows (N, 34, 126) unit dirvecs,
  normalised by ``mean_dir_vec``) or ``"robot"`` (windows (N, 34, 8) NAO arm
  angles in radians from :func:`cospeech.robot.retarget`, normalised by an
  8-vector ``mean``, zeros unless given).

Either is built from a module in memory or from a checkpoint / run
directory (:func:`cospeech.checkpoint.load`): for a judge the checkpoint
may hold a :class:`~cospeech.models.StyleEncoder`, a
:class:`~cospeech.models.SpeakerClassifier` (e.g. an ``encoder`` run; its
class vectors are ignored) or a :class:`~cospeech.models.PersonalizedModel`
(its E_φ).  Everything runs without gradients, in eval mode, in batches.

The toolkit's own scorers come from ``cospeech train fgd`` (checkpoint kind
``"fgd"``, :class:`~cospeech.models.motion_ae.MotionAutoencoder`) and
``cospeech train judge [--space robot]`` (kind ``"judge"``: a
SpeakerClassifier trained on held-in identities only, with its own seed;
``extra["space"]``, ``extra["speakers"]`` and, for robot space, the 8-joint
normaliser ``extra["mean"]``; a judge straight from
:func:`cospeech.training.recipes.judge.judge_recipe` carries that mean as
``model.input_mean``).
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import torch
from torch import nn

from ..errors import UserError
from ..skeleton import DIM, MEAN_DIR_VEC
from ..timebase import WINDOW
from .metrics import frechet_distance_of

#: Joints of a robot-space window (NAO arm, :data:`cospeech.io.NAO_ARM_JOINTS`).
ROBOT_DIM = 8
#: Windows per forward pass.
BATCH = 256


def _load(path_or_model: Any, what: str):
    """``(module, info or None)`` from a module or a checkpoint path."""
    if isinstance(path_or_model, nn.Module):
        return path_or_model, None
    if isinstance(path_or_model, (str, os.PathLike)):
        from ..checkpoint import load
        return load(path_or_model)
    raise UserError(f"{what} must be a checkpoint / run directory or a torch module, "
                    f"got {type(path_or_model).__name__}")


def _device(module: nn.Module) -> torch.device:
    p = next(iter(module.parameters()), None)
    return p.device if p is not None else torch.device("cpu")


def _check_windows(w: Any, dim: int, what: str) -> np.ndarray:
    w = np.asarray(w, dtype=np.float32)
    if w.ndim != 3 or w.shape[1] != WINDOW or w.shape[2] != dim or len(w) == 0:
        raise UserError(f"{what} needs windows (N>=1, {WINDOW}, {dim}), got {w.shape}")
    if not np.all(np.isfinite(w)):
        raise UserError(f"{what}: windows contain NaN or inf")
    return w


@torch.no_grad()
def _batched(fn, x: np.ndarray, device: torch.device) -> np.ndarray:
    out = [fn(torch.from_numpy(np.ascontiguousarray(x[i:i + BATCH])).to(device)).float().cpu()
           for i in range(0, len(x), BATCH)]
    return torch.cat(out).numpy()


class FGDScorer:
    """Fréchet Gesture Distance in the latent space of a frozen motion autoencoder.

    ``path_or_model``: a checkpoint / run directory, or a module with
    ``encode(x: (B, 34, 126) model-space) -> (B, 128)``.  ``mean_dir_vec``:
    the normaliser (default: the checkpoint's, else the package mean).
    """

    def __init__(self, path_or_model: Any, *, mean_dir_vec: np.ndarray | None = None) -> None:
        module, info = _load(path_or_model, "the FGD model")
        enc = getattr(module, "encode", None)
        if not callable(enc):
            raise UserError(f"the FGD model ({type(module).__name__}) has no encode(x) -> latents method")
        if info is not None and info.kind != "fgd":
            raise UserError(f"{info.path}: a {info.kind!r} checkpoint is not an FGD autoencoder "
                            "(train one with `cospeech train fgd`)")
        self.module = module.eval()
        self.info = info
        mean = mean_dir_vec if mean_dir_vec is not None else (info.mean_dir_vec if info is not None else MEAN_DIR_VEC)
        self.mean = np.asarray(mean, dtype=np.float32).reshape(DIM)

    def latents(self, windows: Any) -> np.ndarray:
        """``windows: (N, 34, 126)`` unit dirvecs -> latents ``(N, 128)`` float64."""
        w = _check_windows(windows, DIM, "FGD") - self.mean
        z = _batched(self.module.encode, w, _device(self.module))
        if z.ndim != 2 or len(z) != len(w):
            raise UserError(f"the FGD model's encode returned shape {z.shape} for {len(w)} windows")
        return z.astype(np.float64)

    def fgd(self, real_windows: Any, gen_windows: Any) -> float:
        """FGD between real and generated windows (both (N, 34, 126) unit dirvecs); lower is closer."""
        return frechet_distance_of(self.latents(real_windows), self.latents(gen_windows))

    @property
    def latent_dim(self) -> int:
        """Size of the latent space (128 for the ``cospeech train fgd`` autoencoder)."""
        return int(self.latents(np.tile(self.mean, (1, WINDOW, 1))).shape[1])


class Judge:
    """Identity judge for SRA: windows -> L2-normalised embeddings (N, D).

    ``path_or_model``: a checkpoint / run directory or a module (a
    StyleEncoder, or anything with a StyleEncoder in ``.encoder``).
    ``space``: ``"human"`` / ``"robot"``; default from the encoder's input
    width (126 / 8).  ``mean``: subtracted from every frame before encoding
    (human: the checkpoint's ``mean_dir_vec`` or the package mean; robot:
    ``info.extra["mean"]`` of the checkpoint, else zeros).
    """

    def __init__(self, path_or_model: Any, *, space: str | None = None, mean: np.ndarray | None = None) -> None:
        from ..models.style_encoder import StyleEncoder

        module, info = _load(path_or_model, "the judge")
        enc = module if isinstance(module, StyleEncoder) else getattr(module, "encoder", None)
        if not isinstance(enc, StyleEncoder):
            raise UserError(f"the judge ({type(module).__name__}) is not a style-encoder-like network")
        width = int(enc.in_dim)
        inferred = {DIM: "human", ROBOT_DIM: "robot"}.get(width)
        space = space or inferred
        if space not in ("human", "robot") or (inferred is not None and space != inferred):
            raise UserError(f"judge space must be 'human' (126-D input) or 'robot' (8-D input); "
                            f"got space={space!r} for a {width}-D encoder")
        if info is not None and info.kind == "judge" and info.extra.get("space") not in (None, space):
            raise UserError(f"{info.path}: a {info.extra.get('space')}-space judge, not {space}-space")
        self.encoder, self.info, self.space, self.dim = enc.eval(), info, space, width
        if mean is None and info is None and getattr(module, "input_mean", None) is not None:
            mean = module.input_mean  # a judge fresh from the recipe carries its robot normaliser
        if mean is None:
            if space == "human":
                mean = info.mean_dir_vec if info is not None else MEAN_DIR_VEC
            else:
                mean = (info.extra.get("mean") if info is not None else None) or np.zeros(ROBOT_DIM)
        self.mean = np.asarray(mean, dtype=np.float32).reshape(width)

    @property
    def embed_dim(self) -> int:
        return int(self.encoder.embed_dim)

    @property
    def speakers(self) -> list[str]:
        """The held-in identities the judge was trained to classify (label order; [] when unknown)."""
        return list(self.info.extra.get("speakers", [])) if self.info is not None else []

    def embed(self, windows: Any) -> np.ndarray:
        """``windows: (N, 34, 126)`` dirvecs (human) or ``(N, 34, 8)`` radians (robot) -> ``(N, D)``, unit rows."""
        w = _check_windows(windows, self.dim, f"the {self.space} judge") - self.mean
        mu = _batched(lambda x: self.encoder.encode(x).mu, w, _device(self.encoder)).astype(np.float64)
        return mu / np.maximum(np.linalg.norm(mu, axis=1, keepdims=True), 1e-12)
