"""Hostile model answers (issue 7, item 2 and linear-time parsing): every parser returns its result or raises
EpisodeAborted -- with the exception the authors' code would raise, in faithful mode -- and reads answers far
past the runner's 32,000-character cap in linear time. The rewritten scans are proven equal to the patterns
or code they replace on thousands of random near-miss answers."""

from __future__ import annotations

import json
import random
import re
import time
from typing import Any

import pytest

from a2a_builders import write_episode
from helpers import samples_by_id
from taravln_local.errors import EpisodeAborted
from taravln_local.eval.cli import main
from taravln_local.reasoning import strip_think
from taravln_local.roles import Navigator, PromptSet, SubtaskListBuilder, SubtaskTracker, Translator
from taravln_local.roles.json_scan import MAX_JSON_DEPTH, first_list_or_object, too_deep
from taravln_local.roles.navigator import user_text
from taravln_local.roles.subtask_state import MAX_CHANGES, REJECTED_TEXT_CHARS
from taravln_local.roles.subtasks import MAX_SUBTASKS, authors_subtask_list
from taravln_local.roles.translator import clean_corrected, join_lines

MODES = ("faithful", "corrected")


@pytest.fixture(scope="module")
def prompts() -> PromptSet:
    return PromptSet()


def tagged(body: str) -> str:
    return f"<thought>t</thought><subtask_list>{body}</subtask_list>"


def aborted(fn) -> EpisodeAborted:
    with pytest.raises(EpisodeAborted) as info:
        fn()
    return info.value


# ----------------------------------------------------------------------------- the subtask list


def test_brackets_nested_thousands_deep_abort(prompts):
    """Was: RecursionError out of json.loads, in both modes (the runner only catches EpisodeAborted)."""
    text = tagged("[" * 5000 + "]" * 5000)
    exc = aborted(lambda: SubtaskListBuilder(prompts, "faithful").parse(text, "farm_1"))
    assert exc.upstream_exception == "RecursionError"  # the authors' json.loads dies the same way
    assert exc.reason.startswith("farm_1: STL parse failed: ")
    exc = aborted(lambda: SubtaskListBuilder(prompts, "corrected").parse(text))
    assert exc.upstream_exception is None and "no non-empty JSON list of objects" in exc.reason


def test_a_field_nested_past_the_limit(prompts):
    deep = "[" * (MAX_JSON_DEPTH - 1) + "]" * (MAX_JSON_DEPTH - 1)  # the list and its object add two levels
    fits = '[{"step": 1, "subtask": ' + deep[1:-1] + "}]"
    too = '[{"step": 1, "subtask": ' + deep + "}]"
    for mode in MODES:
        assert SubtaskListBuilder(prompts, mode).parse(tagged(fits))[0]["step"] == 1
    exc = aborted(lambda: SubtaskListBuilder(prompts, "faithful").parse(tagged(too)))
    assert exc.upstream_exception is None  # the authors would run it (Q33)
    assert f"nested more than {MAX_JSON_DEPTH} levels deep" in exc.reason
    exc = aborted(lambda: SubtaskListBuilder(prompts, "corrected").parse(tagged(too)))
    assert exc.reason.endswith(f"(1 nested more than {MAX_JSON_DEPTH} levels deep skipped)")
    # corrected skips it and reads on
    assert SubtaskListBuilder(prompts, "corrected").parse(f'{too} [{{"step": 2}}]') == [{"step": 2}]


def test_integers_longer_than_python_converts(prompts):
    """Was: ValueError (int string limit) out of json.loads, and out of the corrected step coercion."""
    digits = "1" + "0" * 5000
    bare, quoted = tagged(f'[{{"step": {digits}, "subtask": "a"}}]'), tagged(f'[{{"step": "{digits}", "subtask": "a"}}]')
    assert aborted(lambda: SubtaskListBuilder(prompts, "faithful").parse(bare)).upstream_exception == "ValueError"
    assert SubtaskListBuilder(prompts, "faithful").parse(quoted) == [{"step": digits, "subtask": "a"}]  # nothing validated
    for text in (bare, quoted):
        assert SubtaskListBuilder(prompts, "corrected").parse(text) == [{"step": 1, "subtask": "a"}]  # the position


