"""Fuzzing every parser of model text (issue 7, item 4): whatever a model or a server sends, each parser returns
its declared type -- or raises EpisodeAborted -- within a time bound, in both modes, and what it returns can be
sent to a server and stored (UTF-8, JSON).

Answers are drawn from: arbitrary Unicode (lone surrogates, NUL, astral characters included); near misses
assembled from the real tag names, action spellings, state phrases and JSON fragments; nested, repeated and
unclosed tags and brackets; huge answers up to the runner's 32,000-character cap; and bytes a server could
send, decoded as a client would (``errors="replace"`` / ``"surrogateescape"``). The rewritten linear scans are
also checked against the patterns they replace on short answers.

The "ci" profile (tests/conftest.py, the default) runs 200 derandomized examples per test;
``HYPOTHESIS_PROFILE=long`` runs 20,000. ``FUZZ_REPORT=file.json`` writes the examples run and the slowest
call per parser there.
"""

from __future__ import annotations

import json
import math
import os
import re
import time
from collections import Counter
from pathlib import Path
from typing import Any, Callable

import pytest
from hypothesis import given
from hypothesis import strategies as st

from taravln_local.actions import ACTIONS
from taravln_local.errors import EpisodeAborted
from taravln_local.reasoning import strip_think
from taravln_local.roles import Navigator, PromptSet, SubtaskListBuilder, SubtaskTracker, Translator
from taravln_local.roles.navigator import Decision, normalize_action, user_text
from taravln_local.roles.subtasks import MAX_SUBTASKS, authors_subtask_list
from taravln_local.roles.tags import first_tag
from taravln_local.roles.translator import Translation, join_lines
from taravln_local.text_safety import MAX_ANSWER_CHARS, dumps

MODES = ("faithful", "corrected")
PER_CALL_S = 1.0  # generous: every parser reads a 32,000-character answer in milliseconds
PROMPTS = PromptSet()

# ----------------------------------------------------------------------------- answers

TAGS = ["thought", "after_instruction", "subtask_list", "action", "state", "think"]
STATE_PHRASES = ["Subtask NO.1 changes from pending to doing", "NO.2 changes from doing to done", "keeps state of doing",
                 "No. 1 change from 'pending' to “doing”", "NO.99999 changes from a to b", "keep", "change", "NO."]
PIECES = (
    [f"<{t}>" for t in TAGS] + [f"</{t}>" for t in TAGS]
    + ["<ACTION>", "</Action>", "<Think>", "<SUBTASK_LIST>", "<action", "</subtask_list", "<", ">", "</", "/>"]
    + ["[FORWARD]", "[LEFT ROTATE]", "[RIGHT ROTATE]", "[STOP]", "forward", "LEFT_ROTATE", "[Forward].", "halt"]
    + STATE_PHRASES
    + ["[", "]", "{", "}", ",", ":", ",]", ",}", '"', '\\"', "\\", '"step": 1', '"step": "2"', '"subtask": "go"',
       '{"step": 1, "subtask": "a", "start_condition": "always", "end_condition": "b"}', "[{", "}]",
       '{"subtask_list": [', "NaN", "-Infinity", "1e999", "true", "null", '"\\ud800"', '"\\u00e9"', "```json", "```"]
    + [" ", "  ", "\n", "\t", "\r\n", "\u00a0", "\u2028", "\x00", "\x1c", "\ufeff", "🚜", "\ud800", "\udcff", "1. ", "'"]
)
CHARS = st.characters(exclude_categories=()) | st.characters(categories=["Cs"]) | st.sampled_from("\x00\n <>[]{}\"\\")

arbitrary = st.text(CHARS, max_size=400)
near_miss = st.lists(st.sampled_from(PIECES) | st.text(CHARS, max_size=8), max_size=60).map("".join)


