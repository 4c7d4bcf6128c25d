"""The guided field a vLLM reads depends on its version (``GET /version``), and an answer the server did not
constrain is never recorded as guided. Against the scripted server; the real vLLM is in test_vllm_server.py."""

from __future__ import annotations

import logging

import pytest

from chat_server import ChatServer, Reply
from taravln_local.answer_grammar import ANSWER_FORMATS
from taravln_local.backends.base import BackendError, GenerationConfig
from taravln_local.backends.grammar_check import under_grammar
from taravln_local.backends.openai_guidance import field_name, guided_fields, vllm_version
from taravln_local.messages import Conversation
from taravln_local.roles import Navigator, PromptSet, SubtaskListBuilder, Translator

PROMPTS = PromptSet()
FAST = {"max_retries": "0", "backoff": "0.01", "timeout": "10"}
GUIDED_FIELDS = {"structured_outputs", "guided_regex", "regex", "grammar", "response_format"}

#: one answer per stage that its grammar allows
ANSWERS = {
    "translate": "<thought>The person wants the gate.</thought>\n<after_instruction>Walk to the gate.</after_instruction>",
    "stl": ('<subtask_list>\n[\n  {"step": 1, "subtask": "walk", "start_condition": "always", "end_condition": "near"},\n'
            '  {"step": 2, "subtask": "stop", "start_condition": "near", "end_condition": "there"}\n]\n</subtask_list>'),
    "decide": "<action>[FORWARD]</action>\n<state>Subtask NO.1 changes from pending to doing</state>",
}
FREE = "Sure! I would walk forward towards the gate and then stop."


def honouring(field: str):
    """A responder that applies the grammar only when the request carries ``field`` (as a real engine
    ignores a field it does not read) and answers free text otherwise."""
    def respond(body: dict) -> Reply:
        if field not in body:
            return Reply.ok(FREE)
        sent = body[field]["regex"] if field == "structured_outputs" else body[field]
        [stage] = [s for s, fmt in ANSWER_FORMATS.items() if fmt.regex() == sent]
        return Reply.ok(ANSWERS[stage])
    return respond


def backend_for(chat: ChatServer, **args: str):
    from taravln_local.backends.openai_chat import create

    return create({"base_url": chat.base_url, "model": "m", **FAST, **args},
                  frozenset({"translate", "stl", "decide"}))


def ask(backend, stage: str):
    conv = Conversation(system="s", user="u", meta={"stage": stage, "episode_id": "farm_1"})
    [gen] = backend.chat([conv], GenerationConfig(max_new_tokens=64, answer_format=ANSWER_FORMATS[stage]))
    return gen


@pytest.mark.parametrize("payload, expected", [
    ({"version": "0.11.2"}, (0, 11, 2)), ({"version": "0.32.0+cpu"}, (0, 32, 0)), ({"version": "v0.9.1rc2"}, (0, 9, 1)),
    ({"version": "0.12"}, (0, 12)), ({"version": "dev"}, None), ({"version": 12}, None), ([], None), (None, None),
])
def test_vllm_version_is_read_from_its_version_route(payload, expected):
    assert vllm_version(payload) == expected


def test_below_0_12_vllm_reads_guided_regex_and_later_ones_structured_outputs():
    fmt = ANSWER_FORMATS["decide"]
    assert guided_fields("vllm", fmt, (0, 11, 2)) == {"guided_regex": fmt.regex()}
    for version in [(0, 12, 0), (0, 32, 0), None]:  # None: no /version answer -> the current field
        assert guided_fields("vllm", fmt, version) == {"structured_outputs": {"regex": fmt.regex()}}
    assert field_name("vllm", (0, 10)) == "guided_regex" and field_name("sglang", (0, 10)) == "regex"


@pytest.mark.parametrize("version, field", [("0.11.2", "guided_regex"), ("0.12.0", "structured_outputs"),
                                            ("0.32.0+cpu", "structured_outputs"), (None, "structured_outputs")])
@pytest.mark.parametrize("server_arg", [{"server": "vllm"}, {}])
def test_the_field_that_version_reads_is_sent_and_its_answers_are_guided(version, field, server_arg):
    with ChatServer(owned_by="vllm", version=version, responder=honouring(field)) as srv, \
            backend_for(srv, **server_arg) as backend:
        gens = {stage: ask(backend, stage) for stage in ANSWERS}
        bodies = [r.body for r in srv.chat_requests]
        asked_version = [r.path for r in srv.requests if r.method == "GET"]
    assert all(set(body) & GUIDED_FIELDS == {field} for body in bodies)
    assert "/version" in asked_version and all(g.extra["guided"] for g in gens.values())
    assert Translator(PROMPTS, []).parse(gens["translate"].text).after_instruction == "Walk to the gate."
    assert [i["subtask"] for i in SubtaskListBuilder(PROMPTS).parse(gens["stl"].text)] == ["walk", "stop"]
    assert Navigator(PROMPTS).parse(gens["decide"].text).action == "[FORWARD]"


def test_an_answer_the_server_did_not_constrain_is_recorded_unguided_with_one_warning(caplog):
    # the server says 0.11 (so guided_regex goes out) but reads only structured_outputs: a mismatched engine
    with ChatServer(owned_by="vllm", version="0.11.0", responder=honouring("structured_outputs")) as srv, \
            backend_for(srv) as backend, caplog.at_level(logging.WARNING, "taravln_local.backends.openai_chat"):
        gens = [ask(backend, stage) for stage in ("translate", "decide", "decide")]
    assert [g.extra["guided"] for g in gens] == [False, False, False] and all(g.error is None for g in gens)
    assert all(g.text == FREE for g in gens)  # the answer itself is kept: the episode decides what it is worth
    warned = [r.getMessage() for r in caplog.records if "outside its grammar" in r.getMessage()]
    assert len(warned) == 1 and "vllm 0.11.0" in warned[0] and "guided_regex" in warned[0]


def test_json_schema_answers_are_guided_when_they_have_the_schema_shape():
    with ChatServer(responder=lambda body: Reply.ok('{"thought": "t", "after_instruction": "Go."}')) as srv, \
            backend_for(srv, server="openai") as backend:
        assert ask(backend, "translate").extra["guided"] is True
        srv.push(Reply.ok("Go."))
        assert ask(backend, "translate").extra["guided"] is False


@pytest.mark.parametrize("stage", sorted(ANSWERS))
def test_grammar_check_takes_whole_answers_and_budget_cut_starts_of_them(stage):
    fmt, answer = ANSWER_FORMATS[stage], ANSWERS[stage]
    assert under_grammar(fmt, answer, "stop")
    assert all(under_grammar(fmt, answer[:n], "length") for n in range(len(answer) + 1))
    assert not under_grammar(fmt, answer[:-1], "stop")  # a finished answer must be whole
    assert not under_grammar(fmt, answer + " and more", "length")
    assert not under_grammar(fmt, FREE, "stop") and not under_grammar(fmt, FREE[:20], "length")


def test_extra_body_may_not_carry_the_legacy_field():
    from taravln_local.backends.openai_chat import create

    with pytest.raises(BackendError, match="guided_regex"):
        create({"model": "m", "extra_body": '{"guided_regex": "x"}'}, frozenset({"translate"}))
