"""IMAC-AgriVLN's verifier: a VLM reads a text with one camera frame and says whether the frame shows it wrong.

One prompt (``prompts/imac/system.md``, our own words) serves two stages, as in the authors' code:

- ``repair``: the episode's instruction with frame 0'0, once, before the subtask list is built;
- ``check``: the current subtask's text with the frame about to be decided, at every decided frame.

The user turn is ``<instruction> {text} </instruction>`` then the frame (text first, image last, as every
conversation of this package). The answer holds ``<mistake>``, ``<corrected_instruction>`` and
``<decision_summary>``; ``None.`` in ``<mistake>`` means "no change" (docs/evaluator.md §5.4).

``faithful`` reads it as the authors' ``extract_tag`` does: ``<tag>\\s*(.*?)\\s*</tag>``, DOTALL,
case-insensitive, first match, stripped, ``None`` when absent -- and only the exact strings ``None`` and
``None.`` mean no change. So a missing ``<mistake>`` tag, ``none.`` or ``No mistake`` count as a mistake, and
the corrected text (``None`` when that tag is missing too) replaces the text (Q34, Q35).
``corrected`` removes ``<think>`` first, takes ``none``, ``no mistake``, an empty tag and the like as no change,
and changes nothing unless a mistake was reported *with* a non-empty corrected text; an answer without a
``<mistake>`` tag changes nothing and counts as a parse failure.

    v = Verifier(PromptSet())
    conv = v.conversation(REPAIR, "farm_1", "0'0", "walk to the blue barrel", Path("frames/frame_0'0.jpg"))
    verdict = v.parse("<mistake> blue </mistake><corrected_instruction> walk to the red barrel "
                      "</corrected_instruction><decision_summary> the barrel is red </decision_summary>")
    verdict.changes, verdict.new_text        # (True, 'walk to the red barrel')
    current_subtask(merged, "faithful")      # (step, text) the check reads: 'doing', else first 'pending'
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from taravln_local.messages import Conversation, ImagePart, TextPart
from taravln_local.roles.prompt_set import PromptSet
from taravln_local.roles.tags import check_mode, first_tag, strip_think
from taravln_local.stages import CHECK, REPAIR

#: the authors' whole test for "no mistake" (case-sensitive, after .strip())
NO_MISTAKE = ("None", "None.")
#: what the corrected protocol also reads as no mistake (lower case, outer punctuation and quotes removed)
_NO_MISTAKE_WORDS = frozenset({"", "none", "no", "no mistake", "no mistakes", "no error", "no errors", "nothing",
                               "n/a", "na", "null"})
_OUTER = " \t\r\n.!\"'`“”‘’()[]"
#: a subtask list with no subtask doing or pending: the authors' fallback step is ``len(list)`` (Q36)
NO_CURRENT = object()


@dataclass
class Verdict:
    """One verifier answer as read: what it found, what replaces the text, and whether it parsed."""

    mistake: str | None
    corrected: str | None  # the <corrected_instruction> tag (read only when a mistake is reported)
    summary: str | None
    changes: bool  # the text is replaced (by new_text)
    new_text: str | None  # faithful: the corrected tag as found, None included
    parsed: bool  # <mistake> found, and <corrected_instruction> too when a mistake was reported
    raw: str


def user_text(text: object) -> str:
    """The user turn's text: the authors' f-string, so a missing subtask text reads ``None`` (Q36)."""
    return f"<instruction> {text} </instruction>"


def current_subtask(merged: list[dict[str, Any]], mode: str) -> tuple[Any, Any] | object:
    """``(step, subtask text)`` the check reads from the merged list, or :data:`NO_CURRENT`.

    The authors' ``get_current_step``: the first subtask ``doing``, else the first ``pending``; with neither,
    faithful falls back to step ``len(list)`` (the last subtask when steps run 1..n, whatever its state; no
    text when no step has that number) -- corrected makes no check then. The text is the first subtask with
    that step's ``subtask`` (None when absent).
    """
    step = next((s.get("step") for s in merged if s.get("state") == "doing"), NO_CURRENT)
    if step is NO_CURRENT:
        step = next((s.get("step") for s in merged if s.get("state") == "pending"), NO_CURRENT)
    if step is NO_CURRENT:
        if mode != "faithful":
            return NO_CURRENT
        step = len(merged)
    text = next((s.get("subtask") for s in merged if s.get("step") == step), None)
    return step, text


class Verifier:
    def __init__(self, prompts: PromptSet, mode: str = "faithful"):
        self.mode = check_mode(mode)
        self.system = prompts.verifier_system

    def conversation(self, stage: str, episode_id: str, time_str: str, text: object, frame_path: Path) -> Conversation:
        """``stage`` is ``repair`` (the instruction) or ``check`` (the current subtask, at ``time_str``)."""
        if stage not in (REPAIR, CHECK):
            raise ValueError(f"the verifier plays repair or check, not {stage!r}")
        meta = {"stage": stage, "episode_id": episode_id, "time": time_str}  # the repair's time is 0'0
        return Conversation(system=self.system, user=[TextPart(user_text(text)), ImagePart(Path(frame_path))],
                            meta=meta)

    def parse(self, text: str) -> Verdict:
        corrected_mode = self.mode == "corrected"
        body = strip_think(text) if corrected_mode else text

        def tag(name: str) -> str | None:
            value = first_tag(body, name, padded=True, ignore_case=True)
            return None if value is None else value.strip()

        mistake, summary = tag("mistake"), tag("decision_summary")
        if not corrected_mode:
            if mistake in NO_MISTAKE:
                return Verdict(mistake, None, summary, False, None, True, text)
            fixed = tag("corrected_instruction")
            return Verdict(mistake, fixed, summary, True, fixed, mistake is not None and fixed is not None, text)
        if mistake is None:
            return Verdict(None, None, summary, False, None, False, text)
        if _no_mistake(mistake):
            return Verdict(mistake, None, summary, False, None, True, text)
        fixed = tag("corrected_instruction")
        usable = bool(fixed)
        return Verdict(mistake, fixed, summary, usable, fixed if usable else None, usable, text)


def _no_mistake(mistake: str) -> bool:
    return re.sub(r"\s+", " ", mistake.strip(_OUTER).lower()) in _NO_MISTAKE_WORDS