@st.composite
def nested(draw: Callable) -> str:
    """Tags or brackets nested, repeated or left open, up to thousands deep."""
    opening, closing = draw(st.sampled_from(
        [(f"<{t}>", f"</{t}>") for t in TAGS] + [("[", "]"), ("{", "}"), ('[{"a":', "}]"), ('{"step": [', "]}")]))
    depth = draw(st.sampled_from([2, 40, 1200, 4000]) | st.integers(0, 4000))
    closed = draw(st.integers(0, depth))
    inner = draw(near_miss)
    return (opening * depth + inner + closing * closed)[:MAX_ANSWER_CHARS]


@st.composite
def huge(draw: Callable) -> str:
    """Up to the cap: a short unit repeated, with a real answer before, inside or after it."""
    unit = draw(near_miss.filter(bool) | st.sampled_from(PIECES))
    size = draw(st.sampled_from([2_000, 16_000, MAX_ANSWER_CHARS]) | st.integers(1, MAX_ANSWER_CHARS))
    body = unit * (size // len(unit) + 1)
    answer = draw(near_miss)
    at = draw(st.integers(0, len(body)))
    return (body[:at] + answer + body[at:])[:MAX_ANSWER_CHARS]


server_bytes = st.builds(lambda data, errors: data.decode("utf-8", errors=errors),
                         st.binary(max_size=600), st.sampled_from(["replace", "surrogateescape"]))

answers = st.one_of(arbitrary, near_miss, nested(), huge(), server_bytes)
modes = st.sampled_from(MODES)

# ----------------------------------------------------------------------------- bookkeeping

EXAMPLES: Counter[str] = Counter()
SLOWEST: dict[str, tuple[float, Any]] = {}


def timed(parser: str, call: Callable[[], Any], example: Any = None) -> Any:
    """``call()``'s result, or the EpisodeAborted it raised; counted per parser and held to PER_CALL_S."""
    started = time.perf_counter()
    try:
        result = call()
    except EpisodeAborted as exc:
        result = exc
    elapsed = time.perf_counter() - started
    EXAMPLES[parser] += 1
    if elapsed > SLOWEST.get(parser, (0.0, None))[0]:
        SLOWEST[parser] = (elapsed, example)
    assert elapsed < PER_CALL_S, f"{parser} took {elapsed:.2f} s"
    return result


@pytest.fixture(scope="module", autouse=True)
def report():
    yield
    path = os.environ.get("FUZZ_REPORT")
    if path:
        Path(path).write_text(json.dumps({p: {"examples": n, "slowest_ms": round(SLOWEST[p][0] * 1000, 1),
                                              "slowest_input": SLOWEST[p][1]}
                                          for p, n in sorted(EXAMPLES.items())}, indent=2, ensure_ascii=True))


def sendable(value: Any) -> None:
    """A parsed subtask list goes into every navigator prompt: JSON text that encodes as UTF-8 (no surrogates)."""
    json.dumps(value, ensure_ascii=False).encode("utf-8")


def storable(value: Any) -> None:
    """Tracker state goes into the episode's record, written as text_safety.dumps writes it."""
    assert json.loads(dumps(value).encode("utf-8")) is not None


def aborted_well(exc: EpisodeAborted) -> None:
    assert exc.reason and "\n" not in exc.reason and len(exc.reason) < 1000


# ----------------------------------------------------------------------------- the roles


@given(answers, modes)
def test_translator(text, mode):
    result = timed("Translator.parse", lambda: Translator(PROMPTS, ["IR", "ER"], mode).parse(text), text)
    assert isinstance(result, Translation)
    assert isinstance(result.after_instruction, str) and isinstance(result.thought, str)
    assert isinstance(result.parsed, bool) and result.raw is text
    if mode == "faithful":
        assert result.after_instruction  # the authors' clean() never gives '' (Q24)


@given(answers, modes)
def test_subtask_list(text, mode):
    result = timed("SubtaskListBuilder.parse", lambda: SubtaskListBuilder(PROMPTS, mode).parse(text, "farm_1"), text)
    if isinstance(result, EpisodeAborted):
        aborted_well(result)
        assert result.reason.startswith("farm_1: STL parse failed: ")
        if mode == "corrected":
            assert result.upstream_exception is None
        else:  # what the authors' code raises; none only where it would have run the list (Q33)
            assert result.upstream_exception in {"FileNotFoundError", "RecursionError", "ValueError"} or (
                result.upstream_exception is None and "nested more than" in result.reason)
        return
    assert isinstance(result, list)
    sendable(result)
    if mode == "corrected":
        assert 1 <= len(result) <= MAX_SUBTASKS
        assert all(isinstance(item, dict) and type(item["step"]) is int for item in result)


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(CHARS, max_size=20),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(CHARS, max_size=6), inner, max_size=4),
    max_leaves=20,
)
subtask = st.fixed_dictionaries({"step": st.integers(-1, 9) | json_values},
                                 optional={"subtask": st.text(CHARS, max_size=12), "x": json_values})
