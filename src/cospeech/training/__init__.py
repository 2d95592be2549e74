"""Training: one loop (checkpoint / exact resume / logging / DDP) shared by every recipe.

* :mod:`.loop` -- :class:`Recipe`, :func:`train`, :class:`TrainResult`, :class:`StepInfo`.
* :mod:`.sampler` -- :class:`EpochBatchSampler` (per-epoch permutation from (seed, epoch), sharded).
* :mod:`.state` -- RNG capture/restore, :class:`EMA`, ``scalars.jsonl`` logging.
* :mod:`.distributed` -- device choice and torchrun/DDP setup.
* :mod:`.recipes` -- what to train: :func:`~.recipes.prior.prior_recipe`, ...

``training`` may import ``models``, ``diffusion`` and ``data``; nothing
below it imports ``training``.
"""

from .distributed import DistInfo, resolve_device
from .loop import LossFn, Recipe, StepInfo, TrainResult, train
from .sampler import EpochBatchSampler, derive_seed
from .state import EMA, read_scalars, seed_everything

__all__ = ["DistInfo", "EMA", "EpochBatchSampler", "LossFn", "Recipe", "StepInfo", "TrainResult",
           "derive_seed", "read_scalars", "resolve_device", "seed_everything", "train"]
