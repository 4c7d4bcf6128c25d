"""Whole runs through the ``openai`` backend against the scripted loopback server: the prompts that reach
the server follow --principles / --translator, and a server that keeps failing aborts episodes, not the run."""

from __future__ import annotations

import json

from a2a_builders import write_episode
from chat_server import ChatServer, Reply
from helpers import read_results, read_samples
from taravln_local.eval.cli import main
from test_resume_after_kill import scripted_models

LABELS = [(0, 0.5, "[WAIT]"), (0.5, 5.0, "[FORWARD]"), (5.0, 999, "[STOP]")]


def _dataset(tmp_path, n=3):
    ds = tmp_path / "ds"
    for k in range(n):
        write_episode(ds, f"garden_{k + 1}", LABELS, subtask_count=2)
    return ds


def _system_prompts(server, marker):
    out = []
    for req in server.chat_requests:
        msgs = req.body["messages"]
        user = msgs[-1]["content"]
        if isinstance(user, str) and user.startswith(marker):
            out.append(msgs[0]["content"])
    return out


def test_principles_subset_reaches_the_translator(tmp_path):
    ds = _dataset(tmp_path, 2)
    with ChatServer(responder=scripted_models) as server:
        args = ["run", "--dataset", str(ds), "--model", "openai", "--bertscore", "off",
                "--model_args", f"base_url={server.base_url},model=m,concurrency=2"]
        assert main(args + ["--output_path", str(tmp_path / "rm"), "--principles", "RM"]) == 0
        rm_only = _system_prompts(server, "<before_instruction>")
        profile = json.loads((tmp_path / "rm" / "profile.json").read_text())
        # a server request's latency is its own, measured; no prefill split without the model in-process
        assert profile["translate"]["latency_kind"] == "measured" and profile["translate"]["prefill_s"] is None
        n_before = len(server.chat_requests)
        assert main(args + ["--output_path", str(tmp_path / "off"), "--translator", "off"]) == 0
        after_off = server.chat_requests[n_before:]
    assert len(rm_only) == 2 and rm_only[0] == rm_only[1]
    # RM's example is about stopping when an object fills the view; the other principles are absent
    from taravln_local.roles.prompt_set import PromptSet

    p = PromptSet()
    assert rm_only[0] == p.translator_system(["RM"]) != p.translator_system(["IR", "ER", "HL", "RR", "RM"])
    # --translator off: no translator request at all; the STL gets the original instruction
    assert not any(str(r.body["messages"][-1]["content"]).startswith("<before_instruction>") for r in after_off)
    stl_users = [r.body["messages"][-1]["content"] for r in after_off
                 if isinstance(r.body["messages"][-1]["content"], str)]
    assert stl_users and all("uh walk forward to the red barrel" in u for u in stl_users)
    ra = read_results(tmp_path / "rm")
    rb = read_results(tmp_path / "off")
    assert ra["config"]["hash"] != rb["config"]["hash"]
    assert "translator_system[RM]" in ra["prompt_hashes"]


def test_a_server_that_keeps_failing_aborts_episodes_and_the_run_completes(tmp_path, capsys):
    ds = _dataset(tmp_path, 3)
    with ChatServer(responder=lambda body: Reply.status_code(503)) as server:
        rc = main(["run", "--dataset", str(ds), "--output_path", str(tmp_path / "o"), "--model", "openai",
                   "--bertscore", "off", "--model_args",
                   f"base_url={server.base_url},model=m,max_retries=1,backoff=0.01,concurrency=3"])
        n_requests = len(server.chat_requests)
    assert rc == 0
    recs = read_samples(tmp_path / "o")
    assert [r["status"] for r in recs] == ["aborted"] * 3
    assert all("translator" in r["abort_reason"] and "HTTP 503" in r["abort_reason"] for r in recs)
    assert n_requests == 3 * 2  # one try + one retry per episode, then given up
    assert all(r["abort_transient"] is True for r in recs)
    res = read_results(tmp_path / "o")
    assert res["n-samples"]["aborted"] == 3 and res["results"]["all"]["SR"] is None

    # the server comes back: the same command retries exactly the episodes the backend gave up on
    capsys.readouterr()
    with ChatServer(responder=scripted_models) as server:
        rc = main(["run", "--dataset", str(ds), "--output_path", str(tmp_path / "o"), "--model", "openai",
                   "--bertscore", "off", "--model_args",
                   f"base_url={server.base_url},model=m,max_retries=1,backoff=0.01,concurrency=3"])
    assert rc == 0 and "retrying 3 episodes a backend gave up on" in capsys.readouterr().err
    res = read_results(tmp_path / "o")
    assert res["n-samples"]["aborted"] == 0 and res["n-samples"]["effective"] == 3


def test_a_request_the_server_rejects_is_final_and_not_retried_on_resume(tmp_path, capsys):
    """A 400 is the request's fault and would repeat: the episodes abort as not transient, and the same
    command run again does not send them again (before issue 7 every error was transient)."""
    ds = _dataset(tmp_path, 2)

    def command(server):
        return ["run", "--dataset", str(ds), "--output_path", str(tmp_path / "o"), "--model", "openai",
                "--bertscore", "off", "--model_args",
                f"base_url={server.base_url},model=m,max_retries=3,backoff=0.01,concurrency=2"]

    with ChatServer(responder=lambda body: Reply.status_code(400, '{"error": {"message": "unknown field"}}')) as server:
        assert main(command(server)) == 0
        n_requests = len(server.chat_requests)
    recs = read_samples(tmp_path / "o")
    assert n_requests == 2  # one try per episode: a 400 is not retried
    assert [r["status"] for r in recs] == ["aborted"] * 2
    assert all("HTTP 400" in r["abort_reason"] and "unknown field" in r["abort_reason"] for r in recs)
    assert all(not r["abort_transient"] for r in recs)

    capsys.readouterr()
    with ChatServer(responder=scripted_models) as server:
        assert main(command(server)) == 0
        assert server.chat_requests == []  # nothing to redo
    assert "retrying" not in capsys.readouterr().err
