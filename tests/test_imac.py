"""``--method imac`` (IMAC-AgriVLN) against an independent restatement of the authors' loop.

The reference below is written from the authors' public code as docs/evaluator.md §5.4 states it
(``home_imac_agrivln.py``: repair, subtask list, decide; ``agrivln/decide.py``: per frame merge, check,
decide; ``IMAC.py``: the tags and the "None"/"None." test), not from our roles. Two A2A-MI episodes with
hand-made replay answers: farm_1's instruction is repaired and one of its subtasks rewritten at 0'4;
farm_2 deviates from the first frame and one check answer has no ``<mistake>`` tag.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from a2a_builders import SHORT_LABELS, write_episode
from helpers import read_results, run_cli, samples_by_id
from taravln_local.backends.replay import ReplayBackend
from taravln_local.config.run_config import RunConfig
from taravln_local.errors import UsageError
from taravln_local.config.identity import config_hash
from taravln_local.messages import TextPart
from taravln_local.commands.run_command import run_evaluation
from taravln_local.roles import PromptSet, SubtaskTracker, Verifier
from taravln_local.roles.verifier import NO_CURRENT, current_subtask
from taravln_local.runner.backend_pair import BackendPair
from taravln_local.timecode import to_seconds

SST = 3.0  # SHORT_LABELS: wait, forward 0.4-3.0, stop from 3.0
MI = {"farm_1": "walk to the blue barrel and stop there", "farm_2": "walk to the crate and stop"}
CLEAN = "uh walk forward to the red barrel and stop there"
REPAIRED = "walk to the red barrel and stop there"
STL = [{"step": 1, "subtask": "Walk forward to the barrel.", "start_condition": "always",
        "end_condition": "The barrel is close."},
       {"step": 2, "subtask": "Stop at the barrel.", "start_condition": "The barrel is close.",
        "end_condition": "The barrel fills the view."}]
NO = "<mistake> None. </mistake>\n<decision_summary> as the picture shows </decision_summary>"
FIXED_SUBTASK = "Walk forward to the red barrel."
TIMES = [f"{s}'{t}" for s in range(4) for t in (0, 2, 4, 6, 8)]


def answer(action: str, state: str) -> str:
    return f"<thought> looking </thought>\n<action> {action} </action>\n<state> {state} </state>"


def decisions_farm_1() -> dict[str, str]:
    """Forward through subtask 1 (done at 2'0), subtask 2 from 2'2, STOP at 3'0 and 3'2: a valid stop."""
    out = {}
    for t in TIMES:
        v = to_seconds(t)
        if t == "0'0":
            out[t] = answer("[FORWARD]", "Subtask NO.1 changes from pending to doing")
        elif v < 2.0:
            out[t] = answer("[FORWARD]", "Subtask NO.1 keeps state of doing")
        elif t == "2'0":
            out[t] = answer("[FORWARD]", "Subtask NO.1 changes from doing to done")
        elif t == "2'2":
            out[t] = answer("[FORWARD]", "Subtask NO.2 changes from pending to doing")
        elif v < 3.0:
            out[t] = answer("[FORWARD]", "Subtask NO.2 keeps state of doing")
        elif t == "3'0":
            out[t] = answer("[STOP]", "Subtask NO.2 changes from doing to done")
        else:
            out[t] = answer("[STOP]", "Subtask NO.2 keeps state of done")
    return out


def responses() -> dict:
    stl = "<thought> two parts </thought>\n<subtask_list>\n" + json.dumps(STL) + "\n</subtask_list>"
    farm_1_checks = {t: NO for t in TIMES}
    farm_1_checks["0'4"] = ("<mistake> barrel </mistake>\n<corrected_instruction> " + FIXED_SUBTASK +
                            " </corrected_instruction>\n<decision_summary> the barrel is red </decision_summary>")
    farm_2_checks = {t: NO for t in TIMES}
    farm_2_checks["0'6"] = "The subtask looks right to me."  # no <mistake> tag (and no corrected text)
    return {
        "farm_1": {"repair": "<mistake> blue </mistake>\n<corrected_instruction> " + REPAIRED +
                             " </corrected_instruction>\n<decision_summary> the barrel is red </decision_summary>",
                   "stl": stl, "check": farm_1_checks, "decide": decisions_farm_1()},
        "farm_2": {"repair": NO, "stl": stl, "check": farm_2_checks,
                   "decide": {t: answer("[LEFT ROTATE]", "Subtask NO.1 changes from pending to doing" if t == "0'0"
                                        else "Subtask NO.1 keeps state of doing") for t in TIMES}},
    }


# ------------------------------------------------------------------------------ the authors' loop, restated
def tag(text: str, name: str) -> str | None:
    m = re.search(rf"<{name}>\s*(.*?)\s*</{name}>", text, re.DOTALL | re.IGNORECASE)
    return m.group(1).strip() if m else None


def imac_loop(resp: dict, instruction: str) -> list[tuple]:
    """Every VLM/LLM call of one IMAC-AgriVLN episode, in order: ``(stage, time, what it was shown)``, where
    a check shows its user text and a decide its merged subtask list."""
    calls = [("repair", "0'0", f"<instruction> {instruction} </instruction>")]
    mistake = tag(resp["repair"], "mistake")
    text = instruction if mistake in ("None", "None.") else tag(resp["repair"], "corrected_instruction")
    calls.append(("stl", None, f"<instruction> {text} </instruction>"))
    stl_file = [dict(s) for s in STL]  # STL.json
    log = [{"time": "0'0", "states": {s["step"]: "pending" for s in STL}}]
    t_a, t_b, stops = 0, 0, 0
    while t_a + t_b / 10 < SST + 0.4:
        t = f"{t_a}'{t_b}"
        snap = [e for e in log if to_seconds(e["time"]) <= to_seconds(t)][-1]
        merged = [{**s, "state": snap["states"].get(s["step"], "unknown")} for s in stl_file]
        step = next((s["step"] for s in merged if s["state"] == "doing"), None)
        if step is None:
            step = next((s["step"] for s in merged if s["state"] == "pending"), len(merged))
        subtask = next((s["subtask"] for s in merged if s["step"] == step), None)
        calls.append(("check", t, f"<instruction> {subtask} </instruction>"))
        check = resp["check"][t]
        if tag(check, "mistake") not in ("None", "None."):
            for item in stl_file:
                if item["step"] == step:
                    item["subtask"] = tag(check, "corrected_instruction")
                    break
        calls.append(("decide", t, merged))
        reply = resp["decide"][t]
        action, state = tag(reply, "action"), tag(reply, "state")
        states = {s["step"]: s["state"] for s in merged}
        m = re.search(r"NO\.(\d+)\s+changes from (\w+)\s+to (\w+)", state)
        if "change" in state and m and states.get(int(m.group(1))) == m.group(2):
            states[int(m.group(1))] = m.group(3)
        t_b += 2
        if t_b == 10:
            t_b, t_a = 0, t_a + 1
        log.append({"time": f"{t_a}'{t_b}", "states": states})
        stops += action == "[STOP]"
        if stops >= 3:
            break
    return calls


# --------------------------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def mi_set(tmp_path_factory) -> tuple[Path, Path]:
    """Two A2A-MI-like episodes (info.json with MIa) and the replay answers for them."""
    root = tmp_path_factory.mktemp("imac")
    ds = root / "A2A-MI"
    for eid in MI:
        d = write_episode(ds, eid, SHORT_LABELS, instruction=CLEAN, subtask_count=2)
        info = json.loads((d / "info.json").read_text())
        (d / "info.json").write_text(json.dumps({**info, "MIa": MI[eid]}))
    resp = root / "responses.json"
    resp.write_text(json.dumps(responses()))
    return ds, resp


class Recording(ReplayBackend):
    """The replay backend, keeping every conversation it was asked, in order."""

    def __init__(self, path: Path):
        super().__init__(path)
        self.asked: list = []

    def chat(self, conversations, generation):
        self.asked += conversations
        return super().chat(conversations, generation)


def run_imac(ds: Path, resp: Path, out: Path, **kw) -> Recording:
    backend = Recording(resp)
    cfg = RunConfig(dataset=str(ds), output_path=str(out), model="replay", model_args=f"responses={resp}",
                    method="imac", instruction_field="MIa", bertscore=False, **kw)
    run_evaluation(cfg, backends=lambda c: BackendPair(backend, backend))
    return backend


def shown(conv) -> object:
    """What a conversation showed: the user text, or for a decide its subtask list (parsed back)."""
    text = next(p.text for p in conv.user_parts if isinstance(p, TextPart))
    if conv.meta["stage"] == "decide":
        return json.loads(text.split("<subtask_list>", 1)[1].rsplit("</subtask_list>", 1)[0])
    return text


def calls_of(backend: Recording, eid: str) -> list[tuple]:
    return [(c.meta["stage"], c.meta.get("time"), shown(c)) for c in backend.asked if c.meta["episode_id"] == eid]


# ------------------------------------------------------------------------------------------------ tests
def test_every_call_is_the_authors_loops_and_a_rewrite_shows_from_the_next_frame(mi_set, tmp_path):
    ds, resp = mi_set
    backend = run_imac(ds, resp, tmp_path / "run", early_stop=False)
    answers = responses()
    for eid in MI:
        expected = imac_loop(answers[eid], MI[eid])
        assert calls_of(backend, eid) == expected, eid  # the same calls, in the same order, showing the same
        counts = {s: sum(c[0] == s for c in expected) for s in ("repair", "stl", "check", "decide")}
        assert counts == {"repair": 1, "stl": 1, "check": 17, "decide": 17}  # 0'0 .. 3'2: two steps past sst
    # farm_1: the repaired instruction built the list; the rewrite at 0'4 is not in 0'4's decide prompt
    farm_1 = {(c[0], c[1]): c[2] for c in calls_of(backend, "farm_1")}
    assert farm_1[("stl", None)] == f"<instruction> {REPAIRED} </instruction>"
    assert farm_1[("decide", "0'4")][0]["subtask"] == STL[0]["subtask"]
    assert farm_1[("decide", "0'6")][0]["subtask"] == FIXED_SUBTASK
    assert farm_1[("check", "0'6")] == f"<instruction> {FIXED_SUBTASK} </instruction>"
    assert farm_1[("check", "3'2")] == f"<instruction> {STL[1]['subtask']} </instruction>"  # all done: step len()
    recs = samples_by_id(tmp_path / "run")
    r1 = recs["farm_1"]
    assert (r1["before_instruction"], r1["clean_instruction"], r1["after_instruction"]) == (MI["farm_1"], CLEAN, REPAIRED)
    assert {k: r1["repair"][k] for k in ("mistake", "corrected_instruction", "parsed", "changed")} == \
        {"mistake": "blue", "corrected_instruction": REPAIRED, "parsed": True, "changed": True}
    assert r1["subtask_rewrites"] == [{"time": "0'4", "step": 1, "before": STL[0]["subtask"], "after": FIXED_SUBTASK}]
    assert r1["subtask_list"] == STL  # the list as built; the rewrites are beside it
    assert [c["time"] for c in r1["checks"]] == TIMES[:17]
    assert [c["step"] for c in r1["checks"]] == [1] * 11 + [2] * 6
    assert r1["checks"][2]["corrected_subtask"] == FIXED_SUBTASK and r1["checks"][2]["changed"] is True
    # metrics, by hand: farm_1 stops at 3.0 = sst (valid stop, NE 0, ISR 2/2); farm_2 never matches a label,
    # so the 4 s window at the first evaluated t (2.0) is all wrong: a deviation assumed from 0.0, with the
    # whole forward segment (0.4-3.0 s) left: 2.6 s * 1.3 m/s = 3.38 m, SR 0, no subtask done at 0'0
    r2 = recs["farm_2"]
    assert (r1["type"], r1["stop_t"], r1["SR"], r1["NE"], r1["ISR"]) == ("valid_stop", 3.0, 1, 0.0, [2, 2])
    assert (r2["type"], r2["stop_t"], r2["SR"], r2["NE"], r2["ISR"]) == ("deviation", 0.0, 0, 3.38, [0, 2])
    assert r2["after_instruction"] == MI["farm_2"] and r2["repair"]["changed"] is False
    results = read_results(tmp_path / "run")
    assert (results["results"]["all"]["SR"], results["results"]["all"]["NE"]) == (0.5, 1.69)
    calls = results["calls"]
    assert (calls["n_repair_calls"], calls["n_check_calls"], calls["n_check_calls_upstream"],
            calls["n_decision_calls"], calls["n_instructions_repaired"]) == (2, 34, 34, 34, 1)
    assert calls["parse_failures"]["check"] == 1 and calls["parse_failures"]["repair"] == 0
    profile = results["profile"]
    assert (profile["repair"]["calls"], profile["check"]["calls"], profile["decide"]["calls"]) == (2, 34, 34)
    assert profile["check"]["batches"] == 17  # one check batch per step across both episodes, as for decide
    assert results["config"]["method"] == "imac" and results["config"]["protocol_variant"] == "imac"


def test_faithful_writes_an_unparsable_check_into_the_list_and_corrected_does_not(mi_set, tmp_path):
    ds, resp = mi_set
    faithful = run_imac(ds, resp, tmp_path / "f", early_stop=False)
    f2 = {(c[0], c[1]): c[2] for c in calls_of(faithful, "farm_2")}
    # no <mistake> tag is a mistake to the authors' code, and the missing corrected text is written as null
    assert f2[("decide", "0'6")][0]["subtask"] == STL[0]["subtask"]
    assert f2[("decide", "0'8")][0]["subtask"] is None
    assert f2[("check", "0'8")] == "<instruction> None </instruction>"
    assert samples_by_id(tmp_path / "f")["farm_2"]["subtask_rewrites"] == \
        [{"time": "0'6", "step": 1, "before": STL[0]["subtask"], "after": None}]
    corrected = run_imac(ds, resp, tmp_path / "c", early_stop=False, protocol="corrected")
    c2 = {(c[0], c[1]): c[2] for c in calls_of(corrected, "farm_2")}
    assert all(c2[("decide", t)][0]["subtask"] == STL[0]["subtask"] for t in TIMES[:17])
    recs = samples_by_id(tmp_path / "c")
    assert recs["farm_2"]["subtask_rewrites"] == [] and recs["farm_2"]["checks"][3]["parsed"] is False
    c1 = {(c[0], c[1]): c[2] for c in calls_of(corrected, "farm_1")}
    assert c1[("decide", "0'4")][0]["subtask"] == FIXED_SUBTASK  # corrected: the rewrite shows at once
    assert ("check", "3'2") not in c1  # corrected: every subtask done, nothing to check
    assert read_results(tmp_path / "c")["calls"]["parse_failures"]["check"] == 1


def test_early_termination_counts_the_checks_the_authors_loop_makes(mi_set, tmp_path):
    ds, resp = mi_set
    run_imac(ds, resp, tmp_path / "early")  # early stop on: farm_2 is decided at 2.0, farm_1 at 3.0
    results = read_results(tmp_path / "early")
    calls = results["calls"]
    assert calls["n_check_calls"] == calls["n_check_calls_ok"] == calls["n_decision_calls"] == 16 + 11
    assert calls["n_check_calls_upstream"] is None and calls["n_check_calls_upstream_range"] == \
        calls["n_decision_calls_upstream_range"] == [17 + 14, 34]  # at least: to the third STOP or the horizon
    assert results["profile"]["check"]["n_calls_upstream_range"] == [31, 34]
    recs = samples_by_id(tmp_path / "early")
    assert (recs["farm_1"]["SR"], recs["farm_2"]["NE"]) == (1, 3.38)


def test_the_cli_runs_imac_and_a_missing_check_answer_aborts_that_episode(mi_set, tmp_path):
    ds, resp = mi_set
    data = responses()
    del data["farm_2"]["check"]["1'0"]
    broken = tmp_path / "broken.json"
    broken.write_text(json.dumps(data))
    out = tmp_path / "cli"
    run_cli("run", "--dataset", ds, "--output_path", out, "--model", "replay", "--model_args",
            f"responses={broken}", "--method", "imac", "--instruction_field", "MIa", "--bertscore", "off",
            expect=0)
    recs = samples_by_id(out)
    assert recs["farm_1"]["status"] == "ok" and len(recs["farm_1"]["checks"]) == 16
    assert (recs["farm_2"]["status"], recs["farm_2"]["abort_stage"]) == ("aborted", "check")
    assert "no response recorded for time 1'0" in recs["farm_2"]["abort_reason"]


# ------------------------------------------------------------------------------------------- config
def test_the_method_names_the_pipelines_and_keeps_old_hashes():
    extra = {"dataset_path": "/d", "prompt_hashes": {}}
    base = dict(dataset="/d", output_path="o", model="replay")
    off = RunConfig(**base, translator=False)
    named = RunConfig(**base, method="agrivln")
    assert (off.method, named.translator) == ("agrivln", False)
    assert config_hash(off.to_dict(), extra) == config_hash(named.to_dict(), extra)
    legacy = {k: v for k, v in off.to_dict().items() if k != "method"}  # written before --method existed
    assert config_hash(legacy, extra) == config_hash(off.to_dict(), extra)
    assert config_hash(RunConfig(**base).to_dict(), extra) == \
        config_hash({k: v for k, v in RunConfig(**base).to_dict().items() if k != "method"}, extra)
    imac = RunConfig(**base, method="imac")
    assert (imac.translator, imac.protocol_variant) == (False, "imac")
    assert config_hash(imac.to_dict(), extra) != config_hash(RunConfig(**base, translator=False,
                                                                       protocol_variant="imac").to_dict(), extra)
    assert RunConfig(**base, method="imac", protocol_variant="tara").protocol_variant == "tara"
    assert RunConfig(**base).protocol_variant == "tara"


def test_imac_with_an_action_policy_is_refused_in_one_line(tmp_path):
    res = run_cli("run", "--dataset", "demo", "--output_path", tmp_path / "o", "--model", "random",
                  "--method", "imac", expect=2)
    assert "--method imac needs a VLM" in res.err and not (tmp_path / "o").exists()


@pytest.mark.parametrize("method", ["imac", "agrivln"])
def test_an_explicit_translator_on_beside_a_method_without_one_is_one_line(tmp_path, method):
    """``--method imac --translator on`` ran quietly without a translator; now the contradiction is refused
    before anything is written, from the command line and from a config file alike. Unset, the switch is the
    method's own, and ``--translator off`` beside either method is what the method does anyway."""
    res = run_cli("run", "--dataset", "demo", "--output_path", tmp_path / "o", "--model", "replay",
                  "--method", method, "--translator", "on", expect=2)
    assert res.err.strip().splitlines()[-1] == (f"error: --method {method} runs no translator, yet --translator on "
                                                "was given; drop --translator (or use --method tara)")
    assert not (tmp_path / "o").exists()
    with pytest.raises(UsageError, match=f"--method {method} runs no translator"):
        RunConfig(dataset="demo", output_path="o", model="replay", method=method, translator=True)
    for translator in (None, False):
        cfg = RunConfig(dataset="demo", output_path="o", model="replay", method=method, translator=translator)
        assert (cfg.method, cfg.translator, cfg.to_dict()["translator"]) == (method, False, "off")
    assert RunConfig(dataset="demo", output_path="o", model="replay").to_dict()["translator"] == "on"


# ---------------------------------------------------------------------------------------- the role
@pytest.mark.parametrize("raw,faithful,corrected", [
    ("<mistake> None. </mistake>", (False, None, True), (False, None, True)),
    ("<MISTAKE>None</MISTAKE>", (False, None, True), (False, None, True)),  # tags ignore case
    ("<mistake> none. </mistake>", (True, None, False), (False, None, True)),  # the words do not
    ("<mistake> No mistake </mistake><corrected_instruction> x </corrected_instruction>",
     (True, "x", True), (False, None, True)),
    ("no tags at all", (True, None, False), (False, None, False)),
    ("<mistake> blue </mistake>", (True, None, False), (False, None, False)),
    ("<mistake> blue </mistake><corrected_instruction> go to the red one </corrected_instruction>",
     (True, "go to the red one", True), (True, "go to the red one", True)),
    ("<think><mistake> blue </mistake></think><mistake> None. </mistake>",
     (True, None, False), (False, None, True)),  # faithful reads the draft inside <think>
])
def test_verdicts_in_both_modes(raw, faithful, corrected):
    for mode, want in (("faithful", faithful), ("corrected", corrected)):
        v = Verifier(PromptSet(), mode).parse(raw)
        assert (v.changes, v.new_text, v.parsed) == want, mode


def test_the_current_subtask_and_the_authors_fallback():
    def merged(*states):
        return [{"step": i + 1, "subtask": f"s{i + 1}", "state": s} for i, s in enumerate(states)]

    assert current_subtask(merged("done", "doing", "pending"), "faithful") == (2, "s2")
    assert current_subtask(merged("done", "pending", "pending"), "corrected") == (2, "s2")
    assert current_subtask(merged("done", "done"), "faithful") == (2, "s2")
    assert current_subtask(merged("done", "done"), "corrected") is NO_CURRENT
    strings = [{"step": "a", "subtask": "x", "state": "done"}]
    assert current_subtask(strings, "faithful") == (1, None)  # no step 1: no text (the prompt reads "None")


def test_a_rewrite_copies_the_list_so_the_record_keeps_it():
    stl = [dict(s) for s in STL]
    tracker = SubtaskTracker(stl)
    assert tracker.rewrite_subtask(2, "Stop at the red barrel.") == (True, STL[1]["subtask"])
    assert tracker.rewrite_subtask(9, "x") == (False, None)
    assert stl == STL and tracker.merged("0'0")[1]["subtask"] == "Stop at the red barrel."


def test_the_authors_layout_export_has_imacs_files(mi_set, tmp_path):
    ds, resp = mi_set
    run_imac(ds, resp, tmp_path / "x", early_stop=False, export_upstream=True)
    d = tmp_path / "x" / "runs" / "taravln_local"
    assert json.loads((d / "farm_1" / "IMAC_instruction.json").read_text()) == \
        {"mistake": "blue", "corrected_instruction": REPAIRED, "decision_summary": "the barrel is red"}
    assert json.loads((d / "farm_2" / "IMAC_instruction.json").read_text()) == \
        {"mistake": "None.", "decision_summary": "as the picture shows"}
    checks = json.loads((d / "farm_1" / "IMAC_STL.json").read_text())
    assert len(checks) == 17 and checks[2] == {"time_step": "0'4", "mistake": "barrel",
                                               "original_subtask": STL[0]["subtask"],
                                               "corrected_subtask": FIXED_SUBTASK,
                                               "decision_summary": "the barrel is red"}
    assert checks[0] == {"time_step": "0'0", "mistake": "None.", "subtask": STL[0]["subtask"],
                         "decision_summary": "as the picture shows"}
    # STL.json ends as the authors' file does: rewritten
    assert json.loads((d / "farm_1" / "STL.json").read_text())[0]["subtask"] == FIXED_SUBTASK
    assert json.loads((d / "farm_2" / "STL.json").read_text())[0]["subtask"] is None


def test_a_report_names_an_imac_run_by_its_method():
    from taravln_local.outputs.results import ResultsConfig
    from taravln_local.report.names import method_name

    assert method_name(ResultsConfig(model="hf", translator="off", method="imac")) == "IMAC-AgriVLN-style"
    assert method_name(ResultsConfig(model="hf", translator="off", method="agrivln")) == "AgriVLN-style"
    assert method_name(ResultsConfig(model="hf", translator="off")) == "AgriVLN-style"  # a file from before


@pytest.mark.parametrize("mode", ["faithful", "corrected"])
def test_every_guided_verdict_parses(mode):
    import random

    from test_guided import sample
    from taravln_local.answer_grammar import ANSWER_FORMATS

    rng, verifier = random.Random(3), Verifier(PromptSet(), mode)
    for stage in ("repair", "check"):
        fmt = ANSWER_FORMATS[stage]
        for _ in range(200):
            text = sample(fmt.grammar, rng)
            assert re.fullmatch(fmt.regex(), text)
            v = verifier.parse(text)
            assert v.mistake is not None and v.summary is not None
            if mode == "faithful":  # the grammar always gives the corrected text with a mistake
                assert v.parsed and v.changes == (v.mistake not in ("None", "None."))
            else:
                assert v.changes == (v.new_text is not None) == (v.parsed and v.corrected is not None)


def test_the_repaired_instruction_is_scored_like_a_translation(mi_set, scorer, tmp_path):
    from taravln_local.bertscore import minilm_path

    ds, resp = mi_set
    out = tmp_path / "bs"
    run_cli("run", "--dataset", ds, "--output_path", out, "--model", "replay", "--model_args", f"responses={resp}",
            "--method", "imac", "--instruction_field", "MIa", "--bertscore_model", str(minilm_path()),
            "--bertscore_layers", "6")
    recs = samples_by_id(out)
    for eid, after in (("farm_1", REPAIRED), ("farm_2", MI["farm_2"])):
        r = recs[eid]
        assert r["after_instruction"] == after
        assert r["bertscore_f1"] == pytest.approx(scorer.score([after], [MI[eid]])[0], abs=1e-6)
        assert r["bertscore_f1_clean"] == pytest.approx(scorer.score([after], [CLEAN])[0], abs=1e-6)
    # the repair brought farm_1's text closer to the clean instruction than the mistaken one was
    assert recs["farm_1"]["bertscore_f1_clean"] > scorer.score([MI["farm_1"]], [CLEAN])[0]
    assert read_results(out)["bertscore"]["enabled"] is True


def test_the_method_and_stage_docstrings_hold():
    import doctest

    import taravln_local.config.methods
    import taravln_local.stages

    for module in (taravln_local.config.methods, taravln_local.stages):
        failed, attempted = doctest.testmod(module)
        assert attempted and not failed, module.__name__


def test_an_episode_whose_frame_0_0_cannot_be_sent_is_aborted_at_the_repair(mi_set, tmp_path):
    import shutil

    ds, resp = mi_set
    copy = tmp_path / "ds"
    shutil.copytree(ds, copy)
    (copy / "farm_2" / "frames" / "frame_0'0.jpg").write_bytes(b"not a jpeg")  # there, but not an image
    out = tmp_path / "o"
    run_cli("run", "--dataset", copy, "--output_path", out, "--model", "replay", "--model_args", f"responses={resp}",
            "--method", "imac", "--instruction_field", "MIa", "--bertscore", "off")
    recs = samples_by_id(out)
    assert recs["farm_1"]["status"] == "ok"
    assert (recs["farm_2"]["status"], recs["farm_2"]["abort_stage"]) == ("aborted", "repair")
    assert read_results(out)["calls"]["n_repair_calls"] == 1


def test_a_run_without_imac_writes_none_of_its_fields(mi_set, tmp_path):
    """Every other run's records, calls and profile are as they were before --method existed."""
    ds, resp = mi_set
    data = responses()
    for eid in data:
        data[eid]["translator"] = "<thought> t </thought><after_instruction> walk to the barrel </after_instruction>"
    plain = tmp_path / "plain.json"
    plain.write_text(json.dumps(data))
    out = tmp_path / "tara"
    run_cli("run", "--dataset", ds, "--output_path", out, "--model", "replay", "--model_args", f"responses={plain}",
            "--instruction_field", "MIa", "--bertscore", "off", "--protocol_variant", "imac")
    for rec in samples_by_id(out).values():
        assert rec["status"] == "ok" and not {"repair", "checks", "subtask_rewrites"} & set(rec)
    results = read_results(out)
    assert not {"repair", "check"} & set(results["profile"]) and set(results["calls"]["parse_failures"]) == \
        {"translate", "stl", "decide"}
    assert not [k for k in results["calls"] if "check" in k or "repair" in k]
    assert "verifier_system" not in results["prompt_hashes"] and results["config"]["method"] == "tara"
