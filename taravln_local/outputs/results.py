"""``OUT/results.json`` (lm-eval-like) and ``OUT/profile.json``: the run's summary, from its records.

Built from the per-episode records only, so ``score`` (recomputing from a JSONL or the authors'
layout) and ``run`` produce the same file shape.
"""

from __future__ import annotations

import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import taravln_local
from taravln_local.actions import ACTIONS
from taravln_local.outputs.atomic_file import write_atomically
from taravln_local.protocol.aggregate import aggregate
from taravln_local.record import EpisodeRecord
from taravln_local.stages import DECIDE, STL, TRANSLATE
from taravln_local.text_safety import dumps


def versions() -> dict[str, Any]:
    """Package versions without importing heavy libraries that the run did not already load."""
    from importlib import metadata

    out: dict[str, Any] = {"taravln_local": taravln_local.__version__, "python": sys.version.split()[0]}
    for dist in ("torch", "transformers", "accelerate", "bitsandbytes", "bert-score", "httpx", "pillow"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    try:
        repo = Path(__file__).resolve().parents[2]
        out["git_hash"] = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True,
                                         text=True, timeout=5).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        out["git_hash"] = None
    return out


def call_totals(records: list[EpisodeRecord]) -> dict[str, Any]:
    """Decision calls made, and what the authors' loop would have made for the same scored episodes.

    ``n_decision_calls_upstream`` is exact (None when early termination hid how many the authors' loop
    would have made); ``n_decision_calls_upstream_range`` always bounds it: ``[at least, at most]``.
    """
    ok = [r for r in records if r.ok]
    ranges = []
    for r in ok:
        if r.n_decision_calls_upstream_range is not None:
            ranges.append(r.n_decision_calls_upstream_range)
        else:  # a record of the authors' layout, or an older file: the calls made are the loop's
            n = r.n_decision_calls_upstream if r.n_decision_calls_upstream is not None else r.n_decision_calls
            ranges.append([n, n])
    lo, hi = sum(x[0] for x in ranges), sum(x[1] for x in ranges)
    return {
        "n_decision_calls": sum(r.n_decision_calls for r in records),
        "n_decision_calls_ok": sum(r.n_decision_calls for r in ok),
        "n_decision_calls_upstream": lo if lo == hi else None,
        "n_decision_calls_upstream_range": [lo, hi],
        "n_answers_cut_at_token_limit": answers_cut(records),
        "parse_failures": parse_failures(records),
        "n_translator_parse_failures": sum(1 for r in records if r.translator_parsed is False),
        "n_stl_fallbacks": sum(1 for r in records if r.stl_fallback_used),
    }


def answers_cut(records: list[EpisodeRecord]) -> dict[str, int]:
    """Answers that ran into ``max_new_tokens`` (finish_reason "length"), per stage."""
    def cut(facts: dict[str, Any] | None) -> bool:
        return bool(facts) and facts.get("finish_reason") == "length"

    return {TRANSLATE: sum(cut(r.translator_generation) for r in records),
            STL: sum(cut(r.stl_generation) for r in records),
            DECIDE: sum(cut(s.generation) for r in records for s in r.steps)}


def parse_failures(records: list[EpisodeRecord]) -> dict[str, int]:
    """Answers the parsers could not use, per stage: a translation without <after_instruction>, a
    subtask list without a usable list, a decision without one of the four actions or without a state."""
    return {TRANSLATE: sum(1 for r in records if r.translator_parsed is False),
            STL: sum(1 for r in records if r.stl_parsed is False),
            DECIDE: sum(1 for r in records for s in r.steps if s.action not in ACTIONS or s.state is None)}


def build_results(records: list[EpisodeRecord], *, config: dict[str, Any], prompt_hashes: dict[str, str],
                  profile: dict[str, Any] | None, started: float, complexity: str, limit: int | None = None,
                  backends: dict[str, Any] | None = None, bertscore: dict[str, Any] | None = None,
                  n_selected: int | None = None, n_in_dataset: int | None = None) -> dict[str, Any]:
    """``config`` is the whole config block (with ``hash``, ``command`` and ``dataset_path``)."""
    agg = aggregate(records, complexity)
    aborted = [r for r in records if not r.ok]
    totals = call_totals(records)
    if profile is not None:
        profile["decide"]["n_decision_calls_upstream"] = totals["n_decision_calls_upstream"]
        profile["decide"]["n_decision_calls_upstream_range"] = totals["n_decision_calls_upstream_range"]
    return {
        "results": agg["results"],
        "complexity_source": agg["complexity_source"],
        "unsplit": agg["unsplit"],
        "n-samples": {
            "original": n_in_dataset if n_in_dataset is not None else len(records),
            "selected": n_selected if n_selected is not None else len(records),
            "effective": len(records) - len(aborted),
            "aborted": len(aborted),
            "internal_errors": sum(1 for r in aborted if r.abort_internal),
            "limit": limit,
        },
        "aborted": [{"episode_id": r.episode_id, "reason": r.abort_reason, "stage": r.abort_stage,
                     "upstream_exception": r.upstream_exception,
                     "kind": "internal" if r.abort_internal else "transient" if r.abort_transient else "outcome"}
                    for r in aborted],
        "calls": totals,
        "config": config,
        "backends": backends,
        "bertscore": bertscore,
        "prompt_hashes": prompt_hashes,
        "versions": versions(),
        "profile": profile,
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "total_evaluation_time_seconds": round(time.time() - started, 3),
    }


def write_json(path: Path, data: Any) -> None:
    """``data`` as indented JSON at ``path``, written beside it and renamed into place (atomic)."""
    write_atomically(path, dumps(data, indent=2, default=str))


def write_results(out: Path, results: dict[str, Any]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "results.json", results)
    if results.get("profile") is not None:
        write_json(out / "profile.json", results["profile"])
