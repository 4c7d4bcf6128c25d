"""Golden files of the rendered conversations, plus the assembly and hashing rules of PromptSet.

A golden file fails the test as soon as a rendered prompt drifts. After an intended prompt change:

    UPDATE_GOLDEN=1 .venv/bin/python -m pytest tests/test_prompts_golden.py
"""

from __future__ import annotations

import itertools
import json
import os
import re
import shutil
from pathlib import Path

import pytest

from taravln_local.messages import Conversation, TextPart
from taravln_local.roles import PRINCIPLES, Navigator, PromptSet, SubtaskListBuilder, Translator, Verifier
from taravln_local.roles.prompt_set import FILES, IMAC_FILES, VISION_FILES
from taravln_local.stages import CHECK, REPAIR

GOLDEN = Path(__file__).parent / "golden"
INSTRUCTION = "Good morning! Um, go forward to the shed... no, to the barn, and stop there. Thanks!"
TWO_SUBTASKS = [
    {"step": 1, "subtask": "Move forward along the row.", "start_condition": "always",
     "end_condition": "The barn is very close.", "state": "doing"},
    {"step": 2, "subtask": "Rotate left and stop at the gate.", "start_condition": "The barn is very close.",
     "end_condition": "The gate is in the horizontal center.", "state": "pending"},
]


def render(conv: Conversation) -> str:
    """Human-readable, byte-faithful rendering (text-part sizes make whitespace drift visible)."""
    out = [f"=== meta ===\n{json.dumps(conv.meta, sort_keys=True)}", f"=== system ===\n{conv.system}", "=== user ==="]
    for part in conv.user_parts:
        if isinstance(part, TextPart):
            out.append(f"--- text ({len(part.text)} chars) ---\n{part.text}")
        else:
            out.append(f"--- image ---\n{part.path.as_posix()}")
    return "\n".join(out) + "\n"


def check_golden(name: str, text: str) -> None:
    path = GOLDEN / name
    if os.environ.get("UPDATE_GOLDEN") == "1":
        path.write_bytes(text.encode("utf-8"))
        return
    assert path.is_file(), f"missing golden file {path}; run with UPDATE_GOLDEN=1"
    assert path.read_bytes().decode("utf-8") == text, f"{name} drifted; if intended, run with UPDATE_GOLDEN=1"


def read(prompts: PromptSet, rel: str) -> str:
    return (prompts.root / rel).read_text(encoding="utf-8").strip()


@pytest.fixture(scope="module")
def prompts() -> PromptSet:
    return PromptSet()


@pytest.mark.parametrize(
    "name,principles",
    [("translator_all.txt", PRINCIPLES), ("translator_RM.txt", ["RM"]), ("translator_none.txt", [])],
)
def test_translator_golden(prompts, name, principles):
    check_golden(name, render(Translator(prompts, principles).conversation("farm_1", INSTRUCTION)))


@pytest.mark.parametrize("name,principles",
                         [("translator_vision_all.txt", PRINCIPLES), ("translator_vision_none.txt", [])])
def test_vision_translator_golden(prompts, name, principles):
    """--translator_vision first_frame: the grounding rules before the format, frame 0'0 after the same text."""
    conv = Translator(prompts, principles, vision=True).conversation("farm_1", INSTRUCTION, Path("frames/frame_0'0.jpg"))
    check_golden(name, render(conv))


def test_vision_translator_adds_only_the_grounding_block(prompts):
    for principles in (PRINCIPLES, ["RM"], []):
        text, seeing = (Translator(prompts, principles, vision=v) for v in (False, True))
        fmt = read(prompts, "translator/format.md")
        assert seeing.system == text.system.removesuffix(fmt) + read(prompts, "translator/grounding.md") + "\n\n" + fmt
        a = text.conversation("farm_1", INSTRUCTION)
        b = seeing.conversation("farm_1", INSTRUCTION, Path("frames/frame_0'0.jpg"))
        assert a.user == b.user_parts[0].text and [p.path.name for p in b.images] == ["frame_0'0.jpg"]
        assert a.meta == b.meta == {"stage": "translate", "episode_id": "farm_1"}
    with pytest.raises(ValueError):
        Translator(prompts, PRINCIPLES, vision=True).conversation("farm_1", INSTRUCTION)
    grounding = read(prompts, "translator/grounding.md")
    for fact in ("colour", "left or right", "number of objects", "clearly", "When in doubt, keep the speaker's words"):
        assert fact in grounding, fact


