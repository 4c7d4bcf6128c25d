"""Subtask-list builder: the exact user turn; faithful vs corrected parsing (docs/evaluator.md §3.2, Q24)."""

from __future__ import annotations

import pytest

from taravln_local.errors import EpisodeAborted
from taravln_local.roles import PromptSet, SubtaskListBuilder

ITEMS = '[{"step": 1, "subtask": "a", "start_condition": "always", "end_condition": "b"}, ' \
        '{"step": 2, "subtask": "c", "start_condition": "b", "end_condition": "d"}]'
EXPECTED = [
    {"step": 1, "subtask": "a", "start_condition": "always", "end_condition": "b"},
    {"step": 2, "subtask": "c", "start_condition": "b", "end_condition": "d"},
]
ONE = '{"step": 1, "subtask": "a", "start_condition": "always", "end_condition": "b"}'


@pytest.fixture(scope="module")
def prompts() -> PromptSet:
    return PromptSet()


def builder(prompts, mode):
    return SubtaskListBuilder(prompts, mode=mode)


def test_conversation_is_exact(prompts):
    conv = SubtaskListBuilder(prompts).conversation("garden_2", "Go forward.")
    assert conv.user == "<instruction> Go forward. </instruction>"
    assert conv.system == prompts.stl_system
    assert conv.meta == {"stage": "stl", "episode_id": "garden_2"}


# Answers both modes read identically.
@pytest.mark.parametrize(
    "text",
    [
        f"<thought>two moves</thought>\n<subtask_list>\n{ITEMS}\n</subtask_list>",
        f"<subtask_list>{ITEMS}</subtask_list>",
        f"```json\n<subtask_list>{ITEMS}</subtask_list>\n```",     # fence *outside* the tags is harmless
        f"<subtask_list>{ITEMS}</subtask_list><subtask_list>[]</subtask_list>",  # first wins
    ],
)
@pytest.mark.parametrize("mode", ["faithful", "corrected"])
def test_parse_ok(prompts, mode, text):
    assert builder(prompts, mode).parse(text) == EXPECTED


# Answers the authors' parser rejects (STL.json never written -> FileNotFoundError next) and
# corrected mode reads.
TOLERATED = [
    f"<subtask_list>\n```json\n{ITEMS}\n```\n</subtask_list>",                 # fence inside the tags
    f"<subtask_list>{ITEMS[:-1]},]</subtask_list>",                             # trailing comma in list
    '<subtask_list>[{"step": 1, "subtask": "a", "start_condition": "always", "end_condition": "b",}, '
    '{"step": 2, "subtask": "c", "start_condition": "b", "end_condition": "d"}]</subtask_list>',
    f"<SUBTASK_LIST>{ITEMS}</SUBTASK_LIST>",                                     # tag case
    f"<thought>two moves</thought>\n{ITEMS}",                                    # no tags at all
    f"```json\n{ITEMS}\n```",
    f"<subtask_list>{ITEMS}",                                                    # closing tag cut off
    f'<subtask_list>{{"subtask_list": {ITEMS}}}</subtask_list>',                # wrapped in an object
]


@pytest.mark.parametrize("text", TOLERATED)
def test_faithful_rejects(prompts, text):
    with pytest.raises(EpisodeAborted) as info:
        builder(prompts, "faithful").parse(text, episode_id="farm_3")
    assert info.value.upstream_exception == "FileNotFoundError"
    assert info.value.reason.startswith("farm_3: STL parse failed: ")


@pytest.mark.parametrize("text", TOLERATED)
def test_corrected_tolerates(prompts, text):
    assert builder(prompts, "corrected").parse(text) == EXPECTED


@pytest.mark.parametrize(
    "text,expected",
    [
        (f"<subtask_list>{ONE}</subtask_list>", [EXPECTED[0]]),                    # bare object
        (ONE, [EXPECTED[0]]),
        ('<subtask_list>[{"step": "2", "subtask": "a"}]</subtask_list>', [{"step": 2, "subtask": "a"}]),
        ('<subtask_list>[{"step": "Step 3", "subtask": "a"}]</subtask_list>', [{"step": 3, "subtask": "a"}]),
        ('<subtask_list>[{"step": 1.0, "subtask": "a"}]</subtask_list>', [{"step": 1, "subtask": "a"}]),
        ('<subtask_list>[{"subtask": "a"}, {"subtask": "b"}]</subtask_list>',       # missing -> position
         [{"subtask": "a", "step": 1}, {"subtask": "b", "step": 2}]),
        # the draft inside <think> is ignored; brackets in the thought are skipped
        (f'<think><subtask_list>[{{"step": 9}}]</subtask_list></think><thought>[FORWARD] [1]</thought>{ITEMS}',
         EXPECTED),
    ],
)
def test_corrected_repairs(prompts, text, expected):
    assert builder(prompts, "corrected").parse(text) == expected


def test_bare_object_fails_faithful(prompts):
    with pytest.raises(EpisodeAborted, match="STL parse failed"):
        builder(prompts, "faithful").parse(f"<subtask_list>{ONE}</subtask_list>")


def test_faithful_validates_nothing(prompts):
    """Whatever JSON list is inside the tags is returned as is: str steps, empty lists, non-objects."""
    b = builder(prompts, "faithful")
    assert b.parse('<subtask_list>[{"step": "1"}]</subtask_list>') == [{"step": "1"}]
    assert b.parse("<subtask_list>[]</subtask_list>") == []
    assert b.parse("<subtask_list>[1, 2]</subtask_list>") == [1, 2]


@pytest.mark.parametrize(
    "text",
    ["no list here", "<subtask_list>[]</subtask_list>", "<subtask_list>[1, 2]</subtask_list>",
     '<subtask_list>[{"step": 1}, 2]</subtask_list>', "<subtask_list>[{'step': 1}]</subtask_list>", ""],
)
def test_corrected_still_fails(prompts, text):
    with pytest.raises(EpisodeAborted, match="STL parse failed") as info:
        builder(prompts, "corrected").parse(text)
    assert info.value.upstream_exception is None


def test_faithful_invalid_json_reason(prompts):
    with pytest.raises(EpisodeAborted, match="invalid JSON"):
        builder(prompts, "faithful").parse("<subtask_list>[{'step': 1}]</subtask_list>")