@pytest.mark.parametrize("value,faithful,corrected", [
    ("1e999", float("inf"), 1), ("-Infinity", float("-inf"), 1), ("true", True, 1), ('{"n": 2}', {"n": 2}, 2),
    ("[3]", [3], 3), ("null", None, 1),
])
def test_odd_step_values(prompts, value, faithful, corrected):
    text = tagged(f'[{{"step": {value}, "subtask": "a"}}]')
    assert SubtaskListBuilder(prompts, "faithful").parse(text) == [{"step": faithful, "subtask": "a"}]
    assert SubtaskListBuilder(prompts, "corrected").parse(text) == [{"step": corrected, "subtask": "a"}]


def test_json_escaped_surrogates_become_replacement_characters(prompts):
    """Was: the escape decoded to a lone surrogate, the navigator prompt could not be UTF-8 encoded and every
    request of the episode failed ('unexpected UnicodeEncodeError' from the openai backend)."""
    text = tagged('[{"step": 1, "subtask": "walk \\ud800 on", "\\udfff": "x"}]')
    for mode in MODES:
        stl = SubtaskListBuilder(prompts, mode).parse(text)
        assert stl == [{"step": 1, "subtask": "walk \ufffd on", "\ufffd": "x"}]
        user_text(SubtaskTracker(stl, mode).merged("0'0")).encode("utf-8")


def test_subtask_count(prompts):
    items = ",".join(f'{{"step":{i}}}' for i in range(1, 2201))  # about the most the 32,000-character cap allows
    assert len(tagged(f"[{items}]")) < 32_000
    assert len(SubtaskListBuilder(prompts, "faithful").parse(tagged(f"[{items}]"))) == 2200  # the authors' behaviour
    exc = aborted(lambda: SubtaskListBuilder(prompts, "corrected").parse(tagged(f"[{items}]")))
    assert exc.reason.endswith(f"2200 subtasks, more than {MAX_SUBTASKS}")
    fits = ",".join(f'{{"step": {i}}}' for i in range(1, MAX_SUBTASKS + 1))
    assert len(SubtaskListBuilder(prompts, "corrected").parse(tagged(f"[{fits}]"))) == MAX_SUBTASKS


@pytest.mark.parametrize("depth", [3000, 985])
def test_a_run_records_the_abort_and_goes_on(tmp_path, depth):
    """End to end: the episode with the hostile list is aborted, the other is scored. Was: a traceback -- at
    3,000 levels from json.loads, at 985 (which json.loads still decodes) from json.dumps writing it later."""
    ds = tmp_path / "ds"
    labels = [(0, 5.0, "[FORWARD]"), (5.0, 999, "[STOP]")]
    good = '<subtask_list>[{"step": 1, "subtask": "a", "start_condition": "always", "end_condition": "b"}]</subtask_list>'
    decide = {f"{k // 5}'{k % 5 * 2}": "<action>[FORWARD]</action><state>Subtask NO.1 keeps state of pending</state>"
              for k in range(30)}
    answers = {}
    field = "[" * depth + "]" * depth
    for eid, stl in (("farm_1", tagged(f'[{{"step": 1, "subtask": {field}}}]')), ("farm_2", good)):
        write_episode(ds, eid, labels, instruction="walk to the barrel")
        answers[eid] = {"translator": "<after_instruction>Go.</after_instruction>", "stl": stl, "decide": decide}
    responses = tmp_path / "r.json"
    responses.write_text(json.dumps(answers))
    out = tmp_path / "o"
    assert main(["run", "--dataset", str(ds), "--output_path", str(out), "--model", "replay",
                 "--model_args", f"responses={responses}", "--bertscore", "off"]) == 0
    records = samples_by_id(out)
    assert records["farm_1"]["status"] == "aborted" and "nest" in records["farm_1"]["abort_reason"]
    if depth == 3000:
        assert records["farm_1"]["upstream_exception"] == "RecursionError"  # where the authors' json.loads dies too
    assert records["farm_2"]["status"] == "ok"