def test_stl_golden(prompts):
    check_golden("stl.txt", render(SubtaskListBuilder(prompts).conversation("farm_1", "Go forward to the barn.")))


def test_navigator_golden(prompts):
    conv = Navigator(prompts).conversation("farm_1", "1'4", TWO_SUBTASKS, Path("frames/frame_1'4.jpg"))
    check_golden("navigator_2subtasks.txt", render(conv))


def test_verifier_golden(prompts):
    """IMAC's two calls share one system prompt; the user turn is the text, then the frame."""
    v = Verifier(prompts)
    repair = v.conversation(REPAIR, "farm_1", "0'0", "Walk to the blue barrel and stop.", Path("frames/frame_0'0.jpg"))
    check_golden("verifier_repair.txt", render(repair))
    check = v.conversation(CHECK, "farm_1", "1'4", TWO_SUBTASKS[0]["subtask"], Path("frames/frame_1'4.jpg"))
    check_golden("verifier_check.txt", render(check))


def test_the_imac_prompt_is_hashed_only_for_imac_runs(prompts):
    plain, imac = prompts.hashes(), prompts.hashes(imac=True)
    assert not set(IMAC_FILES) & set(plain) and "verifier_system" not in plain
    assert list(imac)[:len(plain)] == list(plain) and {k: imac[k] for k in plain} == plain
    assert set(imac) - set(plain) == {*IMAC_FILES, "verifier_system"}


def test_the_verifier_prompt_states_the_interface_facts(prompts):
    text = prompts.verifier_system
    for fact in ("<instruction>", "<mistake> None. </mistake>", "<corrected_instruction>", "<decision_summary>",
                 "Conservative Verification", "Minimal Intervention"):
        assert fact in text, fact
    assert "evident mistakes" not in text and "Output format" not in text  # our words, not the authors'


# ----------------------------------------------------------------------------- assembly


@pytest.mark.parametrize("subset", [c for k in range(6) for c in itertools.combinations(PRINCIPLES, k)])
def test_every_subset_assembles_in_paper_order(prompts, subset):
    system = prompts.translator_system(list(reversed(subset)))  # input order must not matter
    titles = {p: prompts.principle(p)[0] for p in PRINCIPLES}
    headers = re.findall(r"^Principle (\d+): (.+)$", system, re.MULTILINE)
    assert headers == [(str(i), titles[p]) for i, p in enumerate(subset, start=1)]
    assert system.startswith(read(prompts, "translator/base.md"))
    assert system.endswith(read(prompts, "translator/format.md"))
    assert ("Apply the following translation principles" in system) == bool(subset)


def test_principle_name_validation(prompts):
    assert prompts.translator_system(["rm", " ir "]) == prompts.translator_system(["IR", "RM"])
    with pytest.raises(ValueError, match="unknown"):
        prompts.translator_system(["XX"])
    with pytest.raises(ValueError, match="duplicate"):
        prompts.translator_system(["IR", "ir"])
    with pytest.raises(TypeError):
        prompts.translator_system("IR,RM")


