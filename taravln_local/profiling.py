"""Latency and token accounting per pipeline stage (``translate``, ``stl``, ``decide``; ``repair`` and
``check`` for a run that makes them: ``Profiler(ALL_STAGES)``, so no other run's profile gains a row).

The runner records one entry per backend batch; :meth:`Profiler.summary` turns them into the
``profile`` block of results.json (docs/outputs.md, "profile"): calls, batches, tokens, latency percentiles and
throughput per stage, wall time, peak memory, device.

    prof = Profiler()
    with prof.batch("decide") as rec:
        gens = backend.chat(convs, gen_cfg)
        rec.add(gens)
    prof.summary()

An answer a sweep reused from an earlier variant (``extra["cached"]``, see ``backends/answer_cache.py``) is
not a model call: it is counted as ``cached_calls`` and left out of calls, tokens, latencies and throughput,
and a batch made only of reused answers is not a batch (no wall time is recorded for it).
"""

from __future__ import annotations

import resource
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Iterator

from taravln_local.stages import ALL_STAGES, STAGES


def _percentile(values: list[float], q: float) -> float | None:
    if not values:
        return None
    ordered = sorted(values)
    k = (len(ordered) - 1) * q
    lo, hi = int(k), min(int(k) + 1, len(ordered) - 1)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (k - lo)


def _spread(values: list[float]) -> dict[str, float | None]:
    return {"p50": _percentile(values, 0.5), "p95": _percentile(values, 0.95),
            "mean": sum(values) / len(values) if values else None, "total": sum(values)}


@dataclass
class StageStats:
    calls: int = 0
    batches: int = 0
    prompt_tokens: int = 0
    completion_tokens: int = 0
    prefix_cached_tokens: int = 0  # prompt tokens not prefilled again (hf prefix reuse)
    prefix_built_tokens: int = 0  # tokens prefilled to build new per-episode prefixes (their one-time cost)
    call_latencies: list[float] = field(default_factory=list)
    measured_calls: int = 0  # calls whose latency the backend measured itself (a server request)
    batch_walls: list[float] = field(default_factory=list)
    prefill_s: float = 0.0  # hf: generate() up to the first new token, summed over batches
    decode_s: float = 0.0  # hf: the rest of generate()
    ttft: list[float] = field(default_factory=list)  # hf: time to the first new token, per batch
    cached_calls: int = 0  # answers reused from an earlier variant of a sweep: no model was asked
    # vllm: the engine's own per-request timings (extra["engine_metrics"]), one dict per request
    engine_metrics: list[dict[str, float | None]] = field(default_factory=list)

    @property
    def batch_seconds(self) -> float:
        return sum(self.batch_walls)

    def to_dict(self) -> dict[str, Any]:
        wall = self.batch_seconds
        out = {
            "calls": self.calls,
            "cached_calls": self.cached_calls,
            "batches": self.batches,
            "prompt_tokens": self.prompt_tokens,
            "completion_tokens": self.completion_tokens,
            "prefix_cached_tokens": self.prefix_cached_tokens,
            "prefix_built_tokens": self.prefix_built_tokens,
            # per call: measured by the backend for server requests, else the batch wall shared out
            "latency_s": _spread(self.call_latencies),
            "latency_kind": ("measured" if self.measured_calls == self.calls else
                             "amortized" if self.measured_calls == 0 else "mixed") if self.calls else None,
            "amortized_per_call_s": wall / self.calls if self.calls else None,
            "batch_wall_s": _spread(self.batch_walls),
            "batch_seconds": wall,
            "prefill_s": self.prefill_s if self.ttft else None,
            "decode_s": self.decode_s if self.ttft else None,
            "ttft_s": _spread(self.ttft) if self.ttft else None,
            "tokens_per_s": (self.completion_tokens / wall) if wall > 0 else None,
            "prompt_tokens_per_s": (self.prompt_tokens / wall) if wall > 0 else None,
        }
        if self.engine_metrics:  # only a backend that reports them (vllm) adds the block
            out["engine_metrics"] = engine_summary(self.engine_metrics)
        return out


def engine_summary(requests: list[dict[str, float | None]]) -> dict[str, Any]:
    """The engine's per-request timings pooled: how many requests, then each timing's spread (``ttft_s`` time to
    first token, ``tpot_s`` time per output token, ``queue_s`` waiting for a slot, ``e2e_s`` arrival to last token)."""
    keys = [k for k in ("ttft_s", "tpot_s", "queue_s", "e2e_s") if any(k in r for r in requests)]
    return {"requests": len(requests),
            **{k: _spread([r[k] for r in requests if r.get(k) is not None]) for k in keys}}