# ----------------------------------------------------------------------------- the subtask states


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("step", [[1], {"n": 1}])
def test_a_step_that_cannot_be_a_key_aborts_before_the_first_step(mode, step):
    """Was: TypeError (unhashable type) out of merged(); the authors' merge_stl_and_state raises it too."""
    exc = aborted(lambda: SubtaskTracker([{"step": step}], mode, episode_id="farm_1"))
    assert exc.upstream_exception == "TypeError" and exc.reason.startswith("farm_1: STL step is not")


def test_a_nan_step_never_matches_its_state():
    """The authors re-read STL.json and log.json every step, so the two NaNs are distinct objects."""
    tracker = SubtaskTracker([{"step": float("nan")}, {"step": 2}])
    assert [s["state"] for s in tracker.merged("0'0")] == ["unknown", "pending"]


def test_a_step_number_of_thousands_of_digits():
    """Was: ValueError (int string limit) out of apply(), in both modes."""
    text = "Subtask NO." + "1" * 5000 + " changes from pending to doing"
    tracker = SubtaskTracker([{"step": 1}], episode_id="farm_1")
    exc = aborted(lambda: tracker.apply(text, "0'0", "0'2"))
    assert exc.upstream_exception == "ValueError" and exc.reason == "farm_1: state at 0'0: NO. followed by 5000 digits"
    tracker = SubtaskTracker([{"step": 1}], "corrected")
    tracker.apply(text, "0'0", "0'2")
    assert tracker.log[-1]["subtask_list"] == [{"step": 1, "state": "pending"}]
    assert tracker.rejections[0]["reason"] == "no subtask NO.111111111... (5000 digits)"


def test_rejections_stay_small():
    """Was: 36,350 rejections, each with the whole 32,000-character state -- a 1.2 GB record in 24 s."""
    state = ("Subtask NO.7 changes from pending to doing. " * 800)[:32_000]
    tracker = SubtaskTracker([{"step": 1}, {"step": 7}], "corrected")
    times = [f"{k // 5}'{k % 5 * 2}" for k in range(51)]
    for now, nxt in zip(times, times[1:]):
        tracker.apply(state, now, nxt)
    # each step: one for the cut, one per change read -- but the very first change, which is applied
    assert len(tracker.rejections) == 50 * (1 + MAX_CHANGES) - 1
    assert tracker.rejections[0]["reason"].endswith(f"change phrases after the first {MAX_CHANGES} ignored")
    assert max(len(r["state"]) for r in tracker.rejections) == REJECTED_TEXT_CHARS
    assert len(json.dumps(tracker.rejections)) < 200_000
    assert tracker.log[1]["subtask_list"][1] == {"step": 7, "state": "doing"}


# ----------------------------------------------------------------------------- linear time

CAP = 32_000
BIG = 5 * CAP  # five times what the runner lets through: a quadratic parser takes 25 times longer than at the cap