subtask_lists = st.lists(st.one_of(subtask, subtask, subtask, json_values), max_size=6)
state_texts = st.one_of(st.none(), st.sampled_from(STATE_PHRASES), near_miss, answers)
given_list = subtask_lists.map(lambda stl: ("list", stl))  # what the tracker may be handed (faithful: anything)
answered_list = st.builds(lambda before, stl, after: ("answer", f"{before}<subtask_list>{json.dumps(stl)}</subtask_list>{after}"),
                          near_miss, subtask_lists, near_miss)
hostile_list = answers.map(lambda text: ("answer", text))
sources = st.sampled_from([given_list, answered_list, hostile_list]).flatmap(lambda kind: kind)  # a third each


@given(sources, st.lists(state_texts, min_size=1, max_size=6), modes)
def test_subtask_tracker(source, states, mode):
    """From a parsed answer or any JSON list, through several steps: states move, the log grows, or the
    episode aborts -- nothing else."""
    kind, value = source
    if kind == "answer":
        try:
            stl = SubtaskListBuilder(PROMPTS, mode).parse(value)
        except EpisodeAborted:
            return
    else:
        stl = value
    tracker = timed("SubtaskTracker()", lambda: SubtaskTracker(stl, mode), repr(stl)[:2000])
    if isinstance(tracker, EpisodeAborted):
        aborted_well(tracker)
        return
    times = [f"{k // 5}'{k % 5 * 2}" for k in range(len(states) + 1)]
    for state, now, nxt in zip(states, times, times[1:]):
        merged = tracker.merged(now)
        assert len(merged) == len(stl) and all(isinstance(item["state"], str) for item in merged)
        prompt = user_text(merged)
        if kind == "answer":
            prompt.encode("utf-8")  # a parsed list always makes a prompt a server can be sent
        outcome = timed("SubtaskTracker.apply", lambda: tracker.apply(state, now, nxt), state)
        if isinstance(outcome, EpisodeAborted):
            aborted_well(outcome)
            assert mode == "faithful" and outcome.upstream_exception
            return
        assert tracker.log[-1]["time"] == nxt
    storable(tracker.log)
    storable(tracker.rejections)


@given(answers, modes)
def test_navigator(text, mode):
    result = timed("Navigator.parse", lambda: Navigator(PROMPTS, mode).parse(text), text)
    assert isinstance(result, Decision) and result.raw is text
    for field in (result.action, result.state, result.thought):
        assert field is None or isinstance(field, str)
    if result.action is not None:
        assert result.action == result.action.strip()


@given(answers)
def test_normalize_action(text):
    result = timed("normalize_action", lambda: normalize_action(text), text)
    assert isinstance(result, str)
    assert result in ACTIONS or result == text.strip()


@given(answers)
def test_strip_think(text):
    result = timed("strip_think", lambda: strip_think(text), text)
    assert isinstance(result, str)
    assert re.search("</?think>", result, re.IGNORECASE) is None


@given(answers, st.sampled_from(TAGS), st.booleans(), st.booleans())
def test_first_tag(text, name, padded, ignore_case):
    result = timed("first_tag", lambda: first_tag(text, name, padded=padded, ignore_case=ignore_case), text)
    assert result is None or isinstance(result, str)


# ----------------------------------------------------------------------------- the linear scans, against the patterns

short = st.one_of(arbitrary.map(lambda t: t[:120]), near_miss.map(lambda t: t[:300]))