class _BatchRecord:
    def __init__(self, stats: StageStats):
        self.stats = stats
        self.started = time.perf_counter()
        self.seconds = 0.0
        self.only_reused = False  # every answer of the batch was reused: no model was asked

    def add(self, generations: list[Any]) -> None:
        """Count the batch's calls and tokens; a generation without its own latency gets an even share.

        hf generations carry their batch's prefill/decode split (``extra["timing"]``, one dict shared by
        the batch's generations), counted once per distinct batch. Reused answers are only counted.
        """
        elapsed = time.perf_counter() - self.started
        fresh = [g for g in generations if not g.extra.get("cached")]
        self.stats.cached_calls += len(generations) - len(fresh)
        self.only_reused = bool(generations) and not fresh
        share = elapsed / len(fresh) if fresh else 0.0
        seen: set[int] = set()
        for g in fresh:
            self.stats.calls += 1
            self.stats.prompt_tokens += g.prompt_tokens
            self.stats.completion_tokens += g.completion_tokens
            self.stats.prefix_cached_tokens += g.extra.get("prefix_cached_tokens", 0)
            if g.latency_s and not g.extra.get("latency_amortized"):
                self.stats.measured_calls += 1
            else:
                g.latency_s = g.latency_s or share
            self.stats.call_latencies.append(g.latency_s)
            if g.extra.get("engine_metrics"):
                self.stats.engine_metrics.append(dict(g.extra["engine_metrics"]))
            timing = g.extra.get("timing")
            if timing is not None and id(timing) not in seen:
                seen.add(id(timing))
                self.stats.prefill_s += timing["prefill_s"]
                self.stats.decode_s += timing["decode_s"]
                self.stats.prefix_built_tokens += timing.get("built_tokens", 0)
                self.stats.ttft.append(timing["prefill_s"])


class Profiler:
    def __init__(self, stages: tuple[str, ...] = STAGES) -> None:
        self.stages = {s: StageStats() for s in stages}
        self.started = time.perf_counter()

    @contextmanager
    def batch(self, stage: str) -> Iterator[_BatchRecord]:
        if stage not in ALL_STAGES:
            raise KeyError(stage)
        stats = self.stages.setdefault(stage, StageStats())  # a stage not listed at the start gets its row on use
        rec = _BatchRecord(stats)
        try:
            yield rec
        finally:
            rec.seconds = time.perf_counter() - rec.started
            if not rec.only_reused:
                stats.batches += 1
                stats.batch_walls.append(rec.seconds)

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
        torch.cuda.synchronize()  # work still queued would not be counted yet
        gpu = int(torch.cuda.max_memory_allocated())
    return {"cpu_rss": cpu, "gpu": gpu}


def device_name() -> str:
    torch = sys.modules.get("torch")
    if torch is not None and torch.cuda.is_available():
        return torch.cuda.get_device_name(torch.cuda.current_device())  # a rank's own GPU under a launcher
    return "cpu"


def add_stats(a: StageStats, b: StageStats) -> StageStats:
    """Two ranks' counts of one stage as one: counts and seconds added, per-call lists joined."""
    return StageStats(**{f: getattr(a, f) + getattr(b, f) for f in StageStats.__dataclass_fields__})


def ranked_summary(ranks: list[tuple[dict[str, StageStats], dict[str, Any]]]) -> dict[str, Any]:
    """The profile of a launched run from each rank's ``(profiler.stages, profiler.summary())``, in rank order.

    Per stage the ranks' calls, tokens, latencies and batch seconds are pooled (so ``latency_s`` percentiles
    are over every call of the run, and ``tokens_per_s`` is one replica's throughput); ``wall_s`` is the
    slowest rank's; ``peak_memory_bytes`` is summed (the ranks run side by side); ``device`` is rank 0's.
    ``world_size`` and ``ranks`` (each rank's own summary, with its ``rank``) say who did what.
    """
    names = [s for s in ALL_STAGES if any(s in stages for stages, _ in ranks)]
    pooled = {s: StageStats() for s in names}
    for stages, _ in ranks:
        for s in names:
            pooled[s] = add_stats(pooled[s], stages.get(s, StageStats()))
    summaries = [summary for _, summary in ranks]
    out: dict[str, Any] = {s: st.to_dict() for s, st in pooled.items()}
    out["wall_s"] = max(x["wall_s"] for x in summaries)
    gpu = [x["peak_memory_bytes"]["gpu"] for x in summaries if x["peak_memory_bytes"]["gpu"] is not None]
    out["peak_memory_bytes"] = {"cpu_rss": sum(x["peak_memory_bytes"]["cpu_rss"] for x in summaries),
                                "gpu": sum(gpu) if gpu else None}
    out["device"] = summaries[0]["device"]
    out["world_size"] = len(ranks)
    out["ranks"] = [{"rank": r, **summary} for r, summary in enumerate(summaries)]
    return out
