"""A2A-MI (docs/evaluator.md §5.1): ``--instruction_field MIa|MIn|MIv`` gives the model a mistake-injected
instruction; the record keeps both texts and both BERTScores, and ``results.json`` averages the clean one.

On a copy of the demo set with the three fields added to ``info.json``, through the ``openai`` backend and
the scripted loopback server, so what the translator (or, with it off, the subtask-list builder) received
is read from the requests the server got.
"""

from __future__ import annotations

import json
import shutil

import pytest

from chat_server import ChatServer
from helpers import read_results, run_cli, samples_by_id
from taravln_local.bertscore import minilm_path
from taravln_local.config.run_config import RunConfig
from taravln_local.data.dataset_root import resolve_dataset_root
from taravln_local.data.load import load_episode
from taravln_local.config.identity import config_hash
from test_resume_after_kill import scripted_models

WITH_MI = ("farm_1", "farm_2")
WITHOUT_MI = "greenhouse_1"
TRANSLATION = "Walk to the barrel and stop."  # what scripted_models' translator answers


def mistakes(eid: str) -> dict[str, str]:
    return {"MIa": f"turn right to face the green barrel ({eid}), walk to it and stop",  # a wrong action
            "MIn": f"walk to the crate and stop ({eid})",  # a wrong noun
            "MIv": f"hop to the barrel and sit down ({eid})"}  # wrong verbs


@pytest.fixture(scope="module")
def mi_demo(tmp_path_factory):
    """Three demo episodes: two with MIa/MIn/MIv added, one without."""
    root = resolve_dataset_root("demo")  # the shared cache: built once
    ds = tmp_path_factory.mktemp("mi") / "A2A-MI"
    for eid in (*WITH_MI, WITHOUT_MI):
        shutil.copytree(root / eid, ds / eid)
    for eid in (*WITH_MI, WITHOUT_MI):  # the demo's own MI copies replaced, or (WITHOUT_MI) taken out
        info_path = ds / eid / "info.json"
        info = {k: v for k, v in json.loads(info_path.read_text()).items() if k not in ("MIa", "MIn", "MIv")}
        info.update(mistakes(eid) if eid in WITH_MI else {})
        info_path.write_text(json.dumps(info, indent=4))
    return ds


def _openai(server) -> list[str]:
    return ["--model", "openai", "--model_args", f"base_url={server.base_url},model=m,concurrency=4"]


def _users(server, start: int, marker: str) -> set[str]:
    return {r.body["messages"][-1]["content"] for r in server.chat_requests[start:]
            if isinstance(r.body["messages"][-1]["content"], str) and r.body["messages"][-1]["content"].startswith(marker)}


