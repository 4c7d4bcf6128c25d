"""A run killed with SIGKILL part-way and started again with the same command finishes every episode
exactly once, with the same results as an uninterrupted run.

The models are a real HTTP chat-completions server on loopback (tests/chat_server.py) that answers slowly
enough (30 ms a request) for the kill to land mid-run; the run itself is a subprocess of the real CLI.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from a2a_builders import write_episode
from chat_server import ChatServer, Reply
from helpers import read_jsonl, read_results, read_samples

STL = ('<subtask_list>[{"step": 1, "subtask": "walk to the barrel", "start_condition": "always", '
       '"end_condition": "barrel is close"}, {"step": 2, "subtask": "stop", "start_condition": "barrel is close", '
       '"end_condition": "barrel fills the view"}]</subtask_list>')


def scripted_models(body: dict) -> Reply:
    """Translator, STL and navigator answers chosen from the user turn, deterministic per request."""
    content = body["messages"][-1]["content"]
    text = content if isinstance(content, str) else " ".join(p.get("text", "") for p in content if p.get("type") == "text")
    if "<before_instruction>" in text:
        return Reply.ok("<thought>drop filler</thought><after_instruction>Walk to the barrel and stop.</after_instruction>", 0.03)
    if "<instruction>" in text:
        return Reply.ok(STL, 0.03)
    state = "Subtask NO.1 changes from pending to doing" if '"state": "pending"' in text.split("},")[0] else \
        "Subtask NO.1 keeps state of doing"
    return Reply.ok(f"<thought>go</thought><action> [FORWARD] </action><state> {state} </state>", 0.03)


def _cmd(ds: Path, out: Path, base_url: str) -> list[str]:
    return [sys.executable, "-m", "taravln_local.eval", "run", "--dataset", str(ds), "--output_path", str(out),
            "--model", "openai", "--model_args", f"base_url={base_url},model=test-model,concurrency=2",
            "--bertscore", "off", "--batch_size", "2", "--early_stop", "off"]


@pytest.mark.slow
def test_sigkill_then_resume_gives_each_episode_once_and_same_results(tmp_path):
    ds = tmp_path / "ds"
    for k in range(8):
        write_episode(ds, f"farm_{k + 1}", [(0, 0.5, "[WAIT]"), (0.5, 4.0 + k * 0.3, "[FORWARD]"),
                                            (4.0 + k * 0.3, 999, "[STOP]")], subtask_count=2)
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "CI": "true"}
    with ChatServer(responder=scripted_models, lifetime_s=110) as server:
        killed_out = tmp_path / "killed"
        proc = subprocess.Popen(_cmd(ds, killed_out, server.base_url), env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        samples = killed_out / "samples_a2a.jsonl"
        deadline = time.monotonic() + 90
        while len(read_jsonl(samples, missing_ok=True)) < 2 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.02)
        assert proc.poll() is None, "the run finished before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        done_before = len(read_jsonl(samples, missing_ok=True))
        assert 2 <= done_before < 8

        rerun = subprocess.run(_cmd(ds, killed_out, server.base_url), env=env, capture_output=True, text=True,
                               timeout=90)
        assert rerun.returncode == 0, rerun.stderr
        assert f"resuming: {done_before} of 8 episodes already done" in rerun.stderr

        clean_out = tmp_path / "clean"
        clean = subprocess.run(_cmd(ds, clean_out, server.base_url), env=env, capture_output=True, text=True,
                               timeout=90)
        assert clean.returncode == 0, clean.stderr

    resumed = read_jsonl(samples)
    assert sorted(r["episode_id"] for r in resumed) == [f"farm_{k + 1}" for k in range(8)]  # each exactly once
    uninterrupted = {r["episode_id"]: r for r in read_samples(clean_out)}
    for r in resumed:
        u = uninterrupted[r["episode_id"]]
        assert (r["status"], r["type"], r["stop_t"], r["SR"], r["NE"], r["ISR"]) == \
               (u["status"], u["type"], u["stop_t"], u["SR"], u["NE"], u["ISR"])
        assert [s["action"] for s in r["steps"]] == [s["action"] for s in u["steps"]]
    a = read_results(killed_out)["results"]
    b = read_results(clean_out)["results"]
    assert a == b
