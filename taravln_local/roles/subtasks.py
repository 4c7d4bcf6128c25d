"""The subtask-list (STL) builder: instruction in, ordered list of subtasks out (AgriVLN's module).

System = ``stl/system.md``; user = ``<instruction> {instruction} </instruction>`` exactly (for
T-araVLN the instruction is the cleaned translation). The answer must carry
``<subtask_list>[{"step", "subtask", "start_condition", "end_condition"}, ...]</subtask_list>``.

``faithful`` parsing is the authors' (docs/evaluator.md §3.2): the regex
``<subtask_list>\\s*(\\[.*?\\])\\s*</subtask_list>`` (DOTALL, case-sensitive) then ``json.loads``,
nothing validated. When either fails the authors write no STL.json and the next step dies with
``FileNotFoundError`` (Q24), so we raise :class:`EpisodeAborted` naming that exception: code fences,
trailing commas and a bare object all abort.

``corrected`` parsing removes ``<think>``, reads the tag case-insensitively (or the whole answer when
there is no tag), tolerates ```` ```json ```` fences and trailing commas, accepts a bare object
(one subtask, or ``{"subtask_list": [...]}``) and coerces ``step`` to int (position when missing);
an answer that still yields no non-empty list of objects aborts, with no upstream exception.

    builder = SubtaskListBuilder(PromptSet())
    conv = builder.conversation("farm_1", "Go forward to the shed.")
    builder.parse('<subtask_list>[{"step": 1, "subtask": "a", "start_condition": "always", "end_condition": "b"}]</subtask_list>')
"""

from __future__ import annotations

import json
import re
from typing import Any

from taravln_local.errors import EpisodeAborted
from taravln_local.messages import Conversation
from taravln_local.roles.prompt_set import PromptSet
from taravln_local.roles.tags import check_mode, strip_think
from taravln_local.stages import STL

_FAITHFUL = re.compile(r"<subtask_list>\s*(\[.*?\])\s*</subtask_list>", re.DOTALL)
_TAGGED = re.compile(r"<subtask_list>(.*?)</subtask_list>", re.DOTALL | re.IGNORECASE)
_OPEN_TAG = re.compile(r"<subtask_list>", re.IGNORECASE)
_FENCE = re.compile(r"```[A-Za-z]*")
_TRAILING_COMMA = re.compile(r",(\s*[\]}])")
_DIGITS = re.compile(r"-?\d+")


class SubtaskListBuilder:
    def __init__(self, prompts: PromptSet, mode: str = "faithful"):
        self.mode = check_mode(mode)
        self.system = prompts.stl_system

    def conversation(self, episode_id: str, instruction: str) -> Conversation:
        return Conversation(
            system=self.system,
            user=f"<instruction> {instruction} </instruction>",
            meta={"stage": STL, "episode_id": episode_id},
        )

    def parse(self, text: str, episode_id: str | None = None) -> list[Any]:
        """The subtask list, or :class:`EpisodeAborted` (``episode_id`` only prefixes the reason)."""
        prefix = f"{episode_id}: " if episode_id else ""
        if self.mode == "faithful":
            return _parse_faithful(text, prefix)
        return _parse_corrected(text, prefix)


# ----------------------------------------------------------------------------- faithful


def _parse_faithful(text: str, prefix: str) -> list[Any]:
    match = _FAITHFUL.search(text)
    if match is None:
        raise EpisodeAborted(
            f"{prefix}STL parse failed: no <subtask_list>[...]</subtask_list> in the answer",
            upstream_exception="FileNotFoundError",
        )
    try:
        return json.loads(match.group(1))
    except json.JSONDecodeError as exc:
        raise EpisodeAborted(
            f"{prefix}STL parse failed: invalid JSON ({exc})", upstream_exception="FileNotFoundError"
        ) from None


# ----------------------------------------------------------------------------- corrected


def _parse_corrected(text: str, prefix: str) -> list[dict[str, Any]]:
    body = strip_think(text)
    tagged = _TAGGED.search(body)
    if tagged:
        body = tagged.group(1)
    else:
        opened = _OPEN_TAG.search(body)  # closing tag cut off: read what follows the opening one
        if opened:
            body = body[opened.end():]
    body = _FENCE.sub(" ", body)
    value = _first_json_value(body)
    if value is None:
        raise EpisodeAborted(f"{prefix}STL parse failed: no non-empty JSON list of objects in the answer")
    items = _as_items(value)
    if not items or not all(isinstance(item, dict) for item in items):
        raise EpisodeAborted(f"{prefix}STL parse failed: the subtask list is empty or holds non-objects")
    return [_with_int_step(item, position) for position, item in enumerate(items, start=1)]


def _first_json_value(body: str) -> Any:
    """The subtask list in a free-form answer: the first non-empty JSON list of objects, else a bare
    object that is not inside a list. Each candidate is decoded as written, then with trailing
    commas removed. Other bracketed text (``[FORWARD]``, ``[1]``) is skipped, so brackets in an
    untagged thought do not hide the list that follows, and a malformed list never degrades into
    its first element.
    """
    for opener in "[{":
        for start, char in enumerate(body):
            if char != opener:
                continue
            if opener == "{" and body.count("[", 0, start) > body.count("]", 0, start):
                continue  # inside a list that did not decode
            value = _decode_at(body, start)
            if opener == "[" and isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
                return value
            if opener == "{" and isinstance(value, dict):
                return value
    return None


def _decode_at(body: str, start: int) -> Any:
    decoder = json.JSONDecoder()
    for candidate in (body[start:], _TRAILING_COMMA.sub(r"\1", body[start:])):
        try:
            return decoder.raw_decode(candidate)[0]
        except json.JSONDecodeError:
            continue
    return None


def _as_items(value: Any) -> list[Any]:
    if isinstance(value, list):
        return value
    for key in ("subtask_list", "subtasks"):
        if isinstance(value.get(key), list):
            return value[key]
    return [value]  # a bare object is one subtask


def _with_int_step(item: dict[str, Any], position: int) -> dict[str, Any]:
    step = item.get("step")
    if isinstance(step, bool) or step is None:
        number = position
    elif isinstance(step, int):
        number = step
    elif isinstance(step, float) and step.is_integer():
        number = int(step)
    else:
        found = _DIGITS.search(str(step))
        number = int(found.group()) if found else position
    out = dict(item)
    out["step"] = number  # keeps the key's position when present, else appends it
    return out
