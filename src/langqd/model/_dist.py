"""Where this process stands in a training job, and the few collectives the trainer uses.

One process is the degenerate case: rank 0 of 1, and every helper is then the identity (or
a no-op). Under ``torchrun`` (see :mod:`langqd.model._ddp`) they run over the initialised
``torch.distributed`` process group. This module is apart from :mod:`langqd.model._ddp` so
that ``python -m langqd.model._ddp`` does not import itself twice (the trainer needs these
helpers and the package imports the trainer).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

__all__ = [
    "DistContext",
    "all_gather_bytes",
    "all_reduce_sum",
    "barrier",
    "broadcast_from_main",
    "dist_context",
    "replica_max_abs_diff",
]


@dataclass(frozen=True, slots=True)
class DistContext:
    """Where this process stands in a job: ``rank`` of ``world_size`` (``world_size == 1``: one process)."""

    rank: int = 0
    world_size: int = 1
    local_world_size: int = 1

    @property
    def distributed(self) -> bool:
        """True when a process group with more than one member drives this process."""
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        """True on rank 0, the process that writes files and shows progress."""
        return self.rank == 0


def dist_context() -> DistContext:
    """The current process group as a :class:`DistContext` (rank 0 of 1 when none is initialised)."""
    if not (dist.is_available() and dist.is_initialized()):
        return DistContext()
    world = dist.get_world_size()
    local = int(os.environ.get("LOCAL_WORLD_SIZE", world))
    return DistContext(rank=dist.get_rank(), world_size=world, local_world_size=local)


def all_reduce_sum(values: torch.Tensor, ctx: DistContext) -> torch.Tensor:
    """Sum ``values`` (float64 recommended) over all ranks; the identity in one process."""
    if ctx.distributed:
        dist.all_reduce(values, op=dist.ReduceOp.SUM)
    return values


def all_gather_bytes(payload: torch.Tensor, ctx: DistContext) -> list[torch.Tensor]:
    """Gather one equal-sized uint8 tensor from every rank (no pickle, unlike ``all_gather_object``)."""
    if not ctx.distributed:
        return [payload.clone()]
    out = [torch.empty_like(payload) for _ in range(ctx.world_size)]
    dist.all_gather(out, payload.contiguous())
    return out


def broadcast_from_main(values: torch.Tensor, ctx: DistContext) -> torch.Tensor:
    """Rank 0's ``values`` on every rank (in place; the same shape and dtype on each); the identity in one process."""
    if ctx.distributed:
        dist.broadcast(values, src=0)
    return values


def barrier(ctx: DistContext) -> None:
    """Wait for every rank (no-op in one process)."""
    if ctx.distributed:
        dist.barrier()


def replica_max_abs_diff(model: torch.nn.Module, ctx: DistContext) -> float:
    """Largest ``|w_rank - w_0|`` over all parameters (0.0 in one process); every rank gets the maximum."""
    if not ctx.distributed:
        return 0.0
    with torch.no_grad():
        flat = torch.cat([p.detach().reshape(-1).to(torch.float64) for p in model.parameters()])
        reference = flat.clone()
        dist.broadcast(reference, src=0)
        diff = (flat - reference).abs().max().reshape(1)
        dist.all_reduce(diff, op=dist.ReduceOp.MAX)
    return float(diff.item())
