"""95% intervals and stderrs for one group's SR, NE, ISR and BERTScore (issue 20, item 4).

Why: a single run prints SR 0.630 with no uncertainty, and on a few hundred episodes a 0.05 gap can be
noise. Each interval sits next to a point value taken from
:func:`~taravln_local.protocol.aggregate.group_stats` itself, so the table numbers (faithful ones
included) stay the same floats, bit for bit.

Which episodes: the ok ones, as in the means (aborted episodes are in no mean); BERTScore the ok
ones that have a score. An ok episode whose SR, NE, ISR or score is NaN or infinite is refused with
:class:`NonFiniteValue`: such a value must never reach a mean.

Every metric but SR's reported one is a percentile bootstrap over episodes (:mod:`.bootstrap`:
``seed`` and ``resamples`` recorded, each group drawing from ``seed`` afresh); ISR's resamples
episodes and recomputes the micro ratio Σdone / Σtotal of each draw.

SR's reported interval is Wilson's score interval (:data:`SR_INTERVAL`): closed form, and it keeps
a width at SR 0 or 1, where a percentile bootstrap collapses to a point. The bootstrap one is kept
as ``SR_bootstrap``; the Wilson stderr is the binomial ``sqrt(p (1 - p) / n)``.

    >>> from taravln_local.record import EpisodeRecord
    >>> recs = [EpisodeRecord(f"farm_{i}", "farm", SR=i % 2, NE=float(i), ISR=[1, 2]) for i in range(10)]
    >>> g = group_intervals(recs, resamples=200)
    >>> g.SR.method, g.SR.point, g.SR.n, round(g.SR.low, 4), round(g.SR.high, 4)
    ('wilson', 0.5, 10, 0.2366, 0.7634)
    >>> g.NE.point, g.NE.low < 4.5 < g.NE.high, g.ISR.point, g.ISR.low == g.ISR.high, g.ISR.resamples
    (4.5, True, 0.5, True, 200)
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass
from typing import Iterable

from taravln_local.data.episode import SCENES
from taravln_local.protocol.aggregate import (BERTSCORES, COMPLEXITY_CHOICES, HIGH_SUBTASKS, LOW_SUBTASKS,
                                              complexity_count, group_stats)
from taravln_local.protocol.bootstrap import (BOOTSTRAP, DEFAULT_RESAMPLES, DEFAULT_SEED, LEVEL, MetricInterval,
                                              Statistic, bootstrap_all, episode_order, from_replicates, mean_of,
                                              ratio_of)
from taravln_local.record import EpisodeRecord

Z = statistics.NormalDist().inv_cdf(0.5 + LEVEL / 2)  # 1.959963984540054
WILSON = "wilson"
SR_INTERVAL = WILSON  # the method of GroupIntervals.SR


class NonFiniteValue(ValueError):
    """An ok episode holds a NaN or infinite metric, none at all, or an SR other than 0 / 1: no mean may include it."""


def _finite(record: EpisodeRecord, name: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise NonFiniteValue(f"{record.episode_id}: {name} is {value!r}; only finite numbers may reach a mean")


def check_scored(record: EpisodeRecord) -> None:
    """Refuse an ok record whose SR (0 or 1), NE, ISR counts or BERTScores are not finite numbers."""
    check_navigation(record)
    for name in BERTSCORES:
        if getattr(record, name) is not None:
            _finite(record, name, getattr(record, name))


def check_navigation(record: EpisodeRecord) -> None:
    """:func:`check_scored` without the BERTScores: what a paired comparison (SR, NE, ISR) is made of."""
    _finite(record, "SR", record.SR)
    if record.SR not in (0, 1):
        raise NonFiniteValue(f"{record.episode_id}: SR is {record.SR!r}; SR must be 0 or 1")
    _finite(record, "NE", record.NE)
    if not isinstance(record.ISR, list) or len(record.ISR) != 2:
        raise NonFiniteValue(f"{record.episode_id}: ISR is {record.ISR!r}; expected [done, total]")
    for value in record.ISR:
        _finite(record, "ISR", value)


def scored(records: Iterable[EpisodeRecord]) -> list[EpisodeRecord]:
    """The ok records, each checked by :func:`check_scored`: the episodes every mean is over."""
    ok = [r for r in records if r.ok]
    for r in ok:
        check_scored(r)
    return ok


def wilson(successes: int, n: int) -> MetricInterval:
    """Wilson's score interval for ``successes`` out of ``n`` (closed form)."""
    p = successes / n
    z2 = Z * Z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = Z / (1 + z2 / n) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    # the bounds lie in [0, 1]; at p = 0 or 1 rounding would put one a hair outside (a printed "-0.000")
    low, high = max(0.0, centre - half), min(1.0, centre + half)
    return MetricInterval(p, low, high, math.sqrt(p * (1 - p) / n), WILSON, n)


