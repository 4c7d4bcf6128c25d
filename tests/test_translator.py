"""Translator: the exact user turn and the authors' parsing quirks (docs/evaluator.md §3.1, Q24)."""

from __future__ import annotations

import pytest

from taravln_local.roles import PRINCIPLES, PromptSet, Translator
from taravln_local.roles.translator import clean_corrected, clean_faithful


@pytest.fixture(scope="module")
def prompts() -> PromptSet:
    return PromptSet()


def test_conversation_is_exact(prompts):
    conv = Translator(prompts, PRINCIPLES).conversation("farm_1", "hi, go  forward")
    assert conv.user == "<before_instruction> hi, go  forward </before_instruction>"
    assert conv.system == prompts.translator_system(PRINCIPLES)
    assert conv.meta == {"stage": "translate", "episode_id": "farm_1"}
    assert conv.to_openai_messages()[1] == {"role": "user", "content": conv.user}  # plain string, as upstream


def test_principles_subset_changes_system(prompts):
    assert Translator(prompts, []).system == prompts.translator_system([])
    assert Translator(prompts, ["RM"]).principles == ("RM",)
    with pytest.raises(ValueError):
        Translator(prompts, PRINCIPLES, mode="strict")


@pytest.mark.parametrize(
    "raw,expected",
    [
        ("", "."),                                   # empty translation is sent to STL as "."
        ("123", "."),                                # leading digits dropped, nothing left
        ('"Reach her."', 'Reach her.".'),            # leading quote dropped, trailing quote -> extra "."
        ("1. Walk.\n2. Stop!", "Walk. 2. Stop!"),    # only the first number goes; lines joined
        ("Go\tforward", "Go\tforward."),             # tabs are kept
        ("  Go forward  \n\n  then stop  ", "Go forward then stop."),
        ("Stop?", "Stop?"),
        ("- Go forward!", "Go forward!"),
        ("3 steps forward", "steps forward."),      # leading digits are dropped even when meaningful
        ("Érable tree ahead", "rable tree ahead."),  # ASCII letters only
    ],
)
def test_clean_faithful(raw, expected):
    assert clean_faithful(raw) == expected


@pytest.mark.parametrize(
    "raw,expected",
    [
        ("", ""),
        ('"Reach her."', "Reach her."),
        ("“Reach her.”", "Reach her."),
        ('Say "stop."', 'Say "stop."'),              # final punctuation inside a closing quote is fine
        ("1. Walk.\n2. Stop!", "Walk. 2. Stop!"),
        ("3 steps forward", "3 steps forward."),
        ("- Go forward", "Go forward."),
        ("Go (to the barn)", "Go (to the barn)."),
    ],
)
def test_clean_corrected(raw, expected):
    assert clean_corrected(raw) == expected


FULL = "<thought>Drop the greeting.</thought>\n<after_instruction>Go forward to the barn.</after_instruction>"


@pytest.mark.parametrize(
    "mode,text,after,thought,parsed",
    [
        ("faithful", FULL, "Go forward to the barn.", "Drop the greeting.", True),
        ("faithful", "Go forward to the barn.", ".", ".", False),               # both tags missing
        ("faithful", "<thought>x</thought>", ".", "x.", False),
        ("faithful", "<after_instruction></after_instruction>", ".", ".", True),  # present but empty
        ("faithful", "<AFTER_INSTRUCTION>Go.</After_Instruction>", "Go.", ".", True),  # IGNORECASE
        ("faithful", "<after_instruction>A.</after_instruction><after_instruction>B.</after_instruction>",
         "A.", ".", True),                                                        # first occurrence wins
        ("faithful", '<after_instruction>\n  "Reach her."\n</after_instruction>', 'Reach her.".', ".", True),
        ("faithful", "<after_instruction>Go\nforward</after_instruction>", "Go forward.", ".", True),
        ("faithful", "<after_instruction>Go forward", ".", ".", False),           # unclosed tag
        # a <think> block is not removed in faithful mode: its draft wins
        ("faithful", "<think><after_instruction>draft</after_instruction></think>"
                     "<after_instruction>final</after_instruction>", "draft.", ".", True),
        ("corrected", "<think><after_instruction>draft</after_instruction></think>"
                      "<after_instruction>final</after_instruction>", "final.", "", True),
        ("corrected", "reasoning...</think><thought>t</thought><after_instruction>final</after_instruction>",
         "final.", "t.", True),
        ("corrected", "Go forward to the barn.", "", "", False),
        ("corrected", '<after_instruction>"Reach her."</after_instruction>', "Reach her.", "", True),
        ("corrected", "<After_Instruction>Go.</After_Instruction>", "Go.", "", True),
    ],
)
def test_parse(prompts, mode, text, after, thought, parsed):
    t = Translator(prompts, PRINCIPLES, mode=mode).parse(text)
    assert (t.after_instruction, t.thought, t.parsed) == (after, thought, parsed)
    assert t.raw == text
