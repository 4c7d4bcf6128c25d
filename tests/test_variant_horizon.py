"""``run`` follows each revision's decide loop (docs/evaluator.md §5 "decide horizon"): with
``--early_stop off`` it asks exactly for the frames that revision's code reads, and
``n_decision_calls_upstream`` counts that revision's loop."""

from __future__ import annotations

import json

import pytest
from PIL import Image

from a2a_builders import write_episode
from helpers import read_samples, run_cli

F = "[FORWARD]"
# sst 6.8: tara / June 0'0..6'8 (35 frames), AgriVLN HEAD ..7'8 (40), IMAC/MDE ..7'0 (36)
CALLS = {"tara": 35, "agrivln": 40, "imac": 36, "agrivln-2025": 35}
LAST = {"tara": "6'8", "agrivln": "7'8", "imac": "7'0", "agrivln-2025": "6'8"}


@pytest.fixture()
def setup(tmp_path):
    ds = tmp_path / "ds"
    d = write_episode(ds, "farm_1", [(0, 6.8, F), (6.8, 999, "[STOP]")], subtask_count=1)
    img = Image.new("RGB", (64, 36), (90, 140, 60))
    times = [f"{k // 5}'{k % 5 * 2}" for k in range(45)]  # frames keep going past the STOP, to 8'8
    for t in times:
        img.save(d / "frames" / f"frame_{t}.jpg", quality=70)
    stl = ('<subtask_list>[{"step": 1, "subtask": "walk", "start_condition": "always", '
           '"end_condition": "there"}]</subtask_list>')
    never_stops = {t: f"<action> {F} </action><state> Subtask NO.1 keeps state of pending </state>" for t in times}
    responses = tmp_path / "responses.json"
    responses.write_text(json.dumps({"farm_1": {"translator": "<after_instruction>Walk.</after_instruction>",
                                                "stl": stl, "decide": never_stops}}))
    return ds, responses


def _replay(ds, responses, out) -> list:
    """The arguments of a ``--model replay`` run of ``responses``, BERTScore off."""
    return ["run", "--dataset", ds, "--output_path", out, "--model", "replay", "--model_args",
            f"responses={responses}", "--bertscore", "off"]


@pytest.mark.parametrize("variant", list(CALLS))
def test_early_stop_off_makes_exactly_the_revisions_calls(setup, tmp_path, variant):
    ds, responses = setup
    run_cli(*_replay(ds, responses, tmp_path / "off"), "--early_stop", "off", "--protocol_variant", variant)
    rec = read_samples(tmp_path / "off")[0]
    assert rec["status"] == "ok" and rec["end_reason"] == "horizon"
    assert len(rec["steps"]) == rec["n_decision_calls"] == rec["n_decision_calls_upstream"] == CALLS[variant]
    assert rec["steps"][-1]["time"] == LAST[variant]
    # early termination: fewer calls, the same revision's loop as the upper bound, the same metrics
    run_cli(*_replay(ds, responses, tmp_path / "on"), "--protocol_variant", variant)
    on = read_samples(tmp_path / "on")[0]
    assert on["n_decision_calls_upstream_range"][1] == CALLS[variant]
    assert {k: on[k] for k in ("type", "stop_t", "SR", "NE", "ISR")} == {k: rec[k] for k in ("type", "stop_t", "SR", "NE", "ISR")}
