"""The output folder has one writer and one config (issue 7, items 5-8).

- two shells on one folder: the second says who holds it and exits 2; a killed holder never blocks the resume;
- the folder's config comes from run_config.json *and* the records, so deleting the former changes nothing;
- a command that fails to start writes nothing, and a folder whose run wrote no episode can be taken over;
- a bad line in samples_a2a.jsonl (``123``, no episode_id, invalid UTF-8) is one warning with its line number,
  once, and that episode is run again; ``score`` reads around it too.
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

from a2a_builders import write_farm_episodes
from helpers import cli_command, read_results, read_samples, run_cli

@pytest.fixture
def ds(tmp_path):
    return write_farm_episodes(tmp_path / "ds", 3)


def _random(ds: Path, out: Path, *extra: str) -> list:
    """The arguments of a ``--model random`` run."""
    return ["run", "--dataset", ds, "--output_path", out, "--model", "random", *extra]


# ---------------------------------------------------------------- item 5: one writer at a time
def _hold_lock(out: Path) -> subprocess.Popen:
    """Another process holding the folder, as a run does (the real lock, in a real second process)."""
    code = ("import sys, time; from pathlib import Path; from taravln_local.outputs.folder_lock import FolderLock\n"
            "with FolderLock(Path(sys.argv[1]), 'run'):\n    print('locked', flush=True); time.sleep(120)\n")
    proc = subprocess.Popen([sys.executable, "-c", code, str(out)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    return proc


def test_a_second_run_on_a_busy_folder_exits_2_naming_the_holder_and_a_killed_holder_blocks_nothing(ds, tmp_path,
                                                                                                  capsys):
    out = tmp_path / "o"
    holder = _hold_lock(out)
    try:
        run_cli(*_random(ds, out), expect=2)
        err = capsys.readouterr().err
        assert f"pid {holder.pid}" in err and "in use by another run" in err
        assert not (out / "samples_a2a.jsonl").exists() and not (out / "run_config.json").exists()
        run_cli("score", "--dataset", ds, "--runs", ds, "--output_path", out, expect=2)
    finally:
        os.kill(holder.pid, signal.SIGKILL)
        holder.wait()
    assert (out / ".taravln.lock").exists()  # the killed holder's file is still there ...
    run_cli(*_random(ds, out))  # ... and does not block
    assert len(read_samples(out)) == 3


@pytest.mark.slow
def test_two_runs_started_together_write_each_episode_once(tmp_path):
    """Without the lock both runs appended every episode of the demo set (22 lines for 12 episodes)."""
    out = tmp_path / "o"
    cmd = cli_command("run", "--dataset", "demo", "--output_path", out, "--model", "random", "--batch_size", "1",
                      "--bertscore", "off")
    procs = [subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    codes = [p.wait(timeout=120) for p in procs]
    assert sorted(codes) in ([0, 0], [0, 2])  # the second waits its turn (finds nothing to do) or is refused
    ids = [r["episode_id"] for r in read_samples(out)]
    assert len(ids) == len(set(ids)) == 12


# ------------------------------------------------ item 6: the records are the folder's identity too
@pytest.mark.parametrize("damage", ["delete", "corrupt"])
def test_a_lost_run_config_does_not_let_another_config_into_the_folder(ds, tmp_path, capsys, damage):
    out = tmp_path / "o"
    run_cli(*_random(ds, out))
    config = out / "run_config.json"
    config.unlink() if damage == "delete" else config.write_text("{not json")
    run_cli(*_random(ds, out, "--seed", "5"), expect=2)
    err = capsys.readouterr().err
    assert "different config" in err and "3 records" in err
    assert len({r["config_hash"] for r in read_samples(out)}) == 1 and len(read_samples(out)) == 3
    run_cli(*_random(ds, out))  # the same config resumes, nothing redone, and the file is written again
    assert len(read_samples(out)) == 3 and json.loads(config.read_text())["config_hash"] == read_samples(out)[0]["config_hash"]


def test_records_of_another_config_are_refused_even_when_run_config_matches(ds, tmp_path, capsys):
    """run_config.json is this config's, yet a line of another config is in the samples file: the refusal says
    so (not that run_config.json is unreadable) and names the records' hash."""
    out = tmp_path / "o"
    run_cli(*_random(ds, out))
    capsys.readouterr()
    stray = {**read_samples(out)[0], "config_hash": "0123456789abcdef"}
    with open(out / "samples_a2a.jsonl", "a", encoding="utf-8") as f:
        f.write(json.dumps(stray) + "\n")
    run_cli(*_random(ds, out), expect=2)
    err = capsys.readouterr().err
    assert "different config (hash 0123456789abcdef != " in err
    assert "its run_config.json matches this config" in err and "1 records" in err
    assert "unreadable" not in err and "missing" not in err and "no readable config" not in err
    assert len(read_samples(out)) == 4


