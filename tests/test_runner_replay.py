"""`run --model replay` against an independent restatement of the authors' decide loop.

The reference below is written from the pseudo-code of docs/evaluator.md (§3.3), not from our roles, so the
runner, the navigator parser and the subtask tracker are checked together against the spec.
"""

from __future__ import annotations

import json
import random
import re

import pytest

from a2a_builders import write_episode
from helpers import read_results, run_cli, samples_by_id
from taravln_local.timecode import to_seconds

ACTIONS = ["[FORWARD]", "[LEFT ROTATE]", "[RIGHT ROTATE]", "[STOP]"]
STL_TEXT = ('<thought>two parts</thought><subtask_list>[{"step": 1, "subtask": "walk", "start_condition": '
            '"always", "end_condition": "at the barrel"}, {"step": 2, "subtask": "stop", "start_condition": '
            '"at the barrel", "end_condition": "barrel fills the view"}]</subtask_list>')


def authors_decide(stl: list[dict], responses: dict[str, str], sst: float):
    """The T-araVLN decide loop as docs/evaluator.md states it (case-sensitive regexes, substring branches)."""
    log = [{"time": "0'0", "subtask_list": [{"step": s["step"], "state": "pending"} for s in stl]}]
    preds, t_a, t_b, stops, new_stl = [], 0, 0, 0, None
    while t_a < int(sst) + 1:
        t = f"{t_a}'{t_b}"
        snap = None
        for entry in log:
            if to_seconds(entry["time"]) <= to_seconds(t):
                snap = entry
            else:
                break
        states = {x["step"]: x["state"] for x in snap["subtask_list"]}
        merged = [{**s, "state": states.get(s["step"], "unknown")} for s in stl]
        text = responses[t]

        def grab(tag):
            m = re.search(rf"<{tag}>\s*(.*?)\s*</{tag}>", text, re.DOTALL)
            return m.group(1).strip() if m else None

        action, state = grab("action"), grab("state")
        preds.append({"time": t, "action": action, "state": state})
        if "keep" in state:
            new_stl = merged
        if "change" in state:
            m = re.search(r"NO\.(\d+)\s+changes from (\w+)\s+to (\w+)", state)
            if m:
                n, a, b = int(m.group(1)), m.group(2), m.group(3)
                for item in merged:
                    if item["step"] == n and item["state"] == a:
                        item["state"] = b
            new_stl = merged
        assert new_stl is not None, "first-step UnboundLocalError case is not generated here"
        t_b += 2
        if t_b == 10:
            t_b, t_a = 0, t_a + 1
        log.append({"time": f"{t_a}'{t_b}", "subtask_list": [{"step": s["step"], "state": s["state"]} for s in new_stl]})
        if action == "[STOP]":
            stops += 1
        if stops >= 3:
            break
    return preds, log


def random_responses(rng: random.Random, sst: float) -> dict[str, str]:
    out, t_a, t_b = {}, 0, 0
    while t_a < int(sst) + 1:
        action = rng.choices(ACTIONS, weights=[6, 2, 2, 1])[0]
        state = rng.choice([
            "Subtask NO.1 keeps state of doing", "Subtask NO.1 changes from pending to doing",
            "Subtask NO.1 changes from doing to done", "Subtask NO.2 changes from pending to doing",
            "Subtask NO.2 changes from doing to done", "Subtask NO.2 changes from pending to done",
            "unchanged", "keep",
        ])
        out[f"{t_a}'{t_b}"] = f"<thought> step </thought>\n<action> {action} </action>\n<state> {state} </state>"
        t_b += 2
        if t_b == 10:
            t_b, t_a = 0, t_a + 1
    return out


EPISODES = {
    "farm_1": ([(0, 1.1, "[WAIT]"), (1.1, 6.0, "[FORWARD]"), (6.0, 999, "[STOP]")], -1.0),
    "farm_2": ([(0, 0.5, "[WAIT]"), (0.5, 4.4, "[FORWARD]"), (4.4, 7.3, "[RIGHT ROTATE]"), (7.3, 999, "[STOP]")], 6.2),
    "forest_1": ([(0, 2.0, "[FORWARD]"), (2.0, 3.5, "[STOP]")], -1.0),  # sst < 4: always no_stop (Q2)
    "garden_1": ([(0, 0.9, "[WAIT]"), (0.9, 9.3, "[FORWARD]"), (9.3, 999, "[STOP]")], -1.0),
}


