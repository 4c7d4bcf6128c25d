"""Which rank this process is, and the few collectives ``run`` needs to share work across ranks.

The launchers people already use (``accelerate launch``, ``torchrun``, ``srun torchrun`` under SLURM, MPI)
all start one process per rank and say so in the environment; ``accelerate.PartialState`` reads it and
sets up ``torch.distributed`` (NCCL on CUDA, gloo on CPU). ``run`` then gives rank r
``todo[r::world]`` of one list that rank 0 made and broadcast, and rank 0 merges by episode id
(``pipeline.py``, ``outputs/part_files.py``).

A plain process (no launcher, or a world of one) never imports torch here: :func:`ranks` returns
:class:`SingleProcess`, whose collectives are the identity, so the one-process path is unchanged.

    r = ranks()                        # SingleProcess() or TorchRanks(PartialState)
    todo = r.broadcast(todo if r.is_main else None)   # rank 0's value on every rank
    mine = todo[r.rank::r.world]
    payloads = r.gather(my_profile)    # [rank 0's, rank 1's, ...] on every rank
"""

from __future__ import annotations

import atexit
import logging
import os
from datetime import timedelta
from typing import Any

log = logging.getLogger(__name__)

#: the environment variables a launcher sets to the world size (the ones accelerate reads too)
WORLD_SIZE_VARS = ("WORLD_SIZE", "PMI_SIZE", "OMPI_COMM_WORLD_SIZE", "MV2_COMM_WORLD_SIZE")
#: how long a rank waits for the others at a collective. Ranks meet only at the start and at the end, and
#: the end waits for the slowest rank's last episodes (torch's 30-minute default is too short at 32B).
#: A rank that dies is noticed by the launcher (torchrun, srun), which ends the others.
COLLECTIVE_TIMEOUT = timedelta(hours=24)


def launched_world_size() -> int:
    """The world size a launcher announced in the environment, 1 without one (no torch import)."""
    for var in WORLD_SIZE_VARS:
        try:
            n = int(os.environ.get(var, ""))
        except ValueError:
            continue
        if n > 0:
            return n
    return 1


def local_rank() -> int:
    """This process's index on its machine (``LOCAL_RANK``, which torchrun and accelerate set), else 0."""
    for var in ("LOCAL_RANK", "OMPI_COMM_WORLD_LOCAL_RANK", "MPI_LOCALRANKID"):
        value = os.environ.get(var, "")
        if value.isdigit():
            return int(value)
    return 0


def default_cuda_device_map() -> str:
    """For an ``hf`` model with no ``device_map``: ``auto`` (all visible GPUs) in one process, this rank's
    own GPU (``cuda:<local_rank>``) under a launcher, so the replicas do not pile onto GPU 0."""
    return f"cuda:{local_rank()}" if launched_world_size() > 1 else "auto"


class SingleProcess:
    """World of one: the collectives return what they are given."""

    rank, world, is_main = 0, 1, True

    def broadcast(self, obj: Any) -> Any:
        return obj

    def gather(self, obj: Any) -> list[Any]:
        return [obj]


class TorchRanks:
    """Several ranks, through ``accelerate.PartialState`` (which initialises the process group)."""

    def __init__(self) -> None:
        import torch
        from accelerate import PartialState

        # without cpu=True accelerate sees no accelerator and quietly makes a world of one per process
        cpu = not torch.cuda.is_available() or os.environ.get("ACCELERATE_USE_CPU", "").lower() in ("1", "true")
        self._state = PartialState(cpu=cpu, timeout=COLLECTIVE_TIMEOUT)
        if self._state.num_processes != launched_world_size():
            raise RuntimeError(f"accelerate set up {self._state.num_processes} processes, "
                               f"the launcher announced {launched_world_size()}")
        atexit.register(_leave_group)
        self.rank = self._state.process_index
        self.world = self._state.num_processes
        self.is_main = self._state.is_main_process

    def broadcast(self, obj: Any) -> Any:
        """Rank 0's ``obj`` on every rank (any picklable object)."""
        import torch.distributed as dist

        box = [obj]
        dist.broadcast_object_list(box, src=0)
        return box[0]

    def gather(self, obj: Any) -> list[Any]:
        """Every rank's ``obj``, in rank order, on every rank."""
        import torch.distributed as dist

        out: list[Any] = [None] * self.world
        dist.all_gather_object(out, obj)
        return out


def _leave_group() -> None:
    """Tear the process group down before the interpreter does: a rank that exits with gloo's threads still
    running can die of SIGABRT after its work is saved (seen once in five runs here), turning a good run's exit 0
    into a failure the launcher reports."""
    import torch.distributed as dist

    if dist.is_initialized():
        dist.destroy_process_group()


def ranks() -> SingleProcess | TorchRanks:
    """This process's place in the launched world (see the module docstring)."""
    if launched_world_size() <= 1:
        return SingleProcess()
    return TorchRanks()
