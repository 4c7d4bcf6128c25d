"""The bench scripts run and count what they claim (their timings are for people, never asserted here)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("transformers")
ROOT = Path(__file__).resolve().parents[1]


def test_decide_batching_makes_the_same_calls_at_every_batch_size(tmp_path):
    out = tmp_path / "d.json"
    proc = subprocess.run([sys.executable, str(ROOT / "bench" / "decide_batching.py"), "--batch_sizes", "1,2",
                           "--episodes", "farm_1,forest_2", "--max_new_tokens", "4", "--out", str(out)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = json.loads(out.read_text())
    assert [r["batch_size"] for r in rows] == [1, 2]
    assert rows[0]["calls"] == rows[1]["calls"] > 0  # early termination off: identical work
    assert rows[0]["batches"] == rows[0]["calls"] and rows[1]["batches"] < rows[0]["batches"]
    assert all(r["prefill_s"] > 0 and r["decode_s"] > 0 for r in rows)
    assert "dec/s" in proc.stdout