def test_hashes_cover_files_and_assembled_prompts(prompts, tmp_path):
    hashes = prompts.hashes()
    assert set(FILES) <= set(hashes)
    assert {"translator_system[IR,ER,HL,RR,RM]", "stl_system", "navigator_system"} <= set(hashes)
    assert all(re.fullmatch(r"[0-9a-f]{64}", h) for h in hashes.values())
    assert "translator_system[]" in prompts.hashes([])
    assert "translator_system[ER,RM]" in prompts.hashes(["RM", "ER"])
    # Another folder with one changed file: that file's hash and the assembled one change, others not.
    copy = tmp_path / "prompts"
    shutil.copytree(prompts.root, copy)
    (copy / "translator/principles/RM.md").write_text("Representational Movement\nchanged\n", encoding="utf-8")
    other = PromptSet(copy).hashes()
    assert other["translator/principles/RM.md"] != hashes["translator/principles/RM.md"]
    assert other["translator_system[IR,ER,HL,RR,RM]"] != hashes["translator_system[IR,ER,HL,RR,RM]"]
    assert other["navigator_system"] == hashes["navigator_system"]


def test_the_grounding_file_is_hashed_only_for_a_seeing_translator(prompts):
    text, seeing = prompts.hashes(["IR", "RM"]), prompts.hashes(["IR", "RM"], vision=True)
    assert "translator/grounding.md" in VISION_FILES and not set(VISION_FILES) & set(text)
    assert "translator_vision_system[IR,RM]" not in text
    # the seeing translator's hashes are the text ones plus the grounding file and the prompt it assembles
    assert {k: v for k, v in seeing.items() if k in text} == text
    assert set(seeing) - set(text) == {"translator/grounding.md", "translator_vision_system[IR,RM]"}
    assert seeing["translator_vision_system[IR,RM]"] != seeing["translator_system[IR,RM]"]


def test_missing_prompt_file_is_loud(prompts, tmp_path):
    copy = tmp_path / "prompts"
    shutil.copytree(prompts.root, copy)
    (copy / "navigator/system.md").unlink()
    with pytest.raises(FileNotFoundError, match="navigator"):
        PromptSet(copy)


# ----------------------------------------------------------------------------- interface facts


def test_prompts_state_the_interface_facts(prompts):
    nav = prompts.navigator_system
    for fact in ("[FORWARD]", "[LEFT ROTATE]", "[RIGHT ROTATE]", "[STOP]", '"pending"', '"doing"', '"done"',
                 "0.38 m", "wide-angle", "<thought>", "<action>[ACTION]</action>",
                 "<state>Subtask NO.n changes from X to Y</state>", "<state>Subtask NO.n keeps state of X</state>",
                 "never changes from \"pending\" straight to \"done\"", "Seeing a target is not reaching it"):
        assert fact in nav, fact
    stl = prompts.stl_system
    for fact in ("<instruction>", "<thought>", "<subtask_list>", '"step"', '"subtask"', '"start_condition"',
                 '"end_condition"', '"always"', "Only the last subtask involves stopping"):
        assert fact in stl, fact
    fmt = read(prompts, "translator/format.md")
    for fact in ("<before_instruction>", "<thought>", "<after_instruction>"):
        assert fact in fmt, fact
    assert "horizontal center" in prompts.principle("RR")[1]
    assert "fills most of" in prompts.principle("RM")[1]
    assert [prompts.principle(p)[0] for p in PRINCIPLES] == [
        "Inessential Removal", "Errors Revision", "High-Low Separation",
        "Representational Rotation", "Representational Movement"]
    for p in PRINCIPLES:
        assert prompts.principle(p)[1].count("Example:") == 1, p  # one-shot: one description + one example


def test_stl_prompt_example_is_valid_json(prompts):
    """The example answer in the STL prompt must itself parse (faithful regex + json.loads)."""
    items = SubtaskListBuilder(prompts).parse(prompts.stl_system)
    assert [s["step"] for s in items] == [1, 2, 3] and items[0]["start_condition"] == "always"


def test_paper_examples_are_not_copied(prompts):
    """Our principle examples are our own; the paper's own examples must not appear."""
    text = prompts.translator_system(PRINCIPLES).lower()
    for phrase in ("good morning", "water station", "green sprayer", "blue tractor", "face it... no"):
        assert phrase not in text, phrase
