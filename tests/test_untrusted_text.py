"""Text UTF-8 cannot hold -- a lone surrogate from a model's answer or a dataset file -- never crashes a
run, a resume or ``score``, and nothing is lost: model text is sanitised (and the replacements counted) as it
leaves the backend, any other such text is stored as JSON escapes and read back unchanged."""

from __future__ import annotations

import json

from a2a_builders import write_episode
from helpers import read_samples
from taravln_local.eval.cli import main
from taravln_local.text_safety import sanitize

LABELS = [(0, 0.4, "[WAIT]"), (0.4, 5.0, "[FORWARD]"), (5.0, 999, "[STOP]")]
STL = '<subtask_list>[{"step": 1, "subtask": "walk \ud83d", "start_condition": "always", "end_condition": "b"}]</subtask_list>'


def test_sanitize_replaces_and_counts():
    assert sanitize("a\ud800b\udfffc") == ("a\ufffdb\ufffdc", 2)
    assert sanitize("fine 🚜 text") == ("fine 🚜 text", 0)  # a real astral character is one code point


def test_lone_surrogates_in_answers_and_data_do_not_crash_or_get_lost(tmp_path):
    ds = tmp_path / "ds"
    write_episode(ds, "farm_1", LABELS, instruction="walk \udc80 to the barrel")
    decide = {f"{k // 5}'{k % 5 * 2}": "<thought>odd \ud800 char</thought><action> [FORWARD] </action>"
              "<state> Subtask NO.1 keeps state of pending </state>" for k in range(30)}
    responses = tmp_path / "r.json"
    responses.write_text(json.dumps({"farm_1": {"translator": "<after_instruction>Go \udcff.</after_instruction>",
                                                "stl": STL, "decide": decide}}))
    out = tmp_path / "o"
    args = ["run", "--dataset", str(ds), "--output_path", str(out), "--model", "replay",
            "--model_args", f"responses={responses}", "--bertscore", "off", "--export_upstream"]
    assert main(args) == 0
    [rec] = read_samples(out)
    assert rec["status"] == "ok"
    assert rec["after_instruction"] == "Go \ufffd." and rec["translator_generation"]["replaced_code_points"] == 1
    assert rec["subtask_list"][0]["subtask"] == "walk \ufffd" and rec["stl_generation"]["replaced_code_points"] == 1
    assert rec["steps"][0]["thought"] == "odd \ufffd char" and rec["steps"][0]["generation"]["replaced_code_points"] == 1
    assert rec["before_instruction"] == "walk \udc80 to the barrel"  # the dataset's text, kept as it was
    before = (out / "samples_a2a.jsonl").read_bytes()
    assert main(args) == 0 and (out / "samples_a2a.jsonl").read_bytes() == before  # resume: nothing redone
    exported = json.loads((out / "runs" / "taravln_local" / "farm_1" / "after_instruction.json").read_text())
    assert exported[0]["before_instruction"] == "walk \udc80 to the barrel"
    assert main(["score", "--dataset", str(ds), "--runs", str(out), "--output_path", str(tmp_path / "s")]) == 0
    [again] = read_samples(tmp_path / "s")
    assert again == rec


def _reference(text, name, padded, ignore_case):
    """The authors' pattern itself (fine on short texts)."""
    import re

    pad = r"\s*" if padded else ""
    flags = re.DOTALL | (re.IGNORECASE if ignore_case else 0)
    match = re.search(f"<{name}>{pad}(.*?){pad}</{name}>", text, flags)
    return match.group(1) if match else None


def test_tag_reading_is_the_authors_pattern_without_its_backtracking():
    import random

    from taravln_local.roles.tags import first_tag

    rng = random.Random(5)
    pieces = ["<action>", "</action>", "<ACTION>", "</Action>", " ", "  ", "\n", "\t", "\u00a0", "\x1c", "x",
              "[STOP]", "<", ">", "/", "action", "<action", "</action"]
    for _ in range(4000):
        text = "".join(rng.choice(pieces) for _ in range(rng.randint(0, 14)))
        for padded in (True, False):
            for ignore_case in (True, False):
                assert first_tag(text, "action", padded=padded, ignore_case=ignore_case) == \
                       _reference(text, "action", padded, ignore_case), (text, padded, ignore_case)
    # the pattern needs ~2.7 s for 2,000 spaces after an unclosed tag, and grows cubically; this is instant
    assert first_tag("<action>" + " " * 20_000 + "x", "action", padded=True) is None
    assert first_tag("<state>" + " \n" * 10_000 + "keep" + " " * 10_000 + "</state>", "state", padded=True) == "keep"


def test_a_huge_answer_is_cut_and_the_cut_recorded(tmp_path):
    """A 1 MB answer (a runaway decode, a hostile server, a hand-made replay file) is cut at the backend edge:
    the parsers see the first MAX_ANSWER_CHARS, the record says how much was dropped, the samples line stays small."""
    from taravln_local.text_safety import MAX_ANSWER_CHARS, cap

    assert cap("x" * 10, 4) == ("xxxx", 6) and cap("short") == ("short", 0)
    ds = tmp_path / "ds"
    write_episode(ds, "farm_1", LABELS, instruction="walk to the barrel")
    huge = "<thought>" + "blah " * 200_000 + "</thought><action>[FORWARD]</action>"
    decide = {f"{k // 5}'{k % 5 * 2}": huge if k == 0 else
              "<thought>t</thought><action>[FORWARD]</action><state>Subtask NO.1 keeps state of pending</state>"
              for k in range(30)}
    responses = tmp_path / "r.json"
    responses.write_text(json.dumps({"farm_1": {"translator": "<after_instruction>Go.</after_instruction>",
                                                "stl": STL, "decide": decide}}))
    out = tmp_path / "o"
    assert main(["run", "--dataset", str(ds), "--output_path", str(out), "--model", "replay", "--protocol",
                 "corrected", "--model_args", f"responses={responses}", "--bertscore", "off"]) == 0
    line = (out / "samples_a2a.jsonl").read_text(encoding="utf-8")
    rec = json.loads(line)
    first = rec["steps"][0]
    assert first["generation"]["truncated_chars"] == len(huge) - MAX_ANSWER_CHARS
    assert len(first["raw"]) == MAX_ANSWER_CHARS
    assert "truncated_chars" not in rec["steps"][1]["generation"]
    assert len(line) < 3 * MAX_ANSWER_CHARS


def test_a_dataset_instruction_with_a_lone_surrogate_reaches_a_server(tmp_path):
    """No HTTP body (or tokenizer) can carry a lone surrogate: the conversation replaces it as it is made, so the
    episode is scored instead of failing every request as an internal error; the record keeps the dataset's text."""
    from chat_server import ChatServer
    from test_resume_after_kill import scripted_models

    from taravln_local.messages import Conversation, TextPart

    conv = Conversation(system="s\ud800", user=[TextPart("a\udc80b")])
    assert conv.system == "s\ufffd" and conv.user == [TextPart("a\ufffdb")]
    write_episode(tmp_path / "ds", "farm_1", LABELS, instruction="walk \udc80 to the barrel")
    out = tmp_path / "o"
    with ChatServer(responder=scripted_models) as server:
        assert main(["run", "--dataset", str(tmp_path / "ds"), "--output_path", str(out), "--model", "openai",
                     "--model_args", f"base_url={server.base_url},model=m", "--bertscore", "off"]) == 0
    [rec] = read_samples(out)
    assert rec["status"] == "ok" and rec["before_instruction"] == "walk \udc80 to the barrel"
