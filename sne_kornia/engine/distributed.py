"""Distributed data parallel through ``torchrun``: the environment, process group, and rank-0-only helpers.

``torchrun --nproc_per_node N`` sets ``RANK``, ``WORLD_SIZE`` and ``LOCAL_RANK``; without them everything
runs as a single process and the collectives below are no-ops.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist

__all__ = [
    "DistInfo",
    "init_distributed",
    "is_main_process",
    "barrier",
    "broadcast_object",
    "on_main",
    "all_reduce_",
    "cleanup_distributed",
]


@dataclass(frozen=True)
class DistInfo:
    """Where this process stands: ``rank`` of ``world_size``, ``local_rank`` on its node, and its device."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")
    initialised_here: bool = False

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def _env_int(name: str, default: int) -> int:
    value = os.environ.get(name)
    if value is None or value == "":
        return default
    try:
        return int(value)
    except ValueError as exc:
        raise ValueError(f"environment variable {name} must be an integer, got {value!r}") from exc


def init_distributed(device: str | None = None) -> DistInfo:
    """Pick the device and, under ``torchrun`` (``WORLD_SIZE > 1``), join the process group.

    The backend is ``nccl`` for CUDA and ``gloo`` for the CPU. Each process uses ``cuda:LOCAL_RANK``.

    Args:
        device: ``None`` (CUDA if available, else CPU), ``"cpu"``, ``"cuda"`` or ``"cuda:K"``.
    """
    world = _env_int("WORLD_SIZE", 1)
    rank = _env_int("RANK", 0)
    local_rank = _env_int("LOCAL_RANK", 0)
    if device is None:
        device = "cuda" if torch.cuda.is_available() else "cpu"
    dev = torch.device(device)
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"device {device!r} requested but CUDA is not available")
        if dev.index is None:
            dev = torch.device("cuda", local_rank if world > 1 else torch.cuda.current_device())
        torch.cuda.set_device(dev)
    initialised_here = False
    if world > 1 and not (dist.is_available() and dist.is_initialized()):
        backend = "nccl" if dev.type == "cuda" else "gloo"
        dist.init_process_group(backend=backend, rank=rank, world_size=world)
        initialised_here = True
    return DistInfo(rank, world, local_rank, dev, initialised_here)


def is_main_process() -> bool:
    """Rank 0 of the process group, or of the ``torchrun`` job (``RANK``) once the group is gone."""
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank() == 0
    return _env_int("RANK", 0) == 0


def _active() -> bool:
    return dist.is_available() and dist.is_initialized()


def barrier() -> None:
    if _active():
        dist.barrier()


def broadcast_object(obj: Any, src: int = 0) -> Any:
    """Rank ``src``'s ``obj`` on every process (the object itself without a process group)."""
    if not _active():
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=src)
    return box[0]


def on_main(fn: Callable[[], Any]) -> Any:
    """Run ``fn`` on rank 0 only and give its result to every rank; an error on rank 0 is raised on every rank.

    Without this, a rank-0-only step that fails (an existing run folder, missing data) would leave the other
    ranks waiting in the next collective until the process group times out.
    """
    if not _active():
        return fn()
    box: list[Any] = [None]
    if dist.get_rank() == 0:
        try:
            box = [("ok", fn())]
        except Exception as exc:  # sent to the other ranks, then re-raised here unchanged
            box = [("error", (type(exc).__name__, str(exc)))]
            dist.broadcast_object_list(box, src=0)
            raise
    dist.broadcast_object_list(box, src=0)
    status, value = box[0]
    if status == "error":
        name, message = value
        error_type = {"ValueError": ValueError, "FileNotFoundError": FileNotFoundError, "KeyError": KeyError}.get(
            name, RuntimeError
        )
        raise error_type(f"{message} (raised on rank 0)")
    return value


def all_reduce_(tensor: torch.Tensor, op: str = "sum") -> torch.Tensor:
    """In-place sum / max over processes (no-op without a process group)."""
    if _active():
        dist.all_reduce(tensor, op={"sum": dist.ReduceOp.SUM, "max": dist.ReduceOp.MAX}[op])
    return tensor


def cleanup_distributed(info: DistInfo) -> None:
    """Leave the process group if :func:`init_distributed` created it.

    Called from a ``finally`` block: when no exception is on its way out, every rank is waited for first (a
    barrier). A rank that tore its gloo connections down while a peer was still finishing the last collective
    made that peer abort (SIGABRT, "terminate called without an active exception"; seen once in the DDP test of
    every network). On an error it does not wait: the other ranks may never get there.
    """
    if info.initialised_here and _active():
        if sys.exc_info()[0] is None:
            dist.barrier()
        dist.destroy_process_group()
