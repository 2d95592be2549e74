"""Device selection and ``torch.distributed`` (DDP) setup for the training loop.

A run is distributed when launched by ``torchrun`` (the environment holds
``WORLD_SIZE`` > 1, ``RANK``, ``LOCAL_RANK``, ``MASTER_ADDR``,
``MASTER_PORT``): :func:`setup` then joins the process group -- NCCL on
CUDA, gloo on CPU -- and gives each process ``cuda:LOCAL_RANK``.  A process
group that is already initialised (by the caller, or by an earlier
:func:`setup`) is used as is.  The group :func:`setup` creates lives until
the process exits (destroyed by an ``atexit`` hook), because re-creating the
default group on torchrun's store in the same process is not reliable
(collectives of the new group can hang); a script may therefore call
``train`` several times under one torchrun launch.
"""

from __future__ import annotations

import atexit
import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

from ..errors import UserError

DEVICES = ("auto", "cpu", "cuda")


@dataclass(frozen=True, kw_only=True)
class DistInfo:
    """This process's place in the run: ``rank`` of ``world_size``, its ``device``."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")
    owns_group: bool = False  # True when this :func:`setup` call initialised the process group

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        """Rank 0: the only process that logs, prints and writes files."""
        return self.rank == 0


def resolve_device(name: str | None, local_rank: int = 0) -> torch.device:
    """``"auto"``/None -> cuda if available else cpu; ``"cuda"`` -> ``cuda:local_rank``."""
    name = "auto" if name is None else str(name)
    base = name.split(":")[0]
    if base not in DEVICES:
        raise UserError(f"unknown device {name!r} (choose from {', '.join(DEVICES)})")
    if base == "auto":
        base = "cuda" if torch.cuda.is_available() else "cpu"
    if base == "cuda":
        if not torch.cuda.is_available():
            raise UserError("--device cuda: no CUDA device is available (use --device cpu)")
        index = int(name.split(":")[1]) if ":" in name else local_rank
        return torch.device("cuda", index)
    return torch.device("cpu")


def setup(device: str | None = None) -> DistInfo:
    """Join the torchrun process group if there is one; pick this process's device."""
    if dist.is_available() and dist.is_initialized():
        rank, world = dist.get_rank(), dist.get_world_size()
        local = int(os.environ.get("LOCAL_RANK", rank))
        dev = resolve_device(device, local)
        if dev.type == "cuda":
            torch.cuda.set_device(dev)
        return DistInfo(rank=rank, world_size=world, local_rank=local, device=dev, owns_group=False)
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistInfo(device=resolve_device(device))
    if not dist.is_available():
        raise UserError("WORLD_SIZE > 1 but this torch build has no torch.distributed")
    rank, local = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", "0"))
    dev = resolve_device(device, local)
    if dev.type == "cuda":
        torch.cuda.set_device(dev)
    dist.init_process_group(backend="nccl" if dev.type == "cuda" else "gloo", rank=rank, world_size=world)
    atexit.register(_destroy)
    return DistInfo(rank=rank, world_size=world, local_rank=local, device=dev, owns_group=True)


def _destroy() -> None:
    if dist.is_initialized():
        dist.destroy_process_group()


def teardown(info: DistInfo) -> None:
    """End of a run: wait for every rank (the process group stays; see the module docstring)."""
    if info.distributed and dist.is_initialized():
        dist.barrier()


def all_reduce_mean(x: torch.Tensor, info: DistInfo) -> torch.Tensor:
    """Mean of ``x`` over ranks (``x`` itself when not distributed)."""
    if not info.distributed:
        return x
    x = x.clone()
    dist.all_reduce(x, op=dist.ReduceOp.SUM)
    return x / info.world_size


def gather_to_main(obj: object, info: DistInfo) -> list | None:
    """``[obj of rank 0, obj of rank 1, ...]`` on rank 0, None elsewhere (picklable ``obj``)."""
    if not info.distributed:
        return [obj]
    out = [None] * info.world_size if info.is_main else None
    dist.gather_object(obj, out, dst=0)
    return out


def barrier(info: DistInfo) -> None:
    """Wait for every rank (no-op when not distributed)."""
    if info.distributed:
        dist.barrier()
