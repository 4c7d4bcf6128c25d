"""The engine's own timings of one request, from ``RequestOutput.metrics`` (vLLM's ``RequestStateStats``).

vLLM timestamps every request inside the engine: when it arrived, was queued, was first scheduled, produced its
first and its last token. Those say what a batch's wall time cannot: how long a request waited for a slot
(``queue_s``), its time to first token (``ttft_s``, from arrival: queueing and prefill), its time per output
token after the first (``tpot_s``) and its own latency (``e2e_s``). They exist only when the engine keeps
stats (``LLM(disable_log_stats=False)``, which :mod:`.engine_options` sets); without them this gives None and
the batch's wall is shared out instead, as for ``hf``.

    facts = request_timings(output.metrics)
    facts["ttft_s"], facts["tpot_s"], facts["queue_s"], facts["e2e_s"]

The profile pools them per stage (``profiling.py``: ``engine_metrics``).
"""

from __future__ import annotations

from typing import Any

#: the per-request timings, in the order the profile lists them
TIMINGS = ("ttft_s", "tpot_s", "queue_s", "e2e_s")


def request_timings(stats: Any) -> dict[str, float | None] | None:
    """``{ttft_s, tpot_s, queue_s, e2e_s}`` of one request; None when the engine kept no stats for it."""
    if stats is None or not getattr(stats, "first_token_ts", 0.0):
        return None
    tokens = int(getattr(stats, "num_generation_tokens", 0) or 0)
    decode = max(0.0, stats.last_token_ts - stats.first_token_ts)
    ttft = float(stats.first_token_latency)
    return {
        "ttft_s": ttft,
        "tpot_s": decode / (tokens - 1) if tokens > 1 else None,
        "queue_s": max(0.0, stats.scheduled_ts - stats.queued_ts) if stats.scheduled_ts else None,
        "e2e_s": ttft + decode,
    }