@given(short, st.sampled_from(TAGS), st.booleans(), st.booleans())
def test_first_tag_is_the_authors_pattern(text, name, padded, ignore_case):
    pad = r"\s*" if padded else ""
    match = re.search(f"<{name}>{pad}(.*?){pad}</{name}>", text, re.DOTALL | (re.IGNORECASE if ignore_case else 0))
    expected = None if match is None else match.group(1)
    assert first_tag(text, name, padded=padded, ignore_case=ignore_case) == expected


@given(short)
def test_the_faithful_list_scan_is_the_authors_pattern(text):
    match = re.search(r"<subtask_list>\s*(\[.*?\])\s*</subtask_list>", text, re.DOTALL)
    assert authors_subtask_list(text) == (match.group(1) if match else None)


@given(short)
def test_join_lines_is_the_authors_substitution(text):
    assert join_lines(text) == re.sub(r"\s*\n\s*", " ", text)


# --------------------------------------------------------- the folder readers (issue 19): results.json, run_config.json,
# part files and the prepare labels file. Whatever a copied, hand-edited or planted folder holds, each reader
# returns or raises its one-line error type -- nothing else.
import tempfile  # noqa: E402

from hypothesis import HealthCheck, settings  # noqa: E402

from taravln_local.errors import UsageError  # noqa: E402
from taravln_local.outputs.folder_identity import check_output_folder, read_run_config  # noqa: E402
from taravln_local.outputs.json_block import ShapeError  # noqa: E402
from taravln_local.outputs.part_files import RunLog, fold_part_files  # noqa: E402
from taravln_local.outputs.layout import FolderLayout  # noqa: E402
from taravln_local.outputs.results import ResultsFileError, RunResults  # noqa: E402
from taravln_local.outputs.samples import SamplesFile  # noqa: E402
from taravln_local.recordings.labels import read_labels  # noqa: E402

_SCRATCH = Path(tempfile.mkdtemp(prefix="fuzz_folders_"))
#: drawn as a value, written into a file as an integer literal of more digits than Python's int() converts (4,300:
#: ``sys.get_int_max_str_digits``), where ``json.loads`` raises a bare ValueError (issue 29, item 8)
HUGE_INT = "\x00an integer too long for int()\x00"
json_leaves = st.one_of(st.none(), st.booleans(), st.integers(min_value=-(10**40), max_value=10**40),
                        st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=20),
                        st.integers(min_value=10**300, max_value=10**4000).flatmap(lambda n: st.sampled_from([n, -n])),
                        st.just(HUGE_INT))
json_values = st.recursive(json_leaves, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                                st.dictionaries(st.text(max_size=8), inner, max_size=4)),
                           max_leaves=20)
#: a results.json shape, so the typed blocks are reached and not only the top-level check
RESULTS_KEYS = ("results", "config", "n-samples", "profile", "intervals", "interval_method", "aborted", "calls",
                "unsplit", "bertscore", "backends")
results_like = st.fixed_dictionaries({"results": st.dictionaries(st.sampled_from(["all", "low", "high", "farm"]),
                                                                 json_values, max_size=3),
                                      "config": st.dictionaries(st.sampled_from(
                                          ["hash", "protocol", "limit", "guided", "principles", "complexity"]),
                                          json_values, max_size=4)},
                                     optional={k: json_values for k in RESULTS_KEYS[2:]})


def encoded(values: st.SearchStrategy) -> st.SearchStrategy:
    """``values`` as the bytes of a JSON file, each :data:`HUGE_INT` written as 4,301 to 12,000 digits."""
    def encode(value: Any, digits: int, sign: str) -> bytes:
        return json.dumps(value).replace(json.dumps(HUGE_INT), sign + "9" * digits).encode()
    return st.builds(encode, values, st.integers(4_301, 12_000), st.sampled_from(["", "-"]))


file_bytes = st.one_of(st.binary(max_size=300), encoded(json_values),
                       st.integers(1, 3000).map(lambda n: b"[" * n + b"]" * (n % 2) * n),
                       encoded(results_like))
