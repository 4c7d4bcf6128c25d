"""Out-of-memory backoff for in-process generation: a batch that does not fit is halved and retried.

A long run meets its largest prompts late; a batch that ran out of GPU memory must not end the run. The
batch is answered in chunks of the model's *settled* size: an out-of-memory error (``torch.OutOfMemoryError``,
or a ``RuntimeError`` saying "out of memory" on MPS and older builds) frees what it can and retries the same
conversations at half the size, down to 1. The size it settles on is kept for every later call, so a model
that ran out at 8 starts the next batches at 4 instead of running out at every step. A conversation that
does not fit even alone gets ``Generation.error`` ("out of memory at batch size 1 (...)") with
``error_transient=False`` -- retrying it on resume would only repeat it -- and its episode is aborted with
that reason. Before each retry, ``release`` gives back what the model keeps between calls (the navigator's
per-episode prefixes, ``prefix.py``). Answers produced while a backoff is in effect carry
``extra["oom_batch_size"]`` (the size of the batch they came from: it lands in the records). Greedy answers are the same as without the backoff
(answers do not depend on what else is in the batch, a test checks it); seeded sampling draws per batch,
so a split batch samples differently, as any change of batch size does.

    backoff = OOMBackoff(label="tiny:qwen2", release=prefix_cache.release_rows)
    gens = backoff.answer(conversations, cap=8, generate=lambda chunk: model._chat_chunk(chunk, gen))
    backoff.settled        # 4 after an out-of-memory at 8; None while none happened
"""

from __future__ import annotations

import gc
import logging
from collections.abc import Callable, Sequence
from typing import Any

from taravln_local.backends.base import Generation

log = logging.getLogger(__name__)


#: How other devices say it: MPS and older CUDA builds ("... out of memory"), torch's CPU allocator
#: ("DefaultCPUAllocator: can't allocate memory: you tried to allocate ... bytes").
_OOM_WORDS = ("out of memory", "can't allocate memory")


def is_out_of_memory(exc: BaseException) -> bool:
    """Would a smaller batch help? torch's OutOfMemoryError, Python's MemoryError, or a RuntimeError that
    says so; any other error is a real failure and is raised as before."""
    try:
        import torch

        if isinstance(exc, torch.OutOfMemoryError):  # torch.cuda.OutOfMemoryError is the same class
            return True
    except (ImportError, AttributeError):  # pragma: no cover - torch < 2.5
        pass
    if isinstance(exc, MemoryError):
        return True
    return isinstance(exc, RuntimeError) and any(w in str(exc).lower() for w in _OOM_WORDS)


def free_memory() -> None:
    """Give the failed batch's tensors back: collect what its frames held, then empty the allocator cache."""
    gc.collect()
    try:
        import torch

        if torch.cuda.is_available():
            torch.cuda.empty_cache()
        mps = getattr(torch, "mps", None)
        if mps is not None and getattr(torch.backends, "mps", None) and torch.backends.mps.is_available():
            mps.empty_cache()
    except ImportError:  # pragma: no cover - the hf backend always has torch
        pass


def _first_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split("\n", 1)[0].split())
    return (text[:200] + "\u2026") if len(text) > 200 else text or type(exc).__name__


class OOMBackoff:
    """The batch size one model settled on after running out of memory, and the loop that finds it."""

    def __init__(self, label: str = "hf", release: Callable[[], None] | None = None) -> None:
        self.label = label
        self.release = release  # frees memory the model holds between calls, before a retry
        self.settled: int | None = None  # None: no out-of-memory yet
        self.events = 0  # out-of-memory errors caught

    def answer(self, items: Sequence[Any], cap: int, generate: Callable[[list[Any]], list[Generation]]
               ) -> list[Generation]:
        """``generate`` over ``items`` in chunks of at most ``cap`` (and the settled size); same order."""
        out: list[Generation] = []
        start = 0
        while start < len(items):
            size = min(cap, self.settled or cap, len(items) - start)
            chunk = list(items[start:start + size])
            failure = None
            try:
                gens = generate(chunk)
            except Exception as exc:
                if not is_out_of_memory(exc):
                    raise
                failure = _first_line(exc)
            if failure is not None:
                # Outside the except block: the exception and the frames holding the batch's tensors are gone.
                gens = None
                if self.release is not None:
                    self.release()
                free_memory()
                self.events += 1
                if size > 1:
                    self.settled = (size + 1) // 2
                    log.warning("hf: %s: out of memory at batch size %d; retrying at %d (later batches "
                                "start there)", self.label, size, self.settled)
                    continue
                self.settled = 1
                log.warning("hf: %s: out of memory at batch size 1; the conversation fails", self.label)
                gens = [Generation(text="", error=f"hf: out of memory at batch size 1 ({failure})",
                                   error_transient=False, extra={"batch_size": 1})]
            if self.settled is not None:
                for g in gens:
                    g.extra["oom_batch_size"] = size
            out.extend(gens)
            start += size
        return out
