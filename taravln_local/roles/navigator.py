"""The navigator (decision VLM): subtask list with states + one camera frame in, one action out.

The user turn is the authors' exactly (docs/evaluator.md §3, "User turns"): the merged subtask list as
``json.dumps(indent=3, ensure_ascii=False)`` wrapped in ``<subtask_list>`` with their odd 6-space
indentation, followed by the frame. Static text comes first and the image last, so serving engines
can reuse the cached prefix (system prompt) across steps and episodes.

``faithful`` parsing is the authors' ``extract``: ``<tag>\\s*(.*?)\\s*</tag>`` for action, state and
thought, DOTALL, case-sensitive, first match, ``.strip()``, ``None`` when absent -- and the action
string is kept verbatim, so ``"FORWARD"`` or ``"[Forward]"`` are later judged wrong (Q8).
``corrected`` parsing removes ``<think>``, ignores tag case, and maps an unambiguous action spelling
to its canonical form (``"forward"``, ``"[Forward]"``, ``"FORWARD."`` -> ``"[FORWARD]"``;
``"left rotate"``, ``"[LEFT_ROTATE]"`` -> ``"[LEFT ROTATE]"``); anything else is kept as written.

    nav = Navigator(PromptSet())
    conv = nav.conversation("farm_1", "0'0", tracker.merged("0'0"), Path("frames/frame_0'0.jpg"))
    nav.parse("<thought>t</thought><action>[FORWARD]</action><state>Subtask NO.1 keeps state of doing</state>")
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from taravln_local.actions import FORWARD, LEFT_ROTATE, RIGHT_ROTATE, STOP
from taravln_local.messages import Conversation, ImagePart, TextPart
from taravln_local.roles.prompt_set import PromptSet
from taravln_local.roles.tags import check_mode, first_tag, strip_think
from taravln_local.stages import DECIDE


@dataclass
class Decision:
    action: str | None
    state: str | None
    thought: str | None
    raw: str


def user_text(merged_stl: list[dict[str, Any]]) -> str:
    """The authors' decision user text, byte for byte."""
    return (
        "\n      <subtask_list>\n      "
        + json.dumps(merged_stl, indent=3, ensure_ascii=False)
        + "\n      </subtask_list>\n      "
    )


# Spellings (upper case, brackets/punctuation removed, '_' and '-' as spaces) -> canonical action.
_ALIASES = {
    **{k: FORWARD for k in ("FORWARD", "MOVE FORWARD", "GO FORWARD", "FORWARDS", "MOVE FORWARDS")},
    **{
        k: LEFT_ROTATE
        for k in ("LEFT ROTATE", "ROTATE LEFT", "LEFT ROTATION", "TURN LEFT", "LEFT TURN", "LEFT", "LEFTROTATE")
    },
    **{
        k: RIGHT_ROTATE
        for k in ("RIGHT ROTATE", "ROTATE RIGHT", "RIGHT ROTATION", "TURN RIGHT", "RIGHT TURN", "RIGHT", "RIGHTROTATE")
    },
    **{k: STOP for k in ("STOP", "STOPPED", "HALT")},
}
_BRACKETED = re.compile(r"\[\s*(FORWARD|LEFT[\s_-]*ROTATE|RIGHT[\s_-]*ROTATE|STOP)\s*\]", re.IGNORECASE)


def normalize_action(text: str) -> str:
    """Canonical ``[ACTION]`` when the spelling is unambiguous, else the (stripped) text unchanged."""
    stripped = text.strip()
    key = re.sub(r"[^A-Z ]", " ", stripped.upper().replace("_", " ").replace("-", " "))
    key = " ".join(key.split())
    if key in _ALIASES:
        return _ALIASES[key]
    # A sentence that names exactly one bracketed action: "I choose [FORWARD] now".
    found = {_ALIASES[" ".join(re.split(r"[\s_-]+", m.upper()))] for m in _BRACKETED.findall(stripped)}
    if len(found) == 1:
        return found.pop()
    return stripped


class Navigator:
    def __init__(self, prompts: PromptSet, mode: str = "faithful"):
        self.mode = check_mode(mode)
        self.system = prompts.navigator_system

    def conversation(
        self, episode_id: str, time_str: str, merged_stl: list[dict[str, Any]], frame_path: Path
    ) -> Conversation:
        return Conversation(
            system=self.system,
            user=[TextPart(user_text(merged_stl)), ImagePart(Path(frame_path))],
            meta={"stage": DECIDE, "episode_id": episode_id, "time": time_str},
        )

    def parse(self, text: str) -> Decision:
        corrected = self.mode == "corrected"
        body = strip_think(text) if corrected else text

        def tag(name: str) -> str | None:
            value = first_tag(body, name, padded=True, ignore_case=corrected)
            return None if value is None else value.strip()

        action = tag("action")
        if corrected and action is not None:
            action = normalize_action(action)
        return Decision(action=action, state=tag("state"), thought=tag("thought"), raw=text)
