"""The percentile bootstrap both interval modules share: draws, replicates, the 95% interval they give.

Why a module of its own: :mod:`.intervals` (one run, per group) and :mod:`.paired` (two runs over the
same episodes) must draw exactly alike, so a recorded ``seed`` and ``resamples`` mean one thing.

The draws, reproducible in any language with a Mersenne Twister: ``rng = random.Random(seed)``; each
replicate draws ``n`` indices ``int(rng.random() * n)``, in order, and evaluates the statistic on
them. The indices point into the episodes sorted in the authors' order (:data:`episode_order`:
scene, then number), never into the order a run happened to finish them in, so ``run`` (whose
samples file is in completion order, which depends on the batch size) and ``score`` of its folder
draw the same episodes. The interval is the 2.5th and 97.5th percentile of the replicates (linear interpolation between
order statistics, numpy's default); the stderr their sample standard deviation. A replicate whose
statistic is undefined (a ratio over Σtotal <= 0) still uses its draws but is left out, so
``MetricInterval.resamples`` says how many replicates the interval came from.

    >>> values = [0.0, 1.0, 2.0, 3.0]
    >>> reps = bootstrap(len(values), mean_of(values), resamples=500, seed=0)
    >>> iv = from_replicates(1.5, reps, BOOTSTRAP, n=4, seed=0)
    >>> iv.point, iv.low < 1.5 < iv.high, iv.resamples, iv.includes_zero
    (1.5, True, 500, False)
"""

from __future__ import annotations

import math
import random
import statistics
from dataclasses import asdict, dataclass
from typing import Callable, Mapping, Sequence

from taravln_local.data.load import episode_sort_key

LEVEL = 0.95
DEFAULT_SEED = 0
DEFAULT_RESAMPLES = 2000
BOOTSTRAP = "bootstrap-percentile"
PAIRED_BOOTSTRAP = "paired-bootstrap-percentile"

def episode_order(episode_id: str) -> tuple[int, str, int]:
    """The sort key of the episodes the indices point into (the authors' order, as ``discover_episodes``)."""
    return episode_sort_key(episode_id)


#: a statistic of one draw: the drawn indices in, a value (or None: undefined for this draw) out
Statistic = Callable[[list[int]], float | None]


@dataclass(frozen=True)
class MetricInterval:
    """A point value with its 95% interval: ``resamples`` and ``seed`` are None for a closed form."""

    point: float
    low: float
    high: float
    stderr: float
    method: str
    n: int
    resamples: int | None = None
    seed: int | None = None

    @property
    def includes_zero(self) -> bool:
        return self.low <= 0.0 <= self.high

    def to_json(self) -> dict[str, float | int | str | None]:
        return asdict(self)


def bootstrap(n: int, statistic: Statistic, resamples: int, seed: int) -> list[float]:
    """The defined replicates of ``statistic`` over ``resamples`` draws of ``n`` indices (module docstring)."""
    return bootstrap_all(n, {"_": statistic}, resamples, seed)["_"]


def bootstrap_all(n: int, statistics: Mapping[str, Statistic], resamples: int, seed: int) -> dict[str, list[float]]:
    """:func:`bootstrap` of several statistics on the same draws: what each would get alone, drawn once."""
    if resamples < 2:
        raise ValueError(f"resamples must be at least 2, got {resamples}")
    uniform = random.Random(seed).random
    replicates: dict[str, list[float]] = {name: [] for name in statistics}
    for _ in range(resamples):
        idx = [int(uniform() * n) for _ in range(n)]
        for name, statistic in statistics.items():
            value = statistic(idx)
            if value is not None:
                replicates[name].append(value)
    return replicates


def percentile(ordered: Sequence[float], q: float) -> float:
    """The ``q`` quantile of sorted values, linear between order statistics (numpy's default)."""
    h = (len(ordered) - 1) * q
    lo = math.floor(h)
    if lo + 1 >= len(ordered):
        return ordered[lo]
    return ordered[lo] + (h - lo) * (ordered[lo + 1] - ordered[lo])


def from_replicates(point: float, replicates: list[float], method: str, n: int, seed: int) -> MetricInterval | None:
    """The percentile interval and stderr of bootstrap replicates; None when none was defined."""
    if not replicates:
        return None
    ordered = sorted(replicates)
    tail = (1 - LEVEL) / 2
    stderr = statistics.stdev(replicates) if len(replicates) > 1 else 0.0
    return MetricInterval(point, percentile(ordered, tail), percentile(ordered, 1 - tail), stderr, method, n,
                          len(replicates), seed)


def mean_of(values: Sequence[float]) -> Statistic:
    """The mean of the drawn values, computed as the aggregate computes it (sum, then divide)."""
    return lambda idx: sum([values[i] for i in idx]) / len(idx)


def ratio_of(done: Sequence[int], total: Sequence[int]) -> Statistic:
    """ISR's micro ratio of the drawn episodes: Σdone / Σtotal, None when Σtotal <= 0."""
    def ratio(idx: list[int]) -> float | None:
        t = sum([total[i] for i in idx])
        return sum([done[i] for i in idx]) / t if t > 0 else None
    return ratio