# ------------------------------------------------------- item 7: a failed start claims nothing
def test_a_command_that_fails_to_start_leaves_the_folder_free(ds, tmp_path, capsys):
    out = tmp_path / "o"
    run_cli(*_random(ds, out, "--model_args", "bogus=1"), expect=2)
    assert "unknown model_args" in capsys.readouterr().err
    assert not (out / "run_config.json").exists()
    run_cli(*_random(ds, out, "--seed", "3"))  # the corrected command is not "a different config"


def test_a_folder_whose_run_wrote_no_episode_can_be_taken_over(ds, tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    (out / "run_config.json").write_text(json.dumps({"config_hash": "0123456789abcdef", "config": {"seed": 9}}))
    run_cli(*_random(ds, out))
    assert json.loads((out / "run_config.json").read_text())["config_hash"] == read_samples(out)[0]["config_hash"]


def test_an_output_path_that_is_a_file_is_one_line(ds, tmp_path, capsys):
    target = tmp_path / "afile"
    target.write_text("x")
    run_cli(*_random(ds, target), expect=2)
    run_cli("score", "--dataset", ds, "--runs", ds, "--output_path", target, expect=2)
    err = capsys.readouterr().err
    assert err.count("is a file, not a folder") == 2 and "Traceback" not in err
    assert target.read_text() == "x"


# ------------------------------------------------------------ item 8: one bad line in the samples
@pytest.mark.parametrize("bad", [b"123", b'{"scene": "farm"}', b'{"episode_id": 5}', b"\xff\xfe{]", b"[[[[[[" * 5000])
def test_a_bad_samples_line_is_one_warning_and_its_episode_is_run_again(ds, tmp_path, capsys, bad):
    out = tmp_path / "o"
    run_cli(*_random(ds, out))
    samples = out / "samples_a2a.jsonl"
    lines = samples.read_bytes().splitlines(keepends=True)
    samples.write_bytes(lines[0] + bad + b"\n" + lines[2])  # farm_2's line replaced by garbage
    capsys.readouterr()
    run_cli(*_random(ds, out))
    err = capsys.readouterr().err
    assert err.count(f"{samples}:2: unreadable line skipped") == 1 and "Traceback" not in err
    assert [json.loads(x)["episode_id"] for x in samples.read_bytes().splitlines()[3:]] == ["farm_2"]
    results = read_results(out)
    assert results["n-samples"]["effective"] == 3
    run_cli("score", "--dataset", ds, "--runs", out, "--output_path", tmp_path / "s")
    assert "Traceback" not in capsys.readouterr().err


def test_a_torn_last_line_is_dropped_and_redone(ds, tmp_path):
    out = tmp_path / "o"
    run_cli(*_random(ds, out))
    samples = out / "samples_a2a.jsonl"
    data = samples.read_bytes()
    samples.write_bytes(data[: len(data) - 40])  # a crash mid-write of the last record
    run_cli(*_random(ds, out))
    assert sorted(r["episode_id"] for r in read_samples(out)) == ["farm_1", "farm_2", "farm_3"]


def test_lock_file_names_its_holder(tmp_path):
    from taravln_local.outputs.folder_lock import FolderLock

    with FolderLock(tmp_path / "o", "score"):
        info = json.loads((tmp_path / "o" / ".taravln.lock").read_text())
        assert info["pid"] == os.getpid() and info["command"] == "score" and time.strftime("%Y") in info["started"]
