"""Deterministic, resumable, shardable data order.

The order of epoch ``e`` is a permutation drawn from a generator seeded by
``derive_seed(seed, "epoch", e)`` alone, so it never depends on what ran
before: a resumed run recomputes the same permutation and skips the batches
already consumed.  For ``world_size`` processes the permutation is padded
(by wrapping around) to a multiple of ``world_size`` and rank ``r`` takes
positions ``r, r + world, ...`` -- the same sharding as
``torch.utils.data.DistributedSampler`` -- so every rank sees the same
number of equally sized batches.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Iterator

import torch
from torch.utils.data import Sampler


def derive_seed(seed: int, *parts: object) -> int:
    """A 63-bit seed from ``seed`` and labels, e.g. ``derive_seed(0, "epoch", 3)``; stable across runs."""
    text = "/".join(str(p) for p in (seed, *parts))
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little") & ((1 << 63) - 1)


class EpochBatchSampler(Sampler[list[int]]):
    """Batches of dataset indices for one epoch, starting at a given batch.

    Args:
        n: dataset length (items).
        batch_size: items per batch *on this rank*.
        seed: run seed; the epoch's order depends only on (seed, epoch).
        rank, world_size: this process's shard.
        shuffle: permute each epoch (False = dataset order, still sharded).
        drop_last: drop a final batch smaller than ``batch_size``.

    Call :meth:`set_epoch` before iterating; ``len()`` is the number of
    batches still to come in that epoch, :attr:`batches_per_epoch` the total.
    """

    def __init__(self, n: int, *, batch_size: int, seed: int, rank: int = 0, world_size: int = 1,
                 shuffle: bool = True, drop_last: bool = False) -> None:
        if n <= 0:
            raise ValueError("cannot sample from an empty dataset")
        if batch_size <= 0 or world_size <= 0 or not 0 <= rank < world_size:
            raise ValueError(f"bad sampler settings: batch_size={batch_size}, rank={rank}, world={world_size}")
        self.n, self.batch_size, self.seed = int(n), int(batch_size), int(seed)
        self.rank, self.world_size = int(rank), int(world_size)
        self.shuffle, self.drop_last = bool(shuffle), bool(drop_last)
        self.per_rank = math.ceil(self.n / self.world_size)
        if self.drop_last and self.per_rank < self.batch_size:
            raise ValueError(f"{self.per_rank} items per rank is less than one batch of {self.batch_size}")
        self.epoch, self.start_batch = 0, 0

    @property
    def batches_per_epoch(self) -> int:
        return self.per_rank // self.batch_size if self.drop_last else math.ceil(self.per_rank / self.batch_size)

    def set_epoch(self, epoch: int, start_batch: int = 0) -> None:
        """Iterate epoch ``epoch`` from batch ``start_batch`` (0 = the whole epoch)."""
        if not 0 <= start_batch <= self.batches_per_epoch:
            raise ValueError(f"start_batch {start_batch} outside [0, {self.batches_per_epoch}]")
        self.epoch, self.start_batch = int(epoch), int(start_batch)

    def indices(self, epoch: int) -> torch.Tensor:
        """This rank's (per_rank,) int64 indices for ``epoch``, in order."""
        if self.shuffle:
            g = torch.Generator().manual_seed(derive_seed(self.seed, "epoch", epoch))
            order = torch.randperm(self.n, generator=g)
        else:
            order = torch.arange(self.n)
        total = self.per_rank * self.world_size
        if total > self.n:
            order = order.repeat(math.ceil(total / self.n))[:total]
        return order[self.rank:total:self.world_size]

    def __iter__(self) -> Iterator[list[int]]:
        idx = self.indices(self.epoch)
        for b in range(self.start_batch, self.batches_per_epoch):
            yield idx[b * self.batch_size:(b + 1) * self.batch_size].tolist()

    def __len__(self) -> int:
        return self.batches_per_epoch - self.start_batch