def _fill(unit: str, n: int = BIG) -> str:
    return (unit * (n // len(unit) + 1))[:n]


HOSTILE = [  # (name, parser, answer); the figures are the replaced code's at the 32,000-character cap
    ("unclosed list tags", "stl", _fill("<subtask_list>[")),  # faithful pattern: 0.34 s
    ("near-miss closings", "stl", _fill("<subtask_list>[] </subtask_lis")),  # 0.30 s
    ("empty lists", "stl", _fill("[,]")),  # corrected: 30 s
    ("open braces", "stl", "{" * BIG),  # corrected: 1.0 s
    ("small lists", "stl", _fill("[1],")),  # corrected: 0.8 s
    ("list-object starts", "stl", _fill("[{")),  # corrected: 0.5 s
    ("keys", "stl", _fill('{"a":')),
    ("strings", "stl", _fill('["')),
    ("trailing commas", "stl", "[" + _fill(",]", BIG - 1)),
    ("deep", "stl", "[" * BIG),
    ("unclosed think", "stl", _fill("<think>")),  # strip_think: 0.5 s
    ("unclosed think", "navigator", _fill("<think>")),
    ("spaces", "translator", "<after_instruction>a" + " " * BIG + "b</after_instruction>"),  # clean(): 1.0 s
    ("quotes", "translator", "<after_instruction>" + '"' * BIG + "</after_instruction>"),
    ("padded tags", "navigator", "<action><state><thought>" + " " * BIG),
    ("bracketed actions", "navigator", "<action>" + _fill("[LEFT_-_ ") + "</action>"),
    ("change phrases", "tracker", _fill("Subtask NO.1 changes from pending to doing ")),
    ("digits", "tracker", "change NO." + "1" * BIG),
    ("no no", "tracker", "change " + _fill("no. 1 ")),
]


@pytest.mark.parametrize("name,parser,text", HOSTILE, ids=[f"{p}-{n}" for n, p, _ in HOSTILE])
@pytest.mark.parametrize("mode", MODES)
def test_parsers_are_linear_on_hostile_answers(prompts, mode, name, parser, text):
    """Five times the cap: linear code reads these in a few hundredths of a second; the code it replaced
    needed 25 times its time at the cap (8 s to 750 s). The bound is generous on purpose."""
    call = {
        "stl": lambda: SubtaskListBuilder(prompts, mode).parse(text),
        "translator": lambda: Translator(prompts, ["IR"], mode).parse(text),
        "navigator": lambda: Navigator(prompts, mode).parse(text),
        "tracker": lambda: SubtaskTracker([{"step": 1}], mode).apply(text, "0'0", "0'2"),
    }[parser]
    started = time.perf_counter()
    try:
        call()
    except EpisodeAborted:
        pass
    assert time.perf_counter() - started < 2.5


# ----------------------------------------------------------------------------- equal to what they replace


def _random_texts(pieces: list[str], count: int, seed: int, most: int = 14) -> list[str]:
    rng = random.Random(seed)
    return ["".join(rng.choice(pieces) for _ in range(rng.randint(0, most))) for _ in range(count)]


def _near_misses(template: list[str], pieces: list[str], count: int, seed: int) -> list[str]:
    """The template once or twice, each part kept with probability 0.8, random pieces put between parts."""
    rng = random.Random(seed)
    texts = []
    for _ in range(count):
        parts = []
        for _ in range(rng.randint(1, 2)):
            for part in template:
                parts += [rng.choice(pieces) for _ in range(rng.choice((0, 0, 1, 2)))]
                if rng.random() < 0.8:
                    parts.append(part)
        texts.append("".join(parts))
    return texts


def test_the_faithful_list_scan_is_the_authors_pattern():
    pattern = re.compile(r"<subtask_list>\s*(\[.*?\])\s*</subtask_list>", re.DOTALL)
    pieces = ["<subtask_list>", "</subtask_list>", "<SUBTASK_LIST>", "[", "]", "[]", " ", "\n", "\u00a0", "\x1c",
              "x", "{}", "<subtask_list", "</subtask_list", "] ", "<", ">"]
    template = ["<subtask_list>", " \n", "[", '{"step": 1}', "]", "\u2003", "</subtask_list>"]
    texts = _random_texts(pieces, 4000, seed=11) + _near_misses(template, pieces, 6000, seed=12)
    found = 0
    for text in texts:
        match = pattern.search(text)
        assert authors_subtask_list(text) == (match.group(1) if match else None), text
        found += match is not None
    assert found > 1000  # the comparison covers matches, not only misses


def _old_first_json_value(body: str) -> Any:
    """The corrected search as it was (quadratic; raised RecursionError/ValueError on hostile input)."""
    trailing = re.compile(r",(\s*[\]}])")

    def decode_at(start: int) -> Any:
        for candidate in (body[start:], trailing.sub(r"\1", body[start:])):
            try:
                return json.JSONDecoder().raw_decode(candidate)[0]
            except json.JSONDecodeError:
                continue
        return None

    for opener in "[{":
        for start, char in enumerate(body):
            if char != opener:
                continue
            if opener == "{" and body.count("[", 0, start) > body.count("]", 0, start):
                continue
            value = decode_at(start)
            if opener == "[" and isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
                return value
            if opener == "{" and isinstance(value, dict):
                return value
    return None


def test_the_corrected_search_is_the_old_one_without_its_cost():
    pieces = ["[", "]", "{", "}", "[{", "[{}", '[{"step": 1}', '{"step": 2}]', '{"a": [1, 2]}', '"', '"x"', ",", ", ",
              ",]", ",}", ":", " ", "\n", "\\", '\\"', "1", "[FORWARD]", "[1]", "null", '{"subtask_list": [', '"k": ', "x"]
    template = ["[FORWARD] ", "[", '{"step": 1, "subtask": "a"}', ", ", '{"step": 2, "x": [1, {"y": 2}]}', ",", "]"]
    texts = _random_texts(pieces, 4000, seed=7, most=10) + _near_misses(template, pieces, 4000, seed=8)
    kinds = {"list": 0, "dict": 0, "NoneType": 0}
    for text in texts:
        expected = _old_first_json_value(text)
        assert first_list_or_object(text) == (expected, 0), text
        kinds[type(expected).__name__] += 1
    assert min(kinds.values()) > 500, kinds


def _deepest_from(text: str, start: int) -> int:
    """Brute force for one start: a JSON string lexer from ``start`` counting bracket depth until the value
    there closes or a backslash appears outside a string."""
    depth = deepest = 0
    inside = escaped = False
    for char in text[start:]:
        if escaped:
            escaped = False
        elif inside:
            if char == "\\":
                escaped = True
            elif char == '"':
                inside = False
        elif char == "\\":
            break
        elif char == '"':
            inside = True
        elif char in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif char in "]}":
            depth -= 1
            if depth == 0:
                break
    return deepest


def _depth(value: Any) -> int:
    if isinstance(value, list):
        return 1 + max(map(_depth, value), default=0)
    if isinstance(value, dict):
        return 1 + max(map(_depth, value.values()), default=0)
    return 0


def test_the_depth_scan_is_the_brute_force_one_for_every_start():
    """Exact for each start, and a start it does not name never decodes deeper than the limit."""
    pieces = ["[", "]", "{", "}", '"', "\\", "x", "[[", "]]", '"["', '"]"', '\\"', '"a":', ",", "1", "[]", "{}"]
    decoded = 0
    for limit in (1, 2, 3):
        for text in _random_texts(pieces, 3000, seed=limit, most=16):
            starts = [i for i, c in enumerate(text) if c in "[{"]
            flagged = too_deep(text, starts, limit)
            assert flagged == {s for s in starts if _deepest_from(text, s) > limit}, (text, limit)
            for start in set(starts) - flagged:
                try:
                    value = json.JSONDecoder().raw_decode(text[start:])[0]
                except json.JSONDecodeError:
                    continue
                assert _depth(value) <= limit, (text, start)
                decoded += 1
    assert decoded > 3000


def test_join_lines_is_the_authors_substitution():
    pieces = [" ", "\n", "\t", "\r", "\u00a0", "\u2028", "\x1c", "\x85", "a", "b.", "\n\n", "  "]
    for text in _random_texts(pieces, 8000, seed=3, most=12):
        assert join_lines(text) == re.sub(r"\s*\n\s*", " ", text), repr(text)


def _old_clean_corrected(s: str) -> str:
    s = re.sub(r"\s*\n\s*", " ", s.strip())
    s = re.sub(r"^(?:(?:\d+[.)]|[-*•])\s+)+", "", s)
    pairs = {'"': '"', "“": "”", "'": "'", "‘": "’", "`": "`"}
    while len(s) >= 2 and pairs.get(s[0]) == s[-1]:
        s = s[1:-1].strip()
    if s and not re.search(r"[.!?][\"'”’)\]]*$", s):
        s += "."
    return s


def test_quote_unwrapping_is_the_old_loop():
    pieces = ['"', "'", "“", "”", "‘", "’", "`", " ", "\n", "a", ".", "1. ", "- "]
    for text in _random_texts(pieces, 8000, seed=4, most=10):
        assert clean_corrected(text) == _old_clean_corrected(text), repr(text)


def test_strip_think_is_the_old_substitution():
    def old(text: str) -> str:
        text = re.sub(r"<think>.*?</think>", "", text, flags=re.DOTALL | re.IGNORECASE)
        closes = list(re.finditer(r"</think>", text, re.IGNORECASE))
        if closes:
            text = text[closes[-1].end():]
        opened = re.search(r"<think>", text, re.IGNORECASE)
        if opened:
            text = text[: opened.start()]
        return text.strip()

    pieces = ["<think>", "</think>", "<THINK>", "</Think>", "<think", "</think", "x", " ", "\n", "<action>", ">"]
    for text in _random_texts(pieces, 8000, seed=9):
        assert strip_think(text) == old(text), text
