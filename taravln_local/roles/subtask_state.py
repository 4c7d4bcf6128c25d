"""The subtask states carried between decision steps, exactly as the authors' decide loop does it.

The navigator sees the subtask list with a ``state`` per subtask (pending / doing / done) and answers
with a ``<state>`` line that keeps or changes one of them. :class:`SubtaskTracker` holds the list
(STL.json), the snapshot log (log.json) and the authors' update rules (docs/evaluator.md §3.3, Q18-Q20):

``faithful`` (default, reproduces the paper's numbers):

* ``merged(t)``: STL items (key order kept) + ``state`` from the *last* log snapshot with time <= t,
  scanning in file order and stopping at the first later one (Q29); a step missing from the
  snapshot is ``"unknown"``; no snapshot qualifies -> ``ValueError``.
* ``apply(state, t, next_t)``: ``'keep' in state`` keeps; ``'change' in state`` runs
  ``NO\\.(\\d+)\\s+changes from (\\w+)\\s+to (\\w+)`` (first match, case-sensitive) and sets the new
  state of the item whose ``step == int(n)`` when its current state equals the old one -- any new
  word is accepted (``pending -> done``, ``completed``), string step ids never match; both substrings
  -> the change wins; neither -> the previous step's list is reused (stale), and on the very first
  step the authors crash with ``UnboundLocalError``; ``state is None`` crashes with ``TypeError``.
  The crashes become :class:`EpisodeAborted` naming that exception.

``corrected``: a missing or unrecognised state keeps; tags and words are case-insensitive; ``No.1``,
``NO. 1`` and quoted states are read; step ids compare as ints; a change is applied only if it is
``pending -> doing`` or ``doing -> done`` from the current state (up to :data:`MAX_CHANGES` change
phrases in one answer are applied in order, the rest ignored with one rejection); everything else keeps
and is recorded in ``rejections`` (the state text cut to :data:`REJECTED_TEXT_CHARS` characters: it is
whole in the step's record, and 36,000 full copies from one hostile episode made a 1.2 GB record).

Model text never raises anything but :class:`EpisodeAborted`: a subtask whose ``step`` cannot be a dict
key (a list or object) aborts as the authors' ``merge_stl_and_state`` crashes (``TypeError``); a
``NO.n`` of more than 4,300 digits aborts as their ``int()`` crashes (``ValueError``, faithful) or is no
such subtask (corrected). A ``NaN`` step never matches its state (``"unknown"``), as in the authors' code,
which reads both files back from JSON at each step and so compares two distinct NaN objects.

    tracker = SubtaskTracker(stl)                     # log = [{"time": "0'0", "subtask_list": [... pending]}]
    merged = tracker.merged("0'0")                    # -> Navigator.conversation(...)
    tracker.apply("Subtask NO.1 changes from pending to doing", "0'0", "0'2")
    tracker.log[-1]   # {"time": "0'2", "subtask_list": [{"step": 1, "state": "doing"}, ...]}
    tracker.rewrite_subtask(1, "walk to the red barrel")   # IMAC's check: (True, the old text)

``rewrite_subtask`` changes a subtask's text (IMAC-AgriVLN rewrites STL.json in place); the list given to the
tracker is copied on the first rewrite, so the record's ``subtask_list`` keeps the list as it was built.
"""

from __future__ import annotations

import copy
import re
from typing import Any

from taravln_local.actions import CHANGES, STATES
from taravln_local.errors import EpisodeAborted
from taravln_local.roles.tags import check_mode
from taravln_local.timecode import to_seconds

#: Change phrases read from one corrected-mode answer (an honest one has one or two).
MAX_CHANGES = 8
#: Characters of the state text kept in each rejection.
REJECTED_TEXT_CHARS = 200

_FAITHFUL_CHANGE = re.compile(r"NO\.(\d+)\s+changes from (\w+)\s+to (\w+)")
_CORRECTED_CHANGE = re.compile(
    r"NO\.?\s*(\d+)\s+changes?\s+from\s+[\"'“‘]?(\w+)[\"'”’]?\s+to\s+[\"'“‘]?(\w+)[\"'”’]?",
    re.IGNORECASE,
)
_KEEP = re.compile(r"keep", re.IGNORECASE)