@pytest.fixture()
def replay_setup(tmp_path):
    rng = random.Random(7)
    ds = tmp_path / "ds"
    responses = {}
    for eid, (labels, length) in EPISODES.items():
        write_episode(ds, eid, labels, length=length)
        sst = next(s for s, _, a in labels if a == "[STOP]")
        decide = random_responses(rng, sst)
        decide["0'0"] = decide["0'0"].replace("unchanged", "keep")
        responses[eid] = {"translator": "<thought>t</thought><after_instruction>Walk to the barrel.</after_instruction>",
                          "stl": STL_TEXT, "decide": decide}
    # one episode that hits the third-STOP break early: STOP at 0'4, 1'0, 2'2
    farm = responses["farm_1"]["decide"]
    farm.update({t: txt.replace("[STOP]", "[FORWARD]") for t, txt in farm.items()})
    farm.update({t: "<action> [STOP] </action><state> keep </state>" for t in ("0'4", "1'0", "2'2")})
    path = tmp_path / "responses.json"
    path.write_text(json.dumps(responses))
    return ds, path, responses


def _replay(ds, path, out) -> list:
    """The arguments of a ``--model replay`` run of ``path``'s answers, BERTScore off."""
    return ["run", "--dataset", ds, "--output_path", out, "--model", "replay", "--model_args", f"responses={path}",
            "--bertscore", "off"]


def test_replay_matches_the_authors_loop_step_by_step(replay_setup, tmp_path):
    ds, path, responses = replay_setup
    run_cli(*_replay(ds, path, tmp_path / "off"), "--early_stop", "off", "--batch_size", "3")
    recs = samples_by_id(tmp_path / "off")
    stl = json.loads(re.search(r"<subtask_list>(.*)</subtask_list>", STL_TEXT, re.DOTALL).group(1))
    for eid, (labels, _) in EPISODES.items():
        sst = next(s for s, _, a in labels if a == "[STOP]")
        preds, log = authors_decide(stl, responses[eid]["decide"], sst)
        rec = recs[eid]
        assert rec["status"] == "ok", rec["abort_reason"]
        assert [(s["time"], s["action"], s["state"]) for s in rec["steps"]] == \
               [(p["time"], p["action"], p["state"]) for p in preds]
        assert rec["state_log"] == log
        assert rec["n_decision_calls"] == len(preds)
    # the third-STOP break: farm_1 stops calling after 2'2 although its horizon runs to 6'8
    assert recs["farm_1"]["steps"][-1]["time"] == "2'2"
    assert recs["farm_1"]["end_reason"] == "third_stop"
    # the authors' loop makes exactly these 12 calls too, not the 35 of its horizon
    assert recs["farm_1"]["n_decision_calls_upstream"] == 12 == recs["farm_1"]["n_decision_calls"]
    assert recs["farm_1"]["n_decision_calls_upstream_range"] == [12, 12]
    # sst 3.5 < 4.0: the evaluation loop never runs (Q2)
    assert (recs["forest_1"]["type"], recs["forest_1"]["SR"], recs["forest_1"]["NE"]) == ("no_stop", 0, 0)


