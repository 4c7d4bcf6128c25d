"""Which rank this process is, and the few collectives ``run`` needs to share work across ranks.

The launchers people already use (``accelerate launch``, ``torchrun``, ``srun torchrun`` under SLURM, MPI)
all start one process per rank and say so in the environment; ``accelerate.PartialState`` reads it and
sets up ``torch.distributed`` (NCCL on CUDA, gloo on CPU). ``run`` then gives rank r
``todo[r::world]`` of one list that rank 0 made and broadcast, and rank 0 merges by episode id
(``commands/run_command.py``, ``outputs/part_files.py``).

A plain process (no launcher, or a world of one) never imports torch here: :func:`ranks` returns
:class:`SingleProcess`, whose collectives are the identity, so the one-process path is unchanged and
``run`` never asks how many ranks there are -- it only calls the collectives:

    r = ranks(shared=(UsageError,))    # SingleProcess() or TorchRanks(PartialState)
    todo = r.on_main(make_todo)        # run on rank 0; its value (or its UsageError) on every rank
    backend = r.on_every(load, undo=close)  # on every rank; one rank's UsageError ends them all
    share = r.share(todo, n_selected)  # this rank's slice, and what its progress bar counts
    profile = r.pooled_profile(profiler)    # the barrier: one profile of the whole run
    payloads = r.gather(my_profile)    # [rank 0's, rank 1's, ...] on every rank
"""

from __future__ import annotations

import atexit
import logging
import os
import sys
from dataclasses import dataclass
from datetime import timedelta
from typing import Any, Callable, TypeVar

from taravln_local.profiling import Profiler, ranked_summary

log = logging.getLogger(__name__)
T = TypeVar("T")
#: the exceptions a step may raise that every rank re-raises (one line of text each, see ``on_main``)
Shared = tuple[type[Exception], ...]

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


@dataclass(frozen=True)
class Share:
    """One rank's part of a run's to-do list, and what its progress bar counts (to ``total``, from ``already``)."""

    mine: list[str]
    total: int
    already: int


class SingleProcess:
    """World of one: the collectives return what they are given, and a step just runs."""

    rank, world, is_main = 0, 1, True

    def __init__(self, shared: Shared = ()):
        self.shared = shared

    def broadcast(self, obj: Any) -> Any:
        return obj

    def gather(self, obj: Any) -> list[Any]:
        return [obj]

    def on_main(self, step: Callable[..., T], *args: Any) -> T:
        return step(*args)

    def on_every(self, step: Callable[..., T], *args: Any, undo: Callable[[T], None] | None = None) -> T:
        return step(*args)

    def share(self, todo: list[str], n_selected: int) -> Share:
        """All of it; the bar counts every selected episode, those done before this run included."""
        return Share(list(todo), n_selected, n_selected - len(todo))

    def pooled_profile(self, profiler: Profiler) -> dict[str, Any]:
        return profiler.summary()


class TorchRanks:
    """Several ranks, through ``accelerate.PartialState`` (which initialises the process group).

    ``shared``: the exceptions :meth:`on_main` / :meth:`on_every` pass from the rank that raised one to every
    rank (as type name and message); any other exception stays on its rank, and the launcher ends the rest."""

    def __init__(self, shared: Shared = ()) -> None:
        self.shared = shared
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

    def on_main(self, step: Callable[..., T], *args: Any) -> T:
        """``step(*args)`` on rank 0; its value -- or the shared error it raised -- on every rank."""
        outcome: Any = None
        if self.is_main:
            try:
                outcome = ("ok", step(*args))
            except self.shared as exc:
                outcome = ("error", (type(exc).__name__, str(exc)))
        kind, value = self.broadcast(outcome)
        if kind == "error":
            self._raise(value)
        return value

    def on_every(self, step: Callable[..., T], *args: Any, undo: Callable[[T], None] | None = None) -> T:
        """``step(*args)`` on every rank; when it raised a shared error on any rank, every rank raises the
        first (in rank order), after ``undo(value)`` where its own step had succeeded."""
        value, error = None, None
        try:
            value = step(*args)
        except self.shared as exc:
            error = (type(exc).__name__, str(exc))
        errors = [e for e in self.gather(error) if e is not None]
        if errors:
            if error is None and undo is not None:
                undo(value)
            self._raise(errors[0])
        return value

    def _raise(self, error: tuple[str, str]) -> None:
        kind, text = error
        raise {e.__name__: e for e in self.shared}[kind](text)

    def share(self, todo: list[str], n_selected: int) -> Share:
        """``todo[rank::world]``; the bar counts this rank's episodes (rank 0's is the one shown)."""
        mine = todo[self.rank::self.world]
        log.info("data parallel: %d ranks share %d episodes; the progress bar shows rank 0's %d",
                 self.world, len(todo), len(mine))
        return Share(mine, len(mine), 0)

    def pooled_profile(self, profiler: Profiler) -> dict[str, Any]:
        """Every rank's profile pooled (``profiling.ranked_summary``); also the barrier after which every
        rank's records are in its part file."""
        return ranked_summary(self.gather((profiler.stages, profiler.summary())))


def _leave_group() -> None:
    """Tear the process group down before the interpreter does: a rank that exits with gloo's threads still
    running can die of SIGABRT after its work is saved (seen once in five runs here), turning a good run's exit 0
    into a failure the launcher reports."""
    import torch.distributed as dist

    if dist.is_initialized():
        dist.destroy_process_group()


def leave(code: int) -> int:
    """The exit of a command: ``code`` as it is for a plain process. A launched rank whose command has returned
    (every record fsync'd, every file renamed into place) leaves the group and ends at once with ``os._exit``:
    even with the group torn down, the interpreter's own teardown still aborted a finished rank now and then
    (``terminate called without an active exception`` from a C++ thread at exit, SIGABRT), which the launcher
    reports as a failed run."""
    if launched_world_size() <= 1:
        return code
    _leave_group()
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed or broken stream: nothing more can reach it
            pass
    os._exit(code)


#: a run's world, one process or several ranks (both offer the same collectives)
World = SingleProcess | TorchRanks


def ranks(shared: Shared = ()) -> World:
    """This process's place in the launched world (see the module docstring); ``shared``: the exceptions a
    step on one rank passes to every rank."""
    if launched_world_size() <= 1:
        return SingleProcess(shared)
    return TorchRanks(shared)
