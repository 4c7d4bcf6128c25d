"""The bench scripts run and count what they claim (their timings are for people, never asserted here)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from helpers import run_script

pytest.importorskip("transformers")
pytestmark = pytest.mark.slow  # each test runs a bench script as its own process (10-60 s)
BENCH = Path(__file__).resolve().parents[1] / "bench"


def test_decide_batching_makes_the_same_calls_at_every_batch_size(tmp_path):
    out = tmp_path / "d.json"
    proc = run_script(BENCH / "decide_batching.py", "--batch_sizes", "1,2", "--episodes", "farm_1,forest_2",
                      "--max_new_tokens", "4", "--out", out)
    rows = json.loads(out.read_text())
    assert [r["batch_size"] for r in rows] == [1, 2]
    assert rows[0]["calls"] == rows[1]["calls"] > 0  # early termination off: identical work
    assert rows[0]["batches"] == rows[0]["calls"] and rows[1]["batches"] < rows[0]["batches"]
    assert all(r["prefill_s"] > 0 and r["decode_s"] > 0 for r in rows)
    assert "dec/s" in proc.out


def test_early_termination_keeps_metrics_and_a_resumed_run_calls_nothing(tmp_path):
    out = tmp_path / "e.json"
    run_script(BENCH / "early_termination.py", "--generated", "18", "--out", str(out))
    rows = {r["set"]: r for r in json.loads(out.read_text())}
    for r in rows.values():
        assert r["metrics_identical"] is True and r["resumed_run_model_calls"] == 0
        assert r["authors_calls"] == r["calls_early_stop_off"] >= r["calls_early_stop_on"]
        lo, hi = r["upstream_range_with_early_stop"]
        assert lo <= r["authors_calls"] <= hi
    assert rows["demo"]["episodes"] == 12 and rows["generated"]["episodes"] == 18


def test_ceiling_and_translation_batch_run(tmp_path):
    proc = run_script(BENCH / "ceiling.py", "--n", "256", "--out", str(tmp_path / "c.json"))
    assert json.loads((tmp_path / "c.json").read_text())["ceiling_flops"] > 0 and "GFLOP/s" in proc.out
    run_script(BENCH / "translation_batch.py", "--llm", "tiny:qwen2", "--batch_sizes", "1,4", "--instructions", "4",
               "--new_tokens", "4", "--out", str(tmp_path / "t.json"))
    rows = json.loads((tmp_path / "t.json").read_text())["rows"]
    assert [r["batch_size"] for r in rows] == [1, 4] and all(r["instructions"] == 4 for r in rows)


def test_gpu_benchmark_runs_in_smoke_mode(tmp_path):
    """The real-architecture GPU benchmark, with shrunken configs on the CPU: same code path, seconds."""
    proc = run_script(BENCH / "gpu.py", "--smoke", "--out", str(tmp_path / "g.json"))
    report = json.loads((tmp_path / "g.json").read_text())
    assert {(r["batch"], r["prefix_reuse"]) for r in report["decide"]} == {(1, False), (1, True), (8, False), (8, True)}
    assert report["a2a_projection_minutes"] > 0
    # each row prefix was built once (batch 8 starts with batch 1's row), then hit: only frames were prefilled
    assert report["decide_prefix_cache"]["row_misses"] == 8 and report["decide_prefix_cache"]["row_hits"] > 0
    assert {(r["batch"], r["prefix_reuse"]) for r in report["translate"]} == {(1, False), (1, True), (8, False), (8, True)}
    assert report["decide"][0]["image_tokens"] == 299 and not report["skipped"]
    assert "full A2A" in proc.out


def test_the_gpu_benchmarks_vllm_row_says_it_skipped_where_vllm_does_not_import(tmp_path):
    if importlib.util.find_spec("vllm") is not None:
        pytest.skip("vLLM imports here: its row runs on a GPU (bench/gpu_vllm.py --smoke checks it on the CPU build)")
    proc = run_script(BENCH / "gpu_vllm.py", "--out", str(tmp_path / "v.json"))
    report = json.loads((tmp_path / "v.json").read_text())
    assert report["decide"] == [] and len(report["skipped"]) == 1
    assert report["skipped"][0].startswith("vLLM row: vllm is not importable by ")
    assert "skipped: vLLM row" in proc.out