_FOLDER = settings(suppress_health_check=[HealthCheck.too_slow])


def _folder(name: str) -> Path:
    out = _SCRATCH / name
    if out.exists():
        for p in out.iterdir():
            p.unlink()
    out.mkdir(exist_ok=True)
    return out


@_FOLDER
@given(st.one_of(json_values, results_like))
def test_run_results_from_json_raises_only_shape_errors(data):
    try:
        results = RunResults.from_json(data)
    except ShapeError:
        return
    assert json.dumps(RunResults.from_json(results.to_json()).to_json()) == json.dumps(results.to_json())


@_FOLDER
@given(file_bytes)
def test_reading_results_json_raises_only_results_file_errors(raw):
    folder = _folder("results")
    FolderLayout(folder).results.write_bytes(raw)
    try:
        RunResults.read(folder)
    except ResultsFileError as exc:
        assert "\n" not in str(exc)


@_FOLDER
@given(st.one_of(file_bytes, encoded(st.fixed_dictionaries({"config_hash": st.text(max_size=16),
                                                             "config": json_values}))))
def test_reading_run_config_json_gives_a_config_or_none_and_the_check_one_line(raw):
    folder = _folder("run_config")
    FolderLayout(folder).run_config.write_bytes(raw)
    found = read_run_config(folder)
    assert found is None or (isinstance(found["config_hash"], str) and isinstance(found["config"], dict))
    try:
        check_output_folder(folder, "f" * 16, {"model": "random"}, True, SamplesFile(FolderLayout(folder).samples))
    except UsageError as exc:
        assert "\n" not in str(exc)


record_lines = st.one_of(st.binary(max_size=200), encoded(json_values),
                         encoded(st.fixed_dictionaries({"episode_id": st.text(max_size=8),
                                                        "config_hash": st.text(max_size=4)},
                                                       optional={"SR": json_values, "NE": json_values,
                                                                 "steps": json_values})))


@_FOLDER
@given(st.lists(st.lists(record_lines, max_size=4), min_size=1, max_size=3), st.booleans())
def test_part_files_of_any_content_are_read_and_folded_without_raising(parts, torn):
    folder = _folder("parts")
    layout = FolderLayout(folder)
    for rank, lines in enumerate(parts):
        body = b"\n".join(line.replace(b"\n", b" ") for line in lines)
        layout.part(rank).write_bytes(body + (b"" if torn else b"\n"))
    list(RunLog(SamplesFile(layout.samples), layout).records())
    fold_part_files(folder)
    assert not layout.parts()
    list(SamplesFile(layout.samples).records())


label_lines = st.one_of(st.text(max_size=80), json_values.map(json.dumps),
                        st.fixed_dictionaries({"episode_id": json_values, "instruction": json_values,
                                               "video": json_values, "length": json_values,
                                               "label": json_values}).map(json.dumps))


@_FOLDER
@given(st.lists(label_lines, max_size=5), st.sampled_from([".jsonl", ".csv"]))
def test_a_labels_file_of_any_content_gives_entries_and_one_line_problems(lines, suffix):
    path = _folder("labels") / f"labels{suffix}"
    path.write_text("\n".join(line.replace("\n", " ") for line in lines), encoding="utf-8", errors="surrogatepass")
    try:
        entries, problems = read_labels(path)
    except UsageError as exc:
        assert "\n" not in str(exc)
        return
    assert all("\n" not in p for p in problems)


# ------------------------------------------------- issue 29: sampling settings, seeds and vLLM options
from taravln_local.backends.base import BackendError  # noqa: E402
from taravln_local.backends.openai_chat import SPANS as OPENAI_SPANS, OpenAISettings  # noqa: E402
from taravln_local.backends.vllm_engine.engine_options import SPANS as VLLM_SPANS, EngineOptions  # noqa: E402
from taravln_local.config.run_config import RunConfig  # noqa: E402
from taravln_local.config.gen_kwargs import RANGES  # noqa: E402
from taravln_local.config.ranges import SEED  # noqa: E402
from taravln_local.sweep.experiment import parse_seeds  # noqa: E402

