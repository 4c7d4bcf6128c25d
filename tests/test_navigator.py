"""Navigator: the exact decision user turn and the faithful vs corrected answer parsing (§3.3, Q8)."""

from __future__ import annotations

from pathlib import Path

import pytest

from taravln_local.messages import ImagePart, TextPart
from taravln_local.roles import ACTIONS, Navigator, PromptSet
from taravln_local.roles.navigator import normalize_action, user_text

# A 1-subtask decision user turn in the authors' exact form (docs/evaluator.md §3), byte for byte.
DOC_EXAMPLE = "\n      <subtask_list>\n      [\n   {\n      \"step\": 1,\n      \"subtask\": \"a\",\n      \"start_condition\": \"always\",\n      \"end_condition\": \"b\",\n      \"state\": \"pending\"\n   }\n]\n      </subtask_list>\n      "  # noqa: E501
ONE = [{"step": 1, "subtask": "a", "start_condition": "always", "end_condition": "b", "state": "pending"}]


@pytest.fixture(scope="module")
def prompts() -> PromptSet:
    return PromptSet()


def test_user_text_matches_protocol_doc_example():
    assert user_text(ONE) == DOC_EXAMPLE


def test_conversation_shape(prompts):
    conv = Navigator(prompts).conversation("forest_4", "3'6", ONE, Path("d/forest_4/frames/frame_3'6.jpg"))
    assert conv.system == prompts.navigator_system
    assert conv.user == [TextPart(DOC_EXAMPLE), ImagePart(Path("d/forest_4/frames/frame_3'6.jpg"))]
    assert isinstance(conv.user[-1], ImagePart)  # static text first, image last (prefix caching)
    assert conv.meta == {"stage": "decide", "episode_id": "forest_4", "time": "3'6"}


def test_user_text_keeps_key_order_and_non_ascii():
    items = [{"subtask": "Gehe zur Scheune über den Weg", "step": 1, "state": "doing"}]
    text = user_text(items)
    assert "über" in text and "\\u" not in text
    assert text.index('"subtask"') < text.index('"step"') < text.index('"state"')


def p(prompts, mode, text):
    d = Navigator(prompts, mode=mode).parse(text)
    return d.action, d.state, d.thought


GOOD = "<thought> I see the row. </thought>\n<action> [FORWARD] </action>\n<state> Subtask NO.2 changes from pending to doing </state>"


@pytest.mark.parametrize(
    "text,expected",
    [
        (GOOD, ("[FORWARD]", "Subtask NO.2 changes from pending to doing", "I see the row.")),
        ("<action>\n  [STOP]\n</action>", ("[STOP]", None, None)),                  # padded, missing tags -> None
        ("no tags at all", (None, None, None)),
        ("<Action>[STOP]</Action><STATE>x</STATE>", (None, None, None)),            # case-sensitive
        ("<action>[STOP]</action><action>[FORWARD]</action>", ("[STOP]", None, None)),  # first wins
        ("<action>FORWARD</action>", ("FORWARD", None, None)),                     # kept verbatim ...
        ("<action>[Forward]</action>", ("[Forward]", None, None)),                 # ... judged wrong later
        ("<action>[FORWARD].</action>", ("[FORWARD].", None, None)),
        ("<action></action>", ("", None, None)),
        ("<think><action>[STOP]</action></think><action>[FORWARD]</action>", ("[STOP]", None, None)),
        ("<action>[FORWARD]", (None, None, None)),                                  # unclosed
    ],
)
def test_parse_faithful(prompts, text, expected):
    assert p(prompts, "faithful", text) == expected


@pytest.mark.parametrize(
    "text,expected",
    [
        (GOOD, ("[FORWARD]", "Subtask NO.2 changes from pending to doing", "I see the row.")),
        ("<Action>[stop]</Action><STATE> keep </STATE>", ("[STOP]", "keep", None)),
        ("<think><action>[STOP]</action></think><action>[FORWARD]</action>", ("[FORWARD]", None, None)),
        ("no tags at all", (None, None, None)),
        ("<action>[STOP]</action><action>[FORWARD]</action>", ("[STOP]", None, None)),
    ],
)
def test_parse_corrected(prompts, text, expected):
    assert p(prompts, "corrected", text) == expected


@pytest.mark.parametrize(
    "raw,expected",
    [
        *[(a, a) for a in ACTIONS],
        ("forward", "[FORWARD]"), ("[Forward]", "[FORWARD]"), ("FORWARD.", "[FORWARD]"),
        ("Move forward", "[FORWARD]"), ("**[FORWARD]**", "[FORWARD]"),
        ("left rotate", "[LEFT ROTATE]"), ("[LEFT_ROTATE]", "[LEFT ROTATE]"), ("rotate left", "[LEFT ROTATE]"),
        ("[LEFT-ROTATE]", "[LEFT ROTATE]"), ("Turn right", "[RIGHT ROTATE]"), ("[right rotate]", "[RIGHT ROTATE]"),
        ("stop", "[STOP]"), (" [STOP] ", "[STOP]"),
        ("I choose [FORWARD] now", "[FORWARD]"),                    # one bracketed action named
        ("[FORWARD] or [STOP]", "[FORWARD] or [STOP]"),            # ambiguous: kept as written
        ("jump", "jump"), ("", ""), ("backward", "backward"),
    ],
)
def test_normalize_action(raw, expected):
    assert normalize_action(raw) == expected


def test_corrected_action_is_normalized(prompts):
    assert p(prompts, "corrected", "<action> left rotate </action>")[0] == "[LEFT ROTATE]"
    assert p(prompts, "faithful", "<action> left rotate </action>")[0] == "left rotate"
