"""CLI contract: exit codes, one-line errors, resume refusal, results.json shape, export <-> score round trip."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from a2a_builders import write_episode
from helpers import read_results, read_samples, run_cli, samples_by_id

LABELS = [(0, 1.1, "[WAIT]"), (1.1, 6.0, "[FORWARD]"), (6.0, 999, "[STOP]")]


@pytest.fixture()
def dataset(tmp_path):
    ds = tmp_path / "ds"
    write_episode(ds, "farm_1", LABELS, subtask_count=2)
    write_episode(ds, "farm_2", [(0, 0.5, "[WAIT]"), (0.5, 4.4, "[FORWARD]"), (4.4, 7.3, "[RIGHT ROTATE]"),
                                 (7.3, 999, "[STOP]")], length=6.2, subtask_count=3)
    write_episode(ds, "mountain_1", [(0, 0.5, "[WAIT]"), (0.5, 8.0, "[FORWARD]"), (8.0, 999, "[STOP]")],
                  subtask_count=2)
    return ds


def test_random_and_fixed_baselines_write_the_contract_files(dataset, tmp_path, capsys):
    out = tmp_path / "rand"
    run_cli("run", "--dataset", dataset, "--output_path", out, "--model", "random")
    table = capsys.readouterr().out
    assert "all" in table and "SR" in table and "farm" in table
    lines = read_samples(out)
    assert len(lines) == 3
    rec = lines[0]
    for key in ("episode_id", "scene", "status", "abort_reason", "type", "stop_t", "SR", "NE", "ISR",
                "n_decision_calls", "before_instruction", "after_instruction", "bertscore_f1", "subtask_count", "steps"):
        assert key in rec
    assert set(rec["steps"][0]) >= {"time", "action", "judge", "state", "latency_s"}
    assert rec["after_instruction"] is None and rec["bertscore_f1"] is None  # a policy: no translator
    res = read_results(out)
    assert set(res["results"]) >= {"all", "farm", "mountain", "low", "high"}
    assert res["n-samples"] == {"original": 3, "selected": 3, "effective": 3, "aborted": 0, "internal_errors": 0,
                                 "limit": None}
    assert res["config"]["dataset_path"] == str(dataset.resolve()) and len(res["config"]["hash"]) == 16
    assert res["complexity_source"] == "label"
    assert res["results"]["low"]["n"] == 2 and res["results"]["high"]["n"] == 1
    for key in ("prompt_hashes", "versions", "profile", "date", "total_evaluation_time_seconds"):
        assert key in res
    assert res["profile"]["decide"]["calls"] == sum(l["n_decision_calls"] for l in lines)
    assert json.loads((out / "profile.json").read_text())["decide"]["calls"] == res["profile"]["decide"]["calls"]

    # Fixed: always [FORWARD]; farm_1 follows the labels and never stops -> no_stop, NE int 0 (Q3)
    out2 = tmp_path / "fixed"
    run_cli("run", "--dataset", dataset, "--output_path", out2, "--model", "fixed",
            "--early_stop", "off")
    recs = samples_by_id(out2)
    assert all(s["action"] == "[FORWARD]" for s in recs["farm_1"]["steps"])
    assert (recs["farm_1"]["type"], recs["farm_1"]["SR"], recs["farm_1"]["NE"], recs["farm_1"]["stop_t"]) == \
           ("no_stop", 0, 0, 6.0)
    assert recs["farm_1"]["n_decision_calls"] == 35  # 0'0 .. 6'8


def test_random_is_seeded_per_episode_not_per_batch(dataset, tmp_path):
    outs = []
    for bs in ("1", "3"):
        out = tmp_path / f"b{bs}"
        run_cli("run", "--dataset", str(dataset), "--output_path", str(out), "--model", "random",
                "--seed", "5", "--batch_size", bs, "--early_stop", "off")
        outs.append({r["episode_id"]: [s["action"] for s in r["steps"]] for r in read_samples(out)})
    assert outs[0] == outs[1]
    assert len({a for acts in outs[0].values() for a in acts}) == 4


def test_usage_errors_are_one_line_and_exit_2(dataset, tmp_path, capsys):
    cases = [
        ("run", "--dataset", str(tmp_path / "nope"), "--output_path", str(tmp_path / "o"), "--model", "random"),
        ("run", "--dataset", str(dataset), "--output_path", str(tmp_path / "o"), "--model", "replay",
         "--model_args", f"responses={tmp_path / 'missing.json'}"),
        ("run", "--dataset", str(dataset), "--output_path", str(tmp_path / "o"), "--model", "random",
         "--principles", "IR,XX"),
        ("run", "--dataset", str(dataset), "--output_path", str(tmp_path / "o"), "--model", "random",
         "--episodes", "farm_9"),
        ("run", "--dataset", str(dataset), "--output_path", str(tmp_path / "o"), "--model", "random",
         "--model_args", "seed"),
    ]
    for args in cases:
        capsys.readouterr()
        run_cli(*args, expect=2)
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: "), err


def test_malformed_responses_file_is_one_clear_line(dataset, tmp_path, capsys):
    bad = tmp_path / "r.json"
    bad.write_text("{not json")
    run_cli("run", "--dataset", dataset, "--output_path", tmp_path / "o", "--model", "replay",
            "--model_args", f"responses={bad}", expect=2)
    err = capsys.readouterr().err
    assert "r.json" in err and "not readable JSON" in err


def test_resume_refuses_a_different_config(dataset, tmp_path, capsys):
    out = str(tmp_path / "o")
    run_cli("run", "--dataset", dataset, "--output_path", out, "--model", "random")
    run_cli("run", "--dataset", dataset, "--output_path", out, "--model", "random",
            "--protocol", "corrected", expect=2)
    assert "different config" in capsys.readouterr().err
    # same config, bigger batch: allowed, nothing re-run
    before = (tmp_path / "o" / "samples_a2a.jsonl").read_text()
    run_cli("run", "--dataset", dataset, "--output_path", out, "--model", "random", "--batch_size", "2")
    assert (tmp_path / "o" / "samples_a2a.jsonl").read_text() == before
    # --resume off starts over
    run_cli("run", "--dataset", dataset, "--output_path", out, "--model", "random",
            "--protocol", "corrected", "--resume", "off")


def test_limit_is_loud_and_recorded(dataset, tmp_path, capsys):
    run_cli("run", "--dataset", dataset, "--output_path", tmp_path / "o", "--model", "random",
            "--limit", "1")
    captured = capsys.readouterr()
    assert "WARNING: --limit 1" in captured.err and "LIMITED to 1" in captured.out
    res = read_results(tmp_path / "o")
    assert res["n-samples"]["limit"] == 1 and res["n-samples"]["effective"] == 1


def test_export_upstream_then_score_round_trips(dataset, tmp_path):
    out = tmp_path / "o"
    run_cli("run", "--dataset", dataset, "--output_path", out, "--model", "random",
            "--export_upstream", "--early_stop", "off")
    exp = out / "runs" / "taravln_local"
    assert sorted(p.name for p in exp.iterdir()) == ["farm_1", "farm_2", "mountain_1"]
    ev = json.loads((exp / "farm_1" / "evaluate.json").read_text())
    assert set(ev) == {"exp", "episode_id", "SR", "NE", "ISR", "stop_t", "type", "path_length", "label_stop_time"}
    predict = json.loads((exp / "farm_1" / "predict.json").read_text())
    assert set(predict[0]) == {"time", "action", "thought", "state", "judge"}
    run_cli("score", "--dataset", dataset, "--runs", exp, "--output_path", tmp_path / "s")
    a = read_results(out)["results"]
    b = read_results(tmp_path / "s")["results"]
    assert a == b
    # and scoring our own JSONL folder gives the same numbers too
    run_cli("score", "--dataset", dataset, "--runs", out, "--output_path", tmp_path / "s2")
    assert read_results(tmp_path / "s2")["results"] == a


def test_score_reports_corrupt_run_files_and_scores_the_rest(dataset, tmp_path, capsys):
    out = tmp_path / "o"
    run_cli("run", "--dataset", str(dataset), "--output_path", str(out), "--model", "random", "--export_upstream")
    exp = out / "runs" / "taravln_local"
    (exp / "farm_2" / "predict.json").write_text("[{")
    (exp / "mountain_1" / "log.json").unlink()
    capsys.readouterr()
    run_cli("score", "--dataset", dataset, "--runs", exp, "--output_path", tmp_path / "s")
    err = capsys.readouterr().err
    assert "farm_2: predict.json: unreadable JSON" in err and "mountain_1: log.json: missing" in err
    res = read_results(tmp_path / "s")
    assert res["n-samples"]["effective"] == 1 and res["n-samples"]["aborted"] == 2


def test_import_of_the_package_stays_light():
    code = ("import sys, taravln_local, taravln_local.eval.cli, taravln_local.commands.run_command, taravln_local.commands.score_command;"
            "bad = [m for m in ('torch', 'transformers', 'bitsandbytes', 'httpx', 'bert_score') if m in sys.modules];"
            "print(bad); sys.exit(1 if bad else 0)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
