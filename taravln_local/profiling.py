"""Latency and token accounting per pipeline stage (``translate``, ``stl``, ``decide``).

The runner records one entry per backend batch; :meth:`Profiler.summary` turns them into the
``profile`` block of results.json (README, "Outputs"): calls, batches, tokens, latency percentiles and
throughput per stage, wall time, peak memory, device.

    prof = Profiler()
    with prof.batch("decide") as rec:
        gens = backend.chat(convs, gen_cfg)
        rec.add(gens)
    prof.summary()
"""

from __future__ import annotations

import resource
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Iterator

from taravln_local.stages import STAGES


def _percentile(values: list[float], q: float) -> float | None:
    if not values:
        return None
    ordered = sorted(values)
    k = (len(ordered) - 1) * q
    lo, hi = int(k), min(int(k) + 1, len(ordered) - 1)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (k - lo)


@dataclass
class StageStats:
    calls: int = 0
    batches: int = 0
    prompt_tokens: int = 0
    completion_tokens: int = 0
    prefix_cached_tokens: int = 0  # prompt tokens not prefilled again (hf prefix reuse)
    call_latencies: list[float] = field(default_factory=list)
    batch_seconds: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        lat = self.call_latencies
        return {
            "calls": self.calls,
            "batches": self.batches,
            "prompt_tokens": self.prompt_tokens,
            "completion_tokens": self.completion_tokens,
            "prefix_cached_tokens": self.prefix_cached_tokens,
            "latency_s": {
                "p50": _percentile(lat, 0.5),
                "p95": _percentile(lat, 0.95),
                "mean": sum(lat) / len(lat) if lat else None,
                "total": sum(lat),
            },
            "batch_seconds": self.batch_seconds,
            "tokens_per_s": (self.completion_tokens / self.batch_seconds) if self.batch_seconds > 0 else None,
        }


class _BatchRecord:
    def __init__(self, stats: StageStats):
        self.stats = stats
        self.started = time.perf_counter()
        self.seconds = 0.0

    def add(self, generations: list[Any]) -> None:
        """Count the batch's calls and tokens; a generation without its own latency gets an even share."""
        elapsed = time.perf_counter() - self.started
        share = elapsed / len(generations) if generations else 0.0
        for g in generations:
            self.stats.calls += 1
            self.stats.prompt_tokens += g.prompt_tokens
            self.stats.completion_tokens += g.completion_tokens
            self.stats.prefix_cached_tokens += g.extra.get("prefix_cached_tokens", 0)
            if not g.latency_s:
                g.latency_s = share
            self.stats.call_latencies.append(g.latency_s)


class Profiler:
    def __init__(self) -> None:
        self.stages = {s: StageStats() for s in STAGES}
        self.started = time.perf_counter()

    @contextmanager
    def batch(self, stage: str) -> Iterator[_BatchRecord]:
        stats = self.stages[stage]
        rec = _BatchRecord(stats)
        try:
            yield rec
        finally:
            stats.batches += 1
            rec.seconds = time.perf_counter() - rec.started
            stats.batch_seconds += rec.seconds

    def summary(self) -> dict[str, Any]:
        """The profile block; ``build_results`` adds the authors' decision-call count beside ``decide``."""
        out: dict[str, Any] = {s: st.to_dict() for s, st in self.stages.items()}
        out["wall_s"] = time.perf_counter() - self.started
        out["peak_memory_bytes"] = peak_memory()
        out["device"] = device_name()
        return out


def peak_memory() -> dict[str, int | None]:
    """CPU peak RSS of this process; GPU peak allocation only if torch is already loaded."""
    cpu = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux reports KiB
    gpu = None
    torch = sys.modules.get("torch")
    if torch is not None and torch.cuda.is_available():
        gpu = int(torch.cuda.max_memory_allocated())
    return {"cpu_rss": cpu, "gpu": gpu}


def device_name() -> str:
    torch = sys.modules.get("torch")
    if torch is not None and torch.cuda.is_available():
        return torch.cuda.get_device_name(0)
    return "cpu"