def test_early_stop_gives_identical_metrics_with_fewer_calls(tmp_path):
    rng = random.Random(11)
    ds = tmp_path / "ds"
    responses = {}
    for k in range(24):
        eid = f"village_{k + 1}"
        sst = rng.choice([4.0, 5.1, 6.0, 7.7, 9.3, 10.0])
        fwd_end = round(rng.uniform(1.0, sst), 1)
        labels = [(0, 0.5, "[WAIT]"), (0.5, fwd_end, "[FORWARD]"), (fwd_end, sst, "[LEFT ROTATE]"), (sst, 999, "[STOP]")]
        write_episode(ds, eid, labels, length=rng.choice([-1.0, 8.0]))
        decide = random_responses(rng, sst)
        decide["0'0"] = decide["0'0"].replace("unchanged", "keep")
        responses[eid] = {"translator": "<after_instruction>Go.</after_instruction>", "stl": STL_TEXT, "decide": decide}
    path = tmp_path / "responses.json"
    path.write_text(json.dumps(responses))
    run_cli(*_replay(ds, path, tmp_path / "off"), "--early_stop", "off", "--batch_size", "5")
    off = samples_by_id(tmp_path / "off")
    run_cli(*_replay(ds, path, tmp_path / "on"), "--early_stop", "on", "--batch_size", "5")
    on = samples_by_id(tmp_path / "on")
    fields = ("status", "type", "stop_t", "SR", "NE", "ISR")
    for eid in off:
        assert {f: on[eid][f] for f in fields} == {f: off[eid][f] for f in fields}, eid
        assert on[eid]["n_decision_calls"] <= off[eid]["n_decision_calls"]
        # without early stop we make the authors' calls exactly; with it, their count stays within the range
        assert off[eid]["n_decision_calls_upstream"] == off[eid]["n_decision_calls"]
        lo, hi = on[eid]["n_decision_calls_upstream_range"]
        assert lo <= off[eid]["n_decision_calls"] <= hi, eid
        assert on[eid]["n_decision_calls_upstream"] == (lo if lo == hi else None)
    assert sum(r["n_decision_calls"] for r in on.values()) < sum(r["n_decision_calls"] for r in off.values())
    assert any(r["end_reason"] == "decided" for r in on.values())
    for mode in ("corrected",):
        run_cli(*_replay(ds, path, tmp_path / f"off_{mode}"), "--early_stop", "off", "--protocol", mode)
        off_c = samples_by_id(tmp_path / f"off_{mode}")
        run_cli(*_replay(ds, path, tmp_path / f"on_{mode}"), "--early_stop", "on", "--protocol", mode)
        on_c = samples_by_id(tmp_path / f"on_{mode}")
        for eid in off_c:
            assert {f: on_c[eid][f] for f in fields} == {f: off_c[eid][f] for f in fields}, (mode, eid)


def test_batch_size_does_not_change_results(replay_setup, tmp_path):
    ds, path, _ = replay_setup
    run_cli(*_replay(ds, path, tmp_path / "b1"), "--batch_size", "1")
    one = samples_by_id(tmp_path / "b1")
    run_cli(*_replay(ds, path, tmp_path / "b4"), "--batch_size", "4")
    many = samples_by_id(tmp_path / "b4")
    for eid in one:
        assert [s["action"] for s in one[eid]["steps"]] == [s["action"] for s in many[eid]["steps"]]
        assert one[eid]["NE"] == many[eid]["NE"] and one[eid]["ISR"] == many[eid]["ISR"]


def test_missing_replay_step_aborts_only_that_episode(replay_setup, tmp_path):
    ds, path, responses = replay_setup
    del responses["farm_2"]["decide"]["1'4"]
    path.write_text(json.dumps(responses))
    run_cli(*_replay(ds, path, tmp_path / "out"), "--early_stop", "off")
    recs = samples_by_id(tmp_path / "out")
    assert recs["farm_2"]["status"] == "aborted"
    assert "farm_2" in recs["farm_2"]["abort_reason"] and "1'4" in recs["farm_2"]["abort_reason"]
    assert all(recs[e]["status"] == "ok" for e in recs if e != "farm_2")
    results = read_results(tmp_path / "out")
    assert results["n-samples"]["aborted"] == 1 and results["n-samples"]["effective"] == 3


def test_unparsable_subtask_list_aborts_or_falls_back_to_one_subtask(replay_setup, tmp_path):
    ds, path, responses = replay_setup
    responses["farm_2"]["stl"] = "1. walk\n2. stop"  # no <subtask_list> JSON: the authors write no STL.json (Q24)
    path.write_text(json.dumps(responses))
    run_cli(*_replay(ds, path, tmp_path / "abort"))
    recs = samples_by_id(tmp_path / "abort")
    assert recs["farm_2"]["status"] == "aborted" and recs["farm_2"]["upstream_exception"] == "FileNotFoundError"
    assert recs["farm_2"]["abort_reason"].startswith("farm_2: ")
    run_cli(*_replay(ds, path, tmp_path / "single"), "--stl_fallback", "single")
    recs = samples_by_id(tmp_path / "single")
    r = recs["farm_2"]
    assert r["status"] == "ok" and r["stl_fallback_used"] is True and r["stl_raw"] == "1. walk\n2. stop"
    assert r["subtask_list"] == [{"step": 1, "subtask": "Walk to the barrel.", "start_condition": "always",
                                  "end_condition": "the instruction is completed"}]
    res = read_results(tmp_path / "single")
    assert res["calls"]["n_stl_fallbacks"] == 1 and res["config"]["stl_fallback"] == "single"
