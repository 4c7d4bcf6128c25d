"""Bugs are not episodes (issue 7, item 15).

An exception that is not :class:`EpisodeAborted` -- our code or a library failing, not the model or the
data -- used to be recorded as an ordinary abort and the run exited 0, so a bug looked like a bad episode
and nobody noticed. Now it is an *internal* abort: counted in results.json, the traceback in the log, exit 3
at the end, retried on resume; ``--fail_fast`` raises it at once. The bug is injected by making a real
function of the runner (or a real backend's ``chat``) raise.
"""

from __future__ import annotations

import pytest

from a2a_builders import SHORT_LABELS, write_episode, write_farm_episodes
from helpers import read_results, read_samples, run_cli, samples_by_id
from taravln_local.backends.baselines import _Policy
from taravln_local.runner.active import ActiveEpisode

@pytest.fixture
def ds(tmp_path):
    return write_farm_episodes(tmp_path / "ds", 3)


def _random(ds, out, *extra) -> list:
    """The arguments of a ``--model random`` run of three episodes per batch."""
    return ["run", "--dataset", ds, "--output_path", out, "--model", "random", "--batch_size", "3", *extra]


def _bug_in_farm_2(monkeypatch):
    real = ActiveEpisode.advance

    def advance(self, action):
        if self.record.episode_id == "farm_2":
            raise ZeroDivisionError("injected bug")
        return real(self, action)

    monkeypatch.setattr(ActiveEpisode, "advance", advance)


def test_a_bug_is_counted_apart_exits_3_and_is_retried_once_fixed(ds, tmp_path, monkeypatch, capsys):
    out = tmp_path / "o"
    with monkeypatch.context() as m:
        _bug_in_farm_2(m)
        run_cli(*_random(ds, out), expect=3)
    captured = capsys.readouterr()
    assert "1 episodes hit an internal error" in captured.err and "Traceback" in captured.err
    assert "internal error (decide) farm_2: internal error: ZeroDivisionError: injected bug" in captured.out
    rec = samples_by_id(out)
    assert rec["farm_2"]["abort_internal"] is True and rec["farm_2"]["status"] == "aborted"
    assert rec["farm_1"]["status"] == rec["farm_3"]["status"] == "ok"
    results = read_results(out)
    assert results["n-samples"]["internal_errors"] == 1
    assert [a["kind"] for a in results["aborted"]] == ["internal"]

    run_cli(*_random(ds, out))  # fixed: the same command runs farm_2 again, and only it
    lines = read_samples(out)
    assert len(lines) == 4 and lines[-1]["episode_id"] == "farm_2"
    assert samples_by_id(out)["farm_2"]["status"] == "ok"


def test_fail_fast_raises_the_bug_after_writing_its_record(ds, tmp_path, monkeypatch):
    _bug_in_farm_2(monkeypatch)
    out = tmp_path / "o"
    with pytest.raises(ZeroDivisionError, match="injected bug"):
        run_cli(*_random(ds, out, "--fail_fast"))
    assert samples_by_id(out)["farm_2"]["abort_internal"] is True


def test_a_backend_that_raises_aborts_its_batch_as_internal_and_the_run_goes_on(tmp_path, monkeypatch, capsys):
    root = write_farm_episodes(tmp_path / "ds", 6)
    real, calls = _Policy.chat, []

    def chat(self, conversations, generation):
        calls.append([c.meta["episode_id"] for c in conversations])
        if len(calls) == 1:
            raise RuntimeError("device-side assert triggered")
        return real(self, conversations, generation)

    monkeypatch.setattr(_Policy, "chat", chat)
    out = tmp_path / "o"
    run_cli(*_random(root, out), expect=3)
    assert calls[0] == ["farm_1", "farm_2", "farm_3"]
    rec = samples_by_id(out)
    for eid in calls[0]:
        assert rec[eid]["abort_internal"] and rec[eid]["abort_stage"] == "decide"
        assert "RuntimeError: device-side assert triggered" in rec[eid]["abort_reason"]
    assert [rec[f"farm_{k}"]["status"] for k in (4, 5, 6)] == ["ok"] * 3
    assert capsys.readouterr().err.count("Traceback") == 1  # one batch, one traceback


def test_an_ordinary_abort_is_not_a_bug(tmp_path, capsys):
    root = tmp_path / "ds"
    write_episode(root, "farm_1", SHORT_LABELS)
    (root / "farm_1" / "label.json").write_text("[]")  # a dataset problem: the outcome, exit 0
    run_cli("run", "--dataset", root, "--output_path", tmp_path / "o", "--model", "random")
    rec = samples_by_id(tmp_path / "o")["farm_1"]
    assert rec["status"] == "aborted" and rec["abort_internal"] is None


def test_an_episode_aborted_while_navigating_still_counts_in_its_complexity_group(tmp_path):
    """Found by the report: an episode aborted at decide had subtask_count None, so low/high missed its abort."""
    root = tmp_path / "ds"
    write_episode(root, "farm_1", SHORT_LABELS, subtask_count=3)
    (root / "farm_1" / "frames" / "frame_0'4.jpg").write_bytes(b"not a jpeg")  # a frame broken half-way
    out = tmp_path / "o"
    run_cli("run", "--dataset", root, "--output_path", out, "--model", "fixed", "--early_stop", "off")
    rec = samples_by_id(out)["farm_1"]
    assert (rec["status"], rec["abort_stage"]) == ("aborted", "decide")
    assert (rec["subtask_count"], rec["subtask_count_source"]) == (3, "label")
    results = read_results(out)
    assert results["results"]["high"]["aborted"] == 1 and results["unsplit"] == 0