def _as_int(value: Any) -> int | None:
    if isinstance(value, bool):
        return None
    if isinstance(value, int):
        return value
    try:
        return int(str(value).strip())
    except ValueError:  # not a number, or more digits than Python converts
        return None


def _cut(text: str, limit: int) -> str:
    """``text``, or its first ``limit - 3`` characters and ``...`` when it is longer than ``limit``."""
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _brief(value: Any, limit: int = 120) -> str:
    return _cut(repr(value), limit)


def _is_nan(value: Any) -> bool:
    return isinstance(value, float) and value != value


class SubtaskTracker:
    def __init__(
        self,
        stl: list[Any],
        mode: str = "faithful",
        *,
        episode_id: str | None = None,
        log: list[dict[str, Any]] | None = None,
        none_keeps: bool = False,
    ):
        """``stl`` is the parsed subtask list; ``log`` resumes from an existing log.json (default: fresh).

        ``none_keeps``: a missing ``<state>`` keeps the states in faithful mode too, as the AgriVLN code
        from 2025-10-23 on does (variants ``agrivln`` and ``imac``, docs/evaluator.md §5; Q19).

        Items that are not objects or lack ``step`` abort as the authors' ``generate_initial_stl_state``
        would crash (``TypeError`` / ``KeyError``).
        """
        self.mode = check_mode(mode)
        self.none_keeps = none_keeps
        self.episode_id = episode_id
        self._prefix = f"{episode_id}: " if episode_id else ""
        for item in stl:
            if not isinstance(item, dict):
                raise EpisodeAborted(f"{self._prefix}STL item is not an object: {_brief(item)}", upstream_exception="TypeError")
            if "step" not in item:
                raise EpisodeAborted(f"{self._prefix}STL item has no 'step': {_brief(item)}", upstream_exception="KeyError")
            try:
                hash(item["step"])
            except TypeError:  # the authors' merge builds {step: state}: unhashable type
                raise EpisodeAborted(
                    f"{self._prefix}STL step is not a number or string: {_brief(item['step'])}", upstream_exception="TypeError"
                ) from None
        self.stl = stl
        self.log: list[dict[str, Any]] = (
            copy.deepcopy(log)
            if log is not None
            else [{"time": "0'0", "subtask_list": [{"step": s["step"], "state": "pending"} for s in stl]}]
        )
        self.rejections: list[dict[str, Any]] = []
        self._own_stl = False  # the STL items are the caller's until the first rewrite copies them
        self._previous: list[dict[str, Any]] | None = None  # the authors' ``new_STL`` of the last step

    # ------------------------------------------------------------------------- reading

    def merged(self, time_str: str) -> list[dict[str, Any]]:
        """``merge_stl_and_state``: STL items plus the state in force at ``time_str``."""
        target = to_seconds(time_str)
        snapshot = None
        for entry in self.log:
            if to_seconds(entry["time"]) <= target:
                snapshot = entry
            else:
                break
        if snapshot is None:
            raise ValueError(f"[Error] No matching STL state found for time {time_str}")
        states = {s["step"]: s["state"] for s in snapshot["subtask_list"]}
        out = []
        for item in self.stl:
            merged = dict(item)
            merged["state"] = "unknown" if _is_nan(item["step"]) else states.get(item["step"], "unknown")
            out.append(merged)
        return out

    # ------------------------------------------------------------------------- updating

    def rewrite_subtask(self, step: Any, text: Any) -> tuple[bool, Any]:
        """IMAC's list update: the first subtask whose ``step`` equals ``step`` gets ``text`` as its ``subtask``
        (any value, None included, as the authors write it); ``(False, None)`` when no step matches, else
        ``(True, the text it had)``. Later ``merged`` lists carry the new text; states are untouched."""
        for i, item in enumerate(self.stl):
            if item.get("step") == step:
                if not self._own_stl:
                    self.stl, self._own_stl = [dict(x) for x in self.stl], True
                before = item.get("subtask")
                self.stl[i]["subtask"] = text
                return True, before
        return False, None

    def apply(self, state_text: str | None, time_str: str, next_time_str: str) -> None:
        """Update the states from one ``<state>`` answer given at ``time_str``; log them at ``next_time_str``."""
        current = self.merged(time_str)
        if self.mode == "faithful":
            new = self._apply_faithful(state_text, time_str, current)
        else:
            new = self._apply_corrected(state_text, time_str, current)
        self._previous = new
        self.log.append(
            {"time": next_time_str, "subtask_list": [{"step": s["step"], "state": s["state"]} for s in new]}
        )

    def _apply_faithful(self, state: str | None, time_str: str, current: list[dict[str, Any]]) -> list[dict[str, Any]]:
        if state is None and self.none_keeps:  # AgriVLN HEAD: a missing state is a keep
            return current
        if state is None:  # upstream: `'keep' in None`
            raise EpisodeAborted(f"{self._prefix}state tag missing at {time_str}", upstream_exception="TypeError")
        new = self._previous
        if "keep" in state:
            new = current
        if "change" in state:
            match = _FAITHFUL_CHANGE.search(state)
            if match:
                try:
                    step = int(match.group(1))
                except ValueError:  # more digits than Python converts: the authors' extract_state crashes
                    raise EpisodeAborted(
                        f"{self._prefix}state at {time_str}: NO. followed by {len(match.group(1))} digits",
                        upstream_exception="ValueError",
                    ) from None
                old, to = match.group(2), match.group(3)
                for item in current:
                    if item["step"] == step:  # int compare: "1" never matches
                        if item["state"] == old:
                            item["state"] = to  # no validation of the new state (Q20)
                        break
            new = current
        if new is None:  # neither substring on the very first step: `new_STL` was never bound
            raise EpisodeAborted(
                f"{self._prefix}state {_brief(state)} at {time_str} neither keeps nor changes (first step)",
                upstream_exception="UnboundLocalError",
            )
        return new

    def _apply_corrected(self, state: str | None, time_str: str, current: list[dict[str, Any]]) -> list[dict[str, Any]]:
        if state is None:
            self._reject(time_str, state, "state tag missing; kept")
            return current
        changes = list(_CORRECTED_CHANGE.finditer(state))
        if not changes:
            if not _KEEP.search(state):
                self._reject(time_str, state, "state text neither keeps nor changes; kept")
            return current
        by_step = {_as_int(item["step"]): item for item in current}
        if len(changes) > MAX_CHANGES:
            self._reject(time_str, state, f"{len(changes) - MAX_CHANGES} change phrases after the first {MAX_CHANGES} ignored")
            changes = changes[:MAX_CHANGES]
        for match in changes:
            step, old, to = _as_int(match.group(1)), match.group(2).lower(), match.group(3).lower()
            item = by_step.get(step) if step is not None else None
            if item is None:
                digits = match.group(1)
                shown = step if len(digits) <= 12 else f"{digits[:9]}... ({len(digits)} digits)"
                self._reject(time_str, state, f"no subtask NO.{shown}")
            elif old not in STATES or to not in STATES:
                self._reject(time_str, state, f"unknown state in {_brief(old, 40)} -> {_brief(to, 40)}")
            elif str(item["state"]).lower() != old:
                self._reject(time_str, state, f"subtask NO.{step} is {_brief(item['state'], 40)}, not {_brief(old, 40)}")
            elif (old, to) not in CHANGES:
                self._reject(time_str, state, f"transition {old} -> {to} not allowed")
            else:
                item["state"] = to
        return current

    def _reject(self, time_str: str, state: str | None, reason: str) -> None:
        state = None if state is None else _cut(state, REJECTED_TEXT_CHARS)
        self.rejections.append({"time": time_str, "state": state, "reason": reason})
