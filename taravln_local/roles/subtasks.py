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

Whatever the answer holds, :meth:`SubtaskListBuilder.parse` returns a list or raises
:class:`EpisodeAborted` -- never another exception -- and reads a 32,000-character answer (the runner's
cap) in milliseconds:

* faithful: a ``json.loads`` failure the authors' ``except json.JSONDecodeError`` does not catch crashes
  their process, so it is named: ``RecursionError`` (brackets nested ~1,000 deep) and ``ValueError`` (an
  integer of more than 4,300 digits). A list nested more than :data:`MAX_JSON_DEPTH` levels, which their
  code would still run up to ~980 levels, aborts with no upstream exception (docs/evaluator.md Q33):
  kept, one decoded 985 levels deep crashed our run later, when ``json.dumps`` wrote it. No subtask count
  limit: the answer cap bounds it (~2,900 subtasks).
* corrected: those integers decode as ``None`` (the step then takes its position); candidates nested
  deeper than :data:`MAX_JSON_DEPTH` are skipped (and counted in the reason if nothing else is found);
  more than :data:`MAX_SUBTASKS` subtasks abort -- no instruction needs that many, and each one is sent
  to the navigator at every step.
* both: a lone surrogate written as a JSON escape (``"\\ud800"``) becomes U+FFFD, as raw text does at
  the backend edge; left in, it would make every navigator request of the episode fail to encode.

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
from taravln_local.roles.json_scan import MAX_JSON_DEPTH, NestingTooDeep, checked, first_list_or_object
from taravln_local.roles.prompt_set import PromptSet
from taravln_local.roles.tags import check_mode, first_tag, strip_think
from taravln_local.stages import STL

#: Most subtasks a corrected-mode list may hold (the paper's instructions need 2-6).
MAX_SUBTASKS = 64

_OPEN, _CLOSE = "<subtask_list>", "</subtask_list>"
_SPACES = re.compile(r"\s*")
_OPEN_TAG = re.compile(r"<subtask_list>", re.IGNORECASE)
_FENCE = re.compile(r"```[A-Za-z]*")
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


def authors_subtask_list(text: str) -> str | None:
    """Group 1 of the authors' ``re.search(r"<subtask_list>\\s*(\\[.*?\\])\\s*</subtask_list>", text, re.DOTALL)``,
    or ``None`` -- in linear time. The pattern itself retries its lazy ``.*?`` from every opening tag to
    the end of the answer (quadratic: 0.34 s for 32,000 characters of ``<subtask_list>[``).

    Equal to the pattern because: ``\\s*`` can only stop where ``[`` follows (a bracket is not
    whitespace), and likewise before ``</subtask_list>``, so the group is the bracket after an opening
    tag's whitespace up to the first ``]`` whose whitespace run ends at a closing tag; and if the first
    opening tag followed by a bracket has no such ``]`` after it, no later one can (any ``]`` that would
    end a later match would end this one). A test compares the two on random near-miss answers.
    """
    at = text.find(_OPEN)
    while at >= 0:
        bracket = _SPACES.match(text, at + len(_OPEN)).end()
        if text.startswith("[", bracket):
            break
        at = text.find(_OPEN, at + len(_OPEN))
    else:
        return None
    close = text.find(_CLOSE, bracket + 1)
    while close >= 0:
        end = close - 1
        while end > bracket and text[end].isspace():  # ``\\s`` is exactly ``str.isspace``
            end -= 1
        if end > bracket and text[end] == "]":
            return text[bracket:end + 1]
        close = text.find(_CLOSE, close + len(_CLOSE))
    return None


def _parse_faithful(text: str, prefix: str) -> list[Any]:
    group = authors_subtask_list(text)
    if group is None:
        raise EpisodeAborted(
            f"{prefix}STL parse failed: no <subtask_list>[...]</subtask_list> in the answer",
            upstream_exception="FileNotFoundError",
        )
    try:
        value = json.loads(group)
    except json.JSONDecodeError as exc:  # the authors catch this one: no STL.json, then FileNotFoundError
        raise EpisodeAborted(
            f"{prefix}STL parse failed: invalid JSON ({exc})", upstream_exception="FileNotFoundError"
        ) from None
    except RecursionError:  # not caught by the authors: their process dies here
        raise EpisodeAborted(
            f"{prefix}STL parse failed: the JSON nests too deep for Python's decoder", upstream_exception="RecursionError"
        ) from None
    except ValueError:  # an integer longer than Python converts (4,300 digits); not caught by the authors either
        raise EpisodeAborted(
            f"{prefix}STL parse failed: an integer with more digits than Python converts", upstream_exception="ValueError"
        ) from None
    try:
        return checked(value)
    except NestingTooDeep as exc:  # the authors' code would run it (Q33)
        raise EpisodeAborted(f"{prefix}STL parse failed: the subtask list is {exc}") from None


# ----------------------------------------------------------------------------- corrected


def _parse_corrected(text: str, prefix: str) -> list[dict[str, Any]]:
    body = strip_think(text)
    tagged = first_tag(body, "subtask_list", padded=False, ignore_case=True)
    if tagged is not None:
        body = tagged
    else:
        opened = _OPEN_TAG.search(body)  # closing tag cut off: read what follows the opening one
        if opened:
            body = body[opened.end():]
    body = _FENCE.sub(" ", body)
    value, skipped = first_list_or_object(body)
    if value is None:
        deep = f" ({skipped} nested more than {MAX_JSON_DEPTH} levels deep skipped)" if skipped else ""
        raise EpisodeAborted(f"{prefix}STL parse failed: no non-empty JSON list of objects in the answer{deep}")
    items = _as_items(value)
    if not items or not all(isinstance(item, dict) for item in items):
        raise EpisodeAborted(f"{prefix}STL parse failed: the subtask list is empty or holds non-objects")
    if len(items) > MAX_SUBTASKS:
        raise EpisodeAborted(f"{prefix}STL parse failed: {len(items)} subtasks, more than {MAX_SUBTASKS}")
    items = checked(items)  # depth is bounded already; this replaces lone surrogates
    return [_with_int_step(item, position) for position, item in enumerate(items, start=1)]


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
        try:
            number = int(found.group()) if found else position
        except ValueError:  # more digits than Python converts: not a step number
            number = position
    out = dict(item)
    out["step"] = number  # keeps the key's position when present, else appends it
    return out
