"""``run`` under a launcher (issue 11, item 1): ``torchrun --nproc_per_node 2`` on CPU (gloo) splits the
episodes by rank, rank 0 merges by episode id, and the folder ends exactly as one plain process leaves it.

- two ranks give the records and results of one process (timings aside), and the profile shows both ranks;
- a rank killed part-way (SIGKILL) leaves its part file; the same command as ONE process resumes from every
  part file, by episode id and config hash, and ends with each episode once and the same results;
- a launched run on a busy folder exits non-zero naming the holder and writes nothing;
- part files a killed run left are folded into samples_a2a.jsonl once, without duplicating a line.

torchrun picks a free port itself (``--standalone``: c10d rendezvous on localhost:0), so tests never collide.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from a2a_builders import write_episode, write_farm_episodes
from chat_server import ChatServer
from helpers import read_jsonl, read_results, read_samples
from test_output_folder import _hold_lock
from test_resume_after_kill import scripted_models
from taravln_local.eval.cli import main
from taravln_local.outputs.layout import FolderLayout
from taravln_local.outputs.part_files import fold_part_files

pytest.importorskip("accelerate")
ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "CI": "true", "OMP_NUM_THREADS": "1"}  # torchrun sets 1 per rank too
TINY = ["--model", "hf", "--model_args", "vlm=tiny:qwen2.5-vl,llm=tiny:qwen2,max_pixels=57600",
        "--protocol", "corrected", "--stl_fallback", "single", "--max_new_tokens", "12",
        "--llm_max_new_tokens", "24", "--bertscore", "off", "--episodes",
        "farm_1,greenhouse_2,forest_1,mountain_2,garden_1,village_2"]
#: what differs between two runs of one config even on one machine
TIMING = {"latency_s", "timing", "wall_s", "load_s", "date", "total_evaluation_time_seconds", "profile", "started",
          "output_path"}


def _torchrun(*args: str, nproc: int = 2) -> list[str]:
    return [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", str(nproc),
            "-m", "taravln_local.eval", *args]


def _plain(*args: str) -> list[str]:
    return [sys.executable, "-m", "taravln_local.eval", *args]


def _untimed(x):
    if isinstance(x, dict):
        return {k: _untimed(v) for k, v in x.items() if k not in TIMING}
    if isinstance(x, list):
        return [_untimed(v) for v in x]
    return x


def _by_id(out: Path) -> dict[str, dict]:
    return {r["episode_id"]: _untimed(r) for r in read_samples(out)}


@pytest.mark.slow
def test_two_ranks_give_one_process_records_and_results_and_the_profile_shows_both(tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    plain = subprocess.run(_plain("run", "--dataset", "demo", "--output_path", str(one), *TINY), env=ENV,
                           capture_output=True, text=True, timeout=120)
    assert plain.returncode == 0, plain.stderr[-2000:]
    ranked = subprocess.run(_torchrun("run", "--dataset", "demo", "--output_path", str(two), *TINY), env=ENV,
                            capture_output=True, text=True, timeout=120)
    assert ranked.returncode == 0, ranked.stderr[-3000:]

    ids = [r["episode_id"] for r in read_samples(two)]
    assert sorted(ids) == sorted(TINY[-1].split(",")) and len(ids) == len(set(ids))  # each exactly once
    assert FolderLayout(two).parts() == []  # merged, then removed
    assert _by_id(two) == _by_id(one)  # answers, steps, scores: the same records
    a, b = (read_results(o) for o in (one, two))
    assert _untimed(b) == _untimed(a)  # results, calls, config and its hash (the world size is not in it)
    assert ranked.stdout.count("group ") == 1 and "data parallel: 2 ranks" in ranked.stderr  # rank 0 speaks
    assert ranked.stderr.count("[taravln] data parallel") == 1

    prof = b["profile"]
    assert prof["world_size"] == 2 and [r["rank"] for r in prof["ranks"]] == [0, 1]
    records = read_samples(two)
    assert [r["translate"]["calls"] for r in prof["ranks"]] == [3, 3]  # episodes[r::2] of six
    assert all(r["decide"]["calls"] > 0 for r in prof["ranks"])
    assert prof["decide"]["calls"] == sum(r["decide"]["calls"] for r in prof["ranks"]) \
        == sum(r["n_decision_calls"] for r in records) == a["profile"]["decide"]["calls"]
    assert prof["decide"]["completion_tokens"] == sum(r["decide"]["completion_tokens"] for r in prof["ranks"])
    assert (two / "profile.json").exists() and json.loads((two / "profile.json").read_text())["world_size"] == 2


def _server_cmd(ds: Path, out: Path, base_url: str) -> list[str]:
    return ["run", "--dataset", str(ds), "--output_path", str(out), "--model", "openai",
            "--model_args", f"base_url={base_url},model=test-model,concurrency=2",
            "--bertscore", "off", "--batch_size", "2", "--early_stop", "off"]


@pytest.mark.slow
def test_a_rank_killed_part_way_resumes_as_one_process_with_each_episode_once(tmp_path):
    ds = tmp_path / "ds"
    for k in range(6):
        write_episode(ds, f"farm_{k + 1}", [(0, 0.5, "[WAIT]"), (0.5, 4.0 + k * 0.3, "[FORWARD]"),
                                            (4.0 + k * 0.3, 999, "[STOP]")], subtask_count=2)
    out, clean_out = tmp_path / "killed", tmp_path / "clean"
    with ChatServer(responder=scripted_models, lifetime_s=110) as server:
        proc = subprocess.Popen(_torchrun(*_server_cmd(ds, out, server.base_url)), env=ENV,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        part1 = FolderLayout(out).part(1)
        deadline = time.monotonic() + 90
        while len(read_jsonl(part1, missing_ok=True)) < 1 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.02)
        assert proc.poll() is None, "the run finished before a rank could be killed"
        rank1 = json.loads((out / ".taravln.rank1.lock").read_text())["pid"]  # the rank's own lock names it
        os.kill(rank1, signal.SIGKILL)
        assert proc.wait(timeout=60) != 0  # torchrun ends rank 0 and reports the failure
        left = len(read_jsonl(part1, missing_ok=True)) + len(read_jsonl(FolderLayout(out).part(0), missing_ok=True))
        assert 1 <= left < 6 and not (out / "results.json").exists()

        rerun = subprocess.run(_plain(*_server_cmd(ds, out, server.base_url)), env=ENV, capture_output=True,
                               text=True, timeout=90)  # world size 1 now
        assert rerun.returncode == 0, rerun.stderr[-2000:]
        assert f"resuming: {left} of 6 episodes already done" in rerun.stderr
        clean = subprocess.run(_plain(*_server_cmd(ds, clean_out, server.base_url)), env=ENV,
                               capture_output=True, text=True, timeout=90)
        assert clean.returncode == 0, clean.stderr[-2000:]

    resumed = read_samples(out)
    assert sorted(r["episode_id"] for r in resumed) == sorted(f"farm_{k + 1}" for k in range(6))  # once each
    assert FolderLayout(out).parts() == []
    uninterrupted = _by_id(clean_out)
    assert {r["episode_id"]: _untimed(r) for r in resumed} == uninterrupted
    a, b = (read_results(o) for o in (out, clean_out))
    assert _untimed(a) == _untimed(b)  # results, counts, config and its hash


@pytest.mark.slow
def test_a_launched_run_on_a_busy_folder_fails_naming_the_holder_and_writes_nothing(tmp_path):
    ds = write_farm_episodes(tmp_path / "ds", 4)
    out = tmp_path / "o"
    holder = _hold_lock(out)
    try:
        proc = subprocess.run(_torchrun("run", "--dataset", str(ds), "--output_path", str(out), "--model", "random"),
                              env=ENV, capture_output=True, text=True, timeout=90)
    finally:
        os.kill(holder.pid, signal.SIGKILL)
        holder.wait()
    assert proc.returncode != 0
    assert f"in use by another run (pid {holder.pid}" in proc.stderr
    # every rank ends with the one-line error (torchrun then prints its own report), none hangs or crashes
    assert proc.stderr.count("error: ") == 2 and "[rank0]: Traceback" not in proc.stderr \
        and "[rank1]: Traceback" not in proc.stderr
    assert sorted(p.name for p in out.iterdir()) == [".taravln.lock", ".taravln.rank1.lock"]


# ------------------------------------------- part files a killed launched run left, read by one process
def _split_into_parts(out: Path) -> list[str]:
    """Turn a finished one-process folder into what a killed 2-rank run leaves: 2 records merged, the rest in
    part files (one cut mid-line, as a SIGKILL mid-write leaves it), no results."""
    lines = (out / "samples_a2a.jsonl").read_text().splitlines(keepends=True)
    (out / "samples_a2a.jsonl").write_text("".join(lines[:2]))
    FolderLayout(out).part(0).write_text(lines[2])
    FolderLayout(out).part(1).write_text(lines[3] + lines[4][:40])  # the 5th record was being written
    (out / "results.json").unlink()
    return [json.loads(l)["episode_id"] for l in lines]


def test_one_process_resumes_from_part_files_and_merges_each_episode_once(tmp_path, capsys):
    ds = write_farm_episodes(tmp_path / "ds", 6)
    out = tmp_path / "o"
    assert main(["run", "--dataset", str(ds), "--output_path", str(out), "--model", "random"]) == 0
    before = _by_id(out)
    ids = _split_into_parts(out)
    capsys.readouterr()
    assert main(["run", "--dataset", str(ds), "--output_path", str(out), "--model", "random"]) == 0
    assert "resuming: 4 of 6 episodes already done" in capsys.readouterr().err  # samples + both parts, cut line dropped
    after = read_samples(out)
    assert [r["episode_id"] for r in after[:4]] == ids[:4]  # merged first, in order; the re-run ones after
    assert sorted(r["episode_id"] for r in after) == sorted(ids)
    assert _by_id(out) == before and FolderLayout(out).parts() == []


def test_a_fold_cut_short_before_removing_the_parts_duplicates_nothing(tmp_path):
    ds = write_farm_episodes(tmp_path / "ds", 3)
    out = tmp_path / "o"
    assert main(["run", "--dataset", str(ds), "--output_path", str(out), "--model", "random"]) == 0
    lines = (out / "samples_a2a.jsonl").read_text().splitlines(keepends=True)
    FolderLayout(out).part(0).write_text(lines[0] + lines[2])  # already merged, then the fold died before unlinking
    assert fold_part_files(out) == 0
    assert (out / "samples_a2a.jsonl").read_text().splitlines(keepends=True) == lines
    assert FolderLayout(out).parts() == []


def test_resume_off_discards_part_files_too(tmp_path):
    ds = write_farm_episodes(tmp_path / "ds", 3)
    out = tmp_path / "o"
    assert main(["run", "--dataset", str(ds), "--output_path", str(out), "--model", "random"]) == 0
    FolderLayout(out).part(1).write_text((out / "samples_a2a.jsonl").read_text().splitlines(keepends=True)[0])
    assert main(["run", "--dataset", str(ds), "--output_path", str(out), "--model", "random",
                 "--resume", "off"]) == 0
    assert len(read_samples(out)) == 3 and FolderLayout(out).parts() == []
