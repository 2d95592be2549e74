"""Pieces of training state the loop checkpoints: RNG streams, EMA, scalar logs.

Everything here round-trips through ``torch.save`` / ``torch.load(...,
weights_only=True)``: states are dicts of tensors, ints, floats, strings and
lists (numpy's and Python's RNG states are converted accordingly).
"""

from __future__ import annotations

import json
import math
import os
import random
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..io import atomic_write
from .sampler import derive_seed


def seed_everything(seed: int) -> None:
    """Seed Python's ``random``, numpy's global RNG and torch (CPU and CUDA) from ``seed``."""
    random.seed(derive_seed(seed, "python"))
    np.random.seed(derive_seed(seed, "numpy") % (1 << 32))
    torch.manual_seed(derive_seed(seed, "torch"))


def capture_rng(loss_generator: torch.Generator) -> dict:
    """This process's RNG states: torch CPU, CUDA (if initialised), numpy, python, the loss generator."""
    kind, keys, pos, has_gauss, gauss = np.random.get_state()
    version, py_state, py_gauss = random.getstate()
    state = {
        "torch": torch.get_rng_state(),
        "numpy": {"kind": kind, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
                  "has_gauss": int(has_gauss), "gauss": float(gauss)},
        "python": {"version": version, "state": list(py_state), "gauss": py_gauss},
        "loss": loss_generator.get_state(),
        "loss_device": str(loss_generator.device),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng(state: dict, loss_generator: torch.Generator) -> None:
    """Inverse of :func:`capture_rng`."""
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state((n["kind"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["gauss"]))
    p = state["python"]
    random.setstate((p["version"], tuple(p["state"]), p["gauss"]))
    loss_generator.set_state(state["loss"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


class EMA:
    """Exponential moving average of some parameters: ``avg = d·avg + (1 − d)·p`` after each step.

    ``params``: named parameters to track (the trainable ones); ``decay`` d in (0, 1).
    """

    def __init__(self, params: dict[str, nn.Parameter], *, decay: float) -> None:
        if not 0.0 < decay < 1.0:
            raise ValueError(f"EMA decay must be in (0, 1), got {decay}")
        self.decay = float(decay)
        self.params = params
        self.shadow = {k: p.detach().clone() for k, p in params.items()}

    @torch.no_grad()
    def update(self) -> None:
        keys = list(self.params)
        torch._foreach_lerp_([self.shadow[k] for k in keys], [self.params[k].detach() for k in keys],
                             1.0 - self.decay)

    def state_dict(self) -> dict:
        return {"decay": self.decay, "shadow": {k: v.detach().cpu() for k, v in self.shadow.items()}}

    def load_state_dict(self, state: dict) -> None:
        if set(state["shadow"]) != set(self.shadow):
            raise ValueError("EMA state is for different parameters")
        for k, v in state["shadow"].items():
            self.shadow[k].copy_(v)

    def averaged_state(self, model: nn.Module) -> dict[str, torch.Tensor]:
        """``model.state_dict()`` with the tracked parameters replaced by their averages."""
        sd = dict(model.state_dict())
        sd.update({k: v.detach() for k, v in self.shadow.items()})
        return sd


class ScalarLog:
    """``scalars.jsonl`` in the run directory (+ TensorBoard when the package is installed).

    One JSON object per line: ``{"step": int, "epoch": int, "time": seconds
    since the run started, <name>: float, ...}``.  On resume from ``step``,
    lines after ``step`` (logged by the killed run after its last
    checkpoint) are dropped first, so the log matches an uninterrupted run.
    ``enabled=False`` (ranks other than 0) makes every method a no-op.
    """

    FILE = "scalars.jsonl"

    def __init__(self, run_dir: Path, *, enabled: bool, resume_step: int | None, tensorboard: bool = True) -> None:
        self.enabled = enabled
        self.path = Path(run_dir) / self.FILE
        self.t0 = time.time()
        self._tb = None
        if not enabled:
            return
        if resume_step is not None and self.path.exists():
            keep = [ln for ln in self.path.read_text().splitlines()
                    if ln.strip() and _step_of(ln) is not None and _step_of(ln) <= resume_step]
            with atomic_write(self.path, "w") as f:
                f.write("".join(ln + "\n" for ln in keep))
            if keep:
                self.t0 -= json.loads(keep[-1]).get("time", 0.0)
        elif resume_step is None and self.path.exists():
            self.path.unlink()
        self._f = open(self.path, "a")
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:  # tensorboard is optional
                SummaryWriter = None
            if SummaryWriter is not None:
                self._tb = SummaryWriter(str(Path(run_dir) / "tensorboard"), purge_step=resume_step)

    def log(self, step: int, epoch: int, scalars: dict[str, float]) -> None:
        if not self.enabled:
            return
        rec = {"step": int(step), "epoch": int(epoch), "time": round(time.time() - self.t0, 3)}
        rec.update({k: (float(v) if math.isfinite(float(v)) else None) for k, v in scalars.items()})
        self._f.write(json.dumps(rec) + "\n")
        self._f.flush()
        if self._tb is not None:
            for k, v in scalars.items():
                self._tb.add_scalar(k, float(v), step)

    def close(self) -> None:
        if not self.enabled:
            return
        self._f.flush()
        os.fsync(self._f.fileno())
        self._f.close()
        if self._tb is not None:
            self._tb.close()


def _step_of(line: str) -> int | None:
    try:
        return int(json.loads(line)["step"])
    except (ValueError, KeyError, TypeError):
        return None


def read_scalars(run_dir: str | os.PathLike) -> list[dict]:
    """All records of a run's ``scalars.jsonl``, in order."""
    path = Path(run_dir) / ScalarLog.FILE
    return [json.loads(ln) for ln in path.read_text().splitlines() if ln.strip()] if path.exists() else []