#: numbers as a user types them, and as TOML / JSON give them: edges, NaN and infinities, huge integers
number_texts = st.one_of(
    st.sampled_from(["0", "-0", "1", "-1", "0.01", "0.0099", "1e-300", "1e999", "-1e999", "inf", "-inf", "nan",
                     "Infinity", "NaN", "1_000", "²", "٣", "0x10", "1e3", " 7 ", "", "2147483648", "32768", "32769",
                     "9223372036854775807", "9223372036854775808", "18446744073709551616", "9" * 5000, "1." + "0" * 80]),
    st.integers(min_value=-(2**70), max_value=2**70).map(str), st.floats().map(repr), st.text(max_size=12))
number_values = st.one_of(number_texts, st.integers(min_value=-(2**70), max_value=2**70),
                          st.sampled_from([10**400, True, False, None]), st.floats())
gen_keys = st.sampled_from(sorted(RANGES) + ["preset"])


def _one_line(exc: BaseException) -> None:
    text = str(exc)
    assert text and "\n" not in text and len(text) < 400, text


@given(st.dictionaries(gen_keys, number_values, max_size=4), st.booleans(), st.sampled_from(["gen_kwargs",
                                                                                            "llm_gen_kwargs"]))
def test_sampling_settings_give_a_finite_ranged_config_or_one_line(table, as_text, role):
    given_value: object = ",".join(f"{k}={v}" for k, v in table.items() if "," not in str(v)) if as_text else table
    try:
        cfg = RunConfig(dataset="demo", output_path="out", model="random", **{role: given_value})
    except UsageError as exc:
        _one_line(exc)
        return
    for name, value in getattr(cfg, role).settings().items():
        assert RANGES[name].holds(value), (name, value)
    json.dumps(cfg.to_dict(), allow_nan=False)  # what run_config.json and results.json hold


@given(number_values)
def test_a_runs_seed_is_ranged_or_one_line(seed):
    try:
        cfg = RunConfig(dataset="demo", output_path="out", model="random", seed=seed)
    except UsageError as exc:
        _one_line(exc)
        return
    assert SEED.holds(cfg.seed)


@given(st.one_of(st.lists(number_values, max_size=4), number_texts,
                 st.lists(number_texts, max_size=4).map(",".join)))
def test_sweep_seeds_are_distinct_ranged_seeds_or_one_line(value):
    try:
        seeds = parse_seeds("--seeds", value)
    except UsageError as exc:
        _one_line(exc)
        return
    assert seeds is None or (seeds and len(set(seeds)) == len(seeds) and all(SEED.holds(s) for s in seeds))


@given(st.dictionaries(st.sampled_from(sorted(VLLM_SPANS)), number_texts, max_size=4), st.booleans())
def test_vllm_options_are_ranged_or_one_line_without_vllm(args, on_gpu):
    try:
        opts = EngineOptions.from_args(args)
    except BackendError as exc:
        _one_line(exc)
        return
    for key, span in VLLM_SPANS.items():
        value = getattr(opts, key)
        assert value is None or span.holds(value), (key, value)
    kwargs = opts.engine_kwargs(on_gpu)  # what vllm.LLM() gets: plain finite numbers, an int64 KV size
    assert all(not isinstance(v, float) or math.isfinite(v) for v in kwargs.values())
    assert kwargs.get("kv_cache_memory_bytes", 0) < 2**63


@given(st.dictionaries(st.sampled_from(sorted(OPENAI_SPANS)), number_texts, max_size=4))
def test_openai_numbers_are_ranged_or_one_line(args):
    try:
        settings = OpenAISettings.from_args({"model": "m", **args}, frozenset({"decide"}))
    except BackendError as exc:
        _one_line(exc)
        return
    assert 1 <= settings.concurrency <= 1024 and 0 <= settings.retry.max_retries <= 100
    assert math.isfinite(settings.timeout_s) and math.isfinite(settings.retry.backoff_s)
    assert 0 < settings.max_response_bytes <= 4096 * 2**20
