"""The scores a record may hold, checked before a report recomputes anything from them (issue 29, item 11).

A report recomputes every mean from the records, and a folder whose ``results.json`` was re-made from
hand-edited records agrees with them number for number -- so agreement alone let ``NE -1e300`` or an
``ISR [5, 2]`` (ISR 1.09, its interval up to 1.75) into a table. Each ok record is held to what the
scorers (:mod:`~taravln_local.protocol.faithful`, :mod:`~taravln_local.protocol.corrected`) can write:

- ``SR`` is 0 or 1;
- ``NE`` is a finite number from 0 to :data:`MAX_NE_M`: it is at most the path length, which the dataset
  check bounds by :data:`~taravln_local.data.validate.MAX_LENGTH_M`, or the label's forward time at
  1.3 m/s, at most 3,600 s (:data:`~taravln_local.data.validate.MAX_STOP_START_S`) x 1.3 = 4,680 m;
- ``ISR`` is ``[done, total]``, two integers with ``0 <= done <= total`` -- and the one exception the
  faithful protocol writes: ``[-1, 0]`` for an episode that never stopped with an empty subtask list
  (``done = total - 1``, Q14);
- a BERTScore is absent or a number, NaN included (an older folder's, shown as the records hold it),
  never infinite.

Anything else is refused with one line naming the episode, the field and what it may be. Aborted
records hold no scores and are not checked.

    plausible_records(records)   # UsageError: "farm_1: NE is -1e+300; NE is a distance from 0 to 10,000 m"
"""

from __future__ import annotations

import math
from typing import Iterable

from taravln_local.data.validate import MAX_LENGTH_M
from taravln_local.errors import UsageError
from taravln_local.protocol.aggregate import BERTSCORES
from taravln_local.record import EpisodeRecord

#: the largest navigation error a scorer can write, in metres (see the module docstring)
MAX_NE_M = MAX_LENGTH_M
#: the faithful protocol's ISR for a no_stop episode with an empty subtask list (Q14)
FAITHFUL_EMPTY_NO_STOP = [-1, 0]


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _is_count(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _sr_problem(sr: object) -> str | None:
    return None if _is_number(sr) and sr in (0, 1) else f"SR is {sr!r}; SR is 0 or 1"


def _ne_problem(ne: object) -> str | None:
    if _is_number(ne) and 0 <= ne <= MAX_NE_M:  # NaN and infinities fail the comparison
        return None
    return f"NE is {ne!r}; NE is a distance from 0 to {MAX_NE_M:,.0f} m"


def _isr_problem(record: EpisodeRecord) -> str | None:
    isr = record.ISR
    if isinstance(isr, list) and len(isr) == 2 and all(_is_count(v) for v in isr):
        done, total = isr
        if 0 <= done <= total:
            return None
        if isr == FAITHFUL_EMPTY_NO_STOP and record.type == "no_stop" and record.protocol in (None, "faithful"):
            return None
    return (f"ISR is {isr!r}; ISR is [done, total], two integers with 0 <= done <= total "
            f"({FAITHFUL_EMPTY_NO_STOP} only for a faithful no_stop with no subtasks)")


def _bertscore_problem(record: EpisodeRecord) -> str | None:
    for name in BERTSCORES:
        value = getattr(record, name)
        if value is not None and not (_is_number(value) and not math.isinf(value)):
            return f"{name} is {value!r}; a BERTScore is a finite number (or none)"
    return None


def record_problem(record: EpisodeRecord) -> str | None:
    """Why an ok record's scores are none a scorer writes (``"NE is -1e+300; ..."``), or None."""
    if not record.ok:
        return None
    return (_sr_problem(record.SR) or _ne_problem(record.NE) or _isr_problem(record)
            or _bertscore_problem(record))


def plausible_records(records: Iterable[EpisodeRecord]) -> None:
    """:class:`UsageError` (the caller names the folder) for the first ok record holding an impossible score."""
    for record in records:
        problem = record_problem(record)
        if problem:
            raise UsageError(f"{record.episode_id}: {problem}")