def test_the_translator_reads_the_chosen_field_and_the_record_scores_both_texts(mi_demo, scorer, tmp_path):
    field = "MIn"
    minilm = ["--bertscore_model", str(minilm_path()), "--bertscore_layers", "6"]
    with ChatServer(responder=scripted_models) as server:
        run_cli("run", "--dataset", mi_demo, "--output_path", tmp_path / "run", *_openai(server),
                "--instruction_field", field, *minilm)
        recs = samples_by_id(tmp_path / "run")
        sent = _users(server, 0, "<before_instruction>")
    # the translator's conversation carries the mistake-injected text, never the clean one
    assert sent == {f"<before_instruction> {mistakes(e)[field]} </before_instruction>" for e in WITH_MI}
    for eid in WITH_MI:
        r = recs[eid]
        clean = json.loads((mi_demo / eid / "info.json").read_text())["instruction"]
        assert r["status"] == "ok"
        assert (r["before_instruction"], r["clean_instruction"], r["after_instruction"]) == \
               (mistakes(eid)[field], clean, TRANSLATION)
        assert r["bertscore_f1"] == pytest.approx(scorer.score([TRANSLATION], [mistakes(eid)[field]])[0], abs=1e-6)
        assert r["bertscore_f1_clean"] == pytest.approx(scorer.score([TRANSLATION], [clean])[0], abs=1e-6)
        assert r["bertscore_f1"] != r["bertscore_f1_clean"]
        # what the mistake alone costs: the text read against the clean one
        assert r["bertscore_f1_mistaken"] == pytest.approx(scorer.score([mistakes(eid)[field]], [clean])[0], abs=1e-6)
    # an episode without the field: aborted while loading, with one line
    lost = recs[WITHOUT_MI]
    assert (lost["status"], lost["abort_stage"]) == ("aborted", "load")
    assert lost["abort_reason"] == f"{WITHOUT_MI}: info.json: no {field!r} field (--instruction_field {field} " \
                                   "reads the A2A-MI instruction)"
    # results.json: the clean score per group, beside bertscore_f1
    results = read_results(tmp_path / "run")
    mean = (recs["farm_1"]["bertscore_f1_clean"] + recs["farm_2"]["bertscore_f1_clean"]) / 2
    assert results["results"]["all"]["bertscore_f1_clean"] == pytest.approx(mean)
    mean = (recs["farm_1"]["bertscore_f1_mistaken"] + recs["farm_2"]["bertscore_f1_mistaken"]) / 2
    assert results["results"]["all"]["bertscore_f1_mistaken"] == pytest.approx(mean)
    assert results["intervals"]["all"]["bertscore_f1_mistaken"]["point"] == results["results"]["all"]["bertscore_f1_mistaken"]
    assert results["config"]["instruction_field"] == field

    # score --bertscore on gives both scores back from the run's texts
    run_cli("score", "--dataset", mi_demo, "--runs", tmp_path / "run", "--output_path", tmp_path / "scored",
            "--bertscore", "on", *minilm)
    scored = samples_by_id(tmp_path / "scored")
    for eid in WITH_MI:
        assert scored[eid]["bertscore_f1_clean"] == pytest.approx(recs[eid]["bertscore_f1_clean"], abs=1e-6)
        assert scored[eid]["bertscore_f1"] == pytest.approx(recs[eid]["bertscore_f1"], abs=1e-6)
        assert scored[eid]["bertscore_f1_mistaken"] == pytest.approx(recs[eid]["bertscore_f1_mistaken"], abs=1e-6)


def test_translator_off_gives_the_field_to_the_subtask_list(mi_demo, tmp_path):
    with ChatServer(responder=scripted_models) as server:
        run_cli("run", "--dataset", mi_demo, "--output_path", tmp_path / "off", *_openai(server),
                "--instruction_field", "MIa", "--translator", "off", "--bertscore", "off", "--episodes", "farm_1")
        recs = samples_by_id(tmp_path / "off")
        sent = _users(server, 0, "<instruction>")
    assert sent == {f"<instruction> {mistakes('farm_1')['MIa']} </instruction>"}
    assert recs["farm_1"]["clean_instruction"] and recs["farm_1"]["bertscore_f1_clean"] is None


@pytest.mark.parametrize("field", ["instruction", "MIa", "MIn", "MIv"])
def test_each_field_is_what_the_episode_reads(mi_demo, field):
    ep = load_episode(mi_demo, "farm_2", instruction_field=field)
    clean = json.loads((mi_demo / "farm_2" / "info.json").read_text())["instruction"]
    assert ep.instruction == (clean if field == "instruction" else mistakes("farm_2")[field])
    assert ep.clean_instruction == (None if field == "instruction" else clean)


def test_the_default_run_keeps_its_hash_and_the_field_is_in_it():
    base = RunConfig(dataset="demo", output_path="o", model="random").to_dict()
    extra = {"dataset_path": "/d"}
    old = {k: v for k, v in base.items() if k != "instruction_field"}  # a run from before the option existed
    assert config_hash(base, extra) == config_hash(old, extra)
    hashes = {config_hash({**base, "instruction_field": f}, extra) for f in ("instruction", "MIa", "MIn", "MIv")}
    assert len(hashes) == 4
