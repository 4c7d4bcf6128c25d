"""Table numbers from per-episode records: SR mean, NE mean, ISR micro ratio, per scene and complexity.

The authors' ``statistic.py`` averages only the episodes that produced an ``evaluate.json``, so
crashed episodes silently vanish from the means (Q28). Here the means are still over the scored
(``status == "ok"``) episodes -- that is what makes the numbers comparable with the paper -- but
every group also says how many episodes were aborted, so nothing drops out unseen.

- ``SR`` and ``NE``: plain means over ok episodes (faithful NE includes the int 0 of no_stop, Q3).
- ``ISR``: Σdone / Σtotal over ok episodes (a micro ratio, Q16), ``None`` when Σtotal <= 0;
  ``ISR_counts`` keeps ``[Σdone, Σtotal]``.
- ``bertscore_f1``: mean of the non-null values of ok episodes, ``None`` if there are none;
  ``bertscore_f1_clean`` the same for the A2A-MI score against the clean instruction, and
  ``bertscore_f1_mistaken`` for the mistake-injected instruction itself against the clean one.
- Complexity split: ``low`` = 2 subtasks, ``high`` = 3 or more; 1 or unknown is in neither group
  and is counted as ``unsplit`` (episodes, any status). The count is the labelled one
  (``subtask_count_source == "label"``) or the STL one; ``complexity`` picks which (see
  :func:`aggregate`) and ``complexity_source`` reports what was used.

Nothing is rounded: the tables format the numbers.

    >>> from taravln_local.record import EpisodeRecord
    >>> recs = [EpisodeRecord("farm_1", "farm", SR=1, NE=0.5, ISR=[2, 2], subtask_count=2, subtask_count_source="label"),
    ...         EpisodeRecord("farm_2", "farm", status="aborted", subtask_count=3, subtask_count_source="label")]
    >>> out = aggregate(recs)
    >>> out["results"]["all"]["SR"], out["results"]["all"]["n"], out["results"]["all"]["aborted"]
    (1.0, 1, 1)
    >>> out["results"]["high"]["n"], out["results"]["high"]["aborted"], out["complexity_source"]
    (0, 1, 'label')
"""

from __future__ import annotations

from typing import Any, Iterable, Sequence

from taravln_local.data.episode import SCENES
from taravln_local.record import EpisodeRecord

COMPLEXITY_CHOICES = ("auto", "label", "stl")
LOW_SUBTASKS = 2  # low complexity: exactly two subtasks
HIGH_SUBTASKS = 3  # high complexity: three or more
#: the groups every results block has besides one per scene: the whole set, then low and high complexity
FIXED_GROUPS = ("all", "low", "high")
#: the BERTScore means of a group: translation vs what was read, translation vs clean, read vs clean (A2A-MI)
BERTSCORES = ("bertscore_f1", "bertscore_f1_clean", "bertscore_f1_mistaken")


def _mean(values: Sequence[float]) -> float | None:
    # plain sequential sum, like a Python-level mean in statistic.py; None for an empty group
    return sum(values) / len(values) if values else None


def group_stats(records: Iterable[EpisodeRecord]) -> dict:
    """SR/NE means, ISR micro ratio and counts for one group of records."""
    records = list(records)
    ok = [r for r in records if r.ok]
    # faithful no_stop with an empty STL writes done = -1 (Q14); statistic.py sums it as is, so do we
    done = sum(r.ISR[0] for r in ok)
    total = sum(r.ISR[1] for r in ok)
    bert = [r.bertscore_f1 for r in ok if r.bertscore_f1 is not None]
    bert_clean = [r.bertscore_f1_clean for r in ok if r.bertscore_f1_clean is not None]
    bert_mistaken = [r.bertscore_f1_mistaken for r in ok if r.bertscore_f1_mistaken is not None]
    return {
        "SR": _mean([r.SR for r in ok]),
        "NE": _mean([r.NE for r in ok]),
        "ISR": done / total if total > 0 else None,
        "ISR_counts": [done, total],
        "bertscore_f1": _mean(bert),
        "bertscore_f1_clean": _mean(bert_clean),
        "bertscore_f1_mistaken": _mean(bert_mistaken),
        "n": len(ok),
        "aborted": len(records) - len(ok),
    }


def ne_by_branch(records: Iterable[EpisodeRecord]) -> dict:
    """NE mean per ``ne_branch`` over ok records ('length' and 'speed' are on different scales, Q11)."""
    groups: dict[str, list] = {}
    for r in records:
        if r.ok and r.ne_branch is not None:
            groups.setdefault(r.ne_branch, []).append(r.NE)
    return {b: {"NE": _mean(v), "n": len(v)} for b, v in sorted(groups.items())}


def complexity_count(record: EpisodeRecord, complexity: str) -> tuple[int | None, str | None]:
    """``(subtask count, source)`` used for the split, or ``(None, None)`` when unavailable.

    ``auto``: the record's ``subtask_count`` with its own source. ``label``: only labelled counts.
    ``stl``: the STL count -- ``subtask_count`` when it came from the STL, else the ISR total,
    which is ``len(STL.json)`` by construction.
    """
    count, source = record.subtask_count, record.subtask_count_source
    if complexity == "auto":
        return (count, source) if count is not None else (None, None)
    if complexity == "label":
        return (count, "label") if count is not None and source == "label" else (None, None)
    if count is not None and source == "stl":
        return count, "stl"
    if record.ISR is not None:
        return record.ISR[1], "stl"
    return None, None


def _complexity_source(sources: set) -> str:
    if not sources:
        return "none"
    if len(sources) == 1:
        return next(iter(sources))
    return "mixed"


def aggregate(records: list[EpisodeRecord], complexity: str = "auto") -> dict:
    """Aggregate samples_a2a.jsonl-like records into the ``results`` block of results.json.

    ``complexity`` is ``auto`` (per record: the labelled count when the dataset has one, else the
    STL count, as the record says), ``label`` or ``stl`` (force one source; records without it
    are unsplit).
    """
    if complexity not in COMPLEXITY_CHOICES:
        raise ValueError(f"unknown complexity source {complexity!r}; expected one of {COMPLEXITY_CHOICES}")
    results: dict[str, Any] = {"all": group_stats(records)}
    branches = ne_by_branch(records)
    if branches:
        results["all"]["NE_by_branch"] = branches

    # scenes in the authors' order, then any other scene name (e.g. a demo set) alphabetically
    present = {r.scene for r in records}
    for scene in [s for s in SCENES if s in present] + sorted(s for s in present - set(SCENES) if s is not None):
        results[scene] = group_stats(r for r in records if r.scene == scene)

    # the split keeps aborted episodes too, so each group reports its own aborted count
    low, high, unsplit, sources = [], [], 0, set()
    for r in records:
        count, source = complexity_count(r, complexity)
        if count is not None and count >= HIGH_SUBTASKS:
            high.append(r)
        elif count == LOW_SUBTASKS:
            low.append(r)
        else:
            unsplit += 1
        if count is not None:
            sources.add(source)
    results["low"] = group_stats(low)
    results["high"] = group_stats(high)
    return {"results": results, "complexity_source": _complexity_source(sources), "unsplit": unsplit}