@dataclass(frozen=True)
class GroupIntervals:
    """One group's intervals; a metric is None where the group has no value for it (see group_stats)."""

    SR: MetricInterval | None  # the reported SR interval, made by SR_interval
    SR_bootstrap: MetricInterval | None
    NE: MetricInterval | None
    ISR: MetricInterval | None
    bertscore_f1: MetricInterval | None
    bertscore_f1_clean: MetricInterval | None
    bertscore_f1_mistaken: MetricInterval | None = None
    SR_interval: str = SR_INTERVAL

    def to_json(self) -> dict[str, object]:
        out: dict[str, object] = {}
        for name in ("SR", "SR_bootstrap", "NE", "ISR", *BERTSCORES):
            interval = getattr(self, name)
            out[name] = interval.to_json() if interval is not None else None
        out["SR_interval"] = self.SR_interval
        return out


def _bootstraps(plans: dict[str, tuple[float, int, Statistic]], resamples: int,
                seed: int) -> dict[str, MetricInterval | None]:
    # metrics over the same n get the same draws anyway (same seed): draw them once, together
    out: dict[str, MetricInterval | None] = {}
    for n in sorted({n for _, n, _ in plans.values()}):
        names = [name for name, (_, size, _) in plans.items() if size == n]
        reps = bootstrap_all(n, {name: plans[name][2] for name in names}, resamples, seed)
        out.update({name: from_replicates(plans[name][0], reps[name], BOOTSTRAP, n, seed) for name in names})
    return out


def group_intervals(records: Iterable[EpisodeRecord], seed: int = DEFAULT_SEED,
                    resamples: int = DEFAULT_RESAMPLES) -> GroupIntervals:
    """Intervals for one group's records (any status: only the ok ones count, as in the means)."""
    records = list(records)
    checked = scored(records)  # before any sum: a None or NaN never reaches one
    stats = group_stats(records)  # the points: the aggregate's own floats, summed in the records' order
    # the draws: over the episodes in a fixed order, whatever order the records came in (see .bootstrap)
    ok = sorted(checked, key=lambda r: episode_order(r.episode_id))
    plans: dict[str, tuple[float, int, Statistic]] = {
        "SR": (stats["SR"], len(ok), mean_of([r.SR for r in ok])),
        "NE": (stats["NE"], len(ok), mean_of([r.NE for r in ok])),
        "ISR": (stats["ISR"], len(ok), ratio_of([r.ISR[0] for r in ok], [r.ISR[1] for r in ok])),
    }
    for name in BERTSCORES:
        values = [getattr(r, name) for r in ok if getattr(r, name) is not None]
        plans[name] = (stats[name], len(values), mean_of(values))
    # a metric the group has no value for (no ok episode, no score, Σtotal <= 0) has no interval
    found = _bootstraps({k: v for k, v in plans.items() if v[0] is not None}, resamples, seed)
    # successes / n is the aggregate's sum / len: SR is 0 or 1, so the sum is exact either way
    return GroupIntervals(
        SR=wilson(sum(r.SR for r in ok), len(ok)) if ok else None,
        SR_bootstrap=found.get("SR"),
        NE=found.get("NE"),
        ISR=found.get("ISR"),
        bertscore_f1=found.get("bertscore_f1"),
        bertscore_f1_clean=found.get("bertscore_f1_clean"),
        bertscore_f1_mistaken=found.get("bertscore_f1_mistaken"),
    )


def groups(records: list[EpisodeRecord], complexity: str = "auto") -> dict[str, list[EpisodeRecord]]:
    """The records of each group :func:`~taravln_local.protocol.aggregate.aggregate` reports, same keys and order."""
    if complexity not in COMPLEXITY_CHOICES:
        raise ValueError(f"unknown complexity source {complexity!r}; expected one of {COMPLEXITY_CHOICES}")
    out = {"all": list(records)}
    present = {r.scene for r in records}
    for scene in [s for s in SCENES if s in present] + sorted(s for s in present - set(SCENES) if s is not None):
        out[scene] = [r for r in records if r.scene == scene]
    counts = [complexity_count(r, complexity)[0] for r in records]
    out["low"] = [r for r, c in zip(records, counts) if c == LOW_SUBTASKS]
    out["high"] = [r for r, c in zip(records, counts) if c is not None and c >= HIGH_SUBTASKS]
    return out


def intervals_by_group(records: list[EpisodeRecord], complexity: str = "auto", seed: int = DEFAULT_SEED,
                       resamples: int = DEFAULT_RESAMPLES) -> dict[str, GroupIntervals]:
    """:func:`group_intervals` for every group of the aggregate (each group draws from ``seed`` afresh)."""
    return {name: group_intervals(members, seed, resamples) for name, members in groups(records, complexity).items()}
