"""Paired comparison of two runs over the same episodes: ΔSR, ΔNE, ΔISR and McNemar (issue 20, item 5).

Why paired: two runs on the same episodes share each episode's difficulty, so the honest question is
"which episodes did B solve that A did not, and is the difference's interval clear of 0?" -- a
narrower question than comparing two independent intervals.

- Episodes are matched by ``episode_id``. Two runs over different episode sets are refused with
  :class:`EpisodeSetMismatch` (one line: how many ids differ); they are never matched silently on
  the intersection. An episode aborted in either run is in no Δ and is counted in ``excluded``.
- Δ is B minus A (A the baseline), each side computed as the aggregate computes it, over the paired
  episodes: SR and NE means, ISR the micro ratio Σdone / Σtotal.
- Intervals: a paired percentile bootstrap (:mod:`.bootstrap`): each replicate draws episode ids
  once and uses the same ids for both runs.
- The paired values are checked (:func:`~.intervals.check_navigation`): an ok episode whose SR is not
  0 / 1, or whose NE or ISR counts are not finite, raises :class:`~.intervals.NonFiniteValue`. The
  BERTScores are not checked: no Δ is made of them.
- SR: the discordant counts (``only_a``: A solved, B did not; ``only_b`` the reverse) and the exact
  two-sided McNemar p-value, a binomial(b + c, 1/2) test on them: 1.0 with no discordant pairs.

    >>> from taravln_local.record import EpisodeRecord
    >>> a = [EpisodeRecord(f"farm_{i}", "farm", SR=int(i < 3), NE=1.0, ISR=[1, 2]) for i in range(20)]
    >>> b = [EpisodeRecord(f"farm_{i}", "farm", SR=int(i < 13), NE=1.0, ISR=[1, 2]) for i in range(20)]
    >>> c = compare_runs(a, b, resamples=500)
    >>> c.only_a, c.only_b, c.mcnemar_p, c.SR.point, c.SR.includes_zero, c.NE.includes_zero
    (0, 10, 0.001953125, 0.5, False, True)
    >>> mcnemar_exact(10, 2)
    Fraction(79, 2048)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from typing import Sequence

from taravln_local.protocol.bootstrap import (DEFAULT_RESAMPLES, DEFAULT_SEED, PAIRED_BOOTSTRAP, MetricInterval,
                                              Statistic, bootstrap_all, episode_order, from_replicates, mean_of,
                                              ratio_of)
from taravln_local.protocol.intervals import check_navigation
from taravln_local.record import EpisodeRecord


class EpisodeSetMismatch(ValueError):
    """The two runs hold different episode ids: a paired comparison would compare different things."""


def mcnemar_exact(only_a: int, only_b: int) -> Fraction:
    """Exact two-sided McNemar p: ``min(1, 2 P(X <= min(b, c)))`` for X ~ binomial(b + c, 1/2)."""
    n = only_a + only_b
    if n == 0:
        return Fraction(1)
    tail = sum(math.comb(n, k) for k in range(min(only_a, only_b) + 1))
    return min(Fraction(1), Fraction(2 * tail, 2 ** n))


def _by_id(records: Sequence[EpisodeRecord], run: str) -> dict[str, EpisodeRecord]:
    out: dict[str, EpisodeRecord] = {}
    for r in records:
        if r.episode_id in out:
            raise ValueError(f"run {run} holds episode {r.episode_id!r} twice")
        out[r.episode_id] = r
    return out


def match_episodes(a: Sequence[EpisodeRecord],
                   b: Sequence[EpisodeRecord]) -> list[tuple[EpisodeRecord, EpisodeRecord]]:
    """``(A's record, B's record)`` per episode id, in the authors' episode order (the draws' order, see
    :mod:`.bootstrap`); refuses different episode sets."""
    by_a, by_b = _by_id(a, "A"), _by_id(b, "B")
    only_a, only_b = by_a.keys() - by_b.keys(), by_b.keys() - by_a.keys()
    if only_a or only_b:
        raise EpisodeSetMismatch(
            f"paired comparison refused: {len(only_a) + len(only_b)} episode ids differ between the runs "
            f"({len(only_a)} only in A, {len(only_b)} only in B, e.g. {sorted(only_a | only_b)[0]!r})")
    return [(by_a[eid], by_b[eid]) for eid in sorted(by_a, key=episode_order)]


def _difference(of_b: Statistic, of_a: Statistic) -> Statistic:
    def delta(idx: list[int]) -> float | None:
        vb, va = of_b(idx), of_a(idx)
        return None if vb is None or va is None else vb - va
    return delta


@dataclass(frozen=True)
class PairedComparison:
    """B against baseline A over ``n`` episodes scored in both; a Δ is None where a side has no value."""

    SR: MetricInterval | None
    NE: MetricInterval | None
    ISR: MetricInterval | None
    only_a: int  # episodes A solved and B did not
    only_b: int  # episodes B solved and A did not
    mcnemar_p: float
    n: int
    excluded: int  # episodes aborted in A, in B or in both: in no Δ

    def to_json(self) -> dict[str, object]:
        out: dict[str, object] = {}
        for name in ("SR", "NE", "ISR"):
            delta = getattr(self, name)
            out[name] = None if delta is None else {**delta.to_json(), "includes_zero": delta.includes_zero}
        out.update(only_a=self.only_a, only_b=self.only_b, mcnemar_p=self.mcnemar_p, n=self.n,
                   excluded=self.excluded)
        return out


def _deltas(differences: dict[str, Statistic], n: int, resamples: int, seed: int) -> dict[str, MetricInterval | None]:
    # the paired bootstrap: one draw of episode indices per replicate, used by both runs and every Δ
    points = {name: delta(list(range(n))) for name, delta in differences.items()}
    defined = {name: delta for name, delta in differences.items() if points[name] is not None}
    reps = bootstrap_all(n, defined, resamples, seed)
    return {name: from_replicates(points[name], reps[name], PAIRED_BOOTSTRAP, n, seed) if name in defined else None
            for name in differences}


def compare_runs(a: Sequence[EpisodeRecord], b: Sequence[EpisodeRecord], seed: int = DEFAULT_SEED,
                 resamples: int = DEFAULT_RESAMPLES) -> PairedComparison:
    """Compare run ``b`` with baseline run ``a`` over the same episodes (see the module docstring)."""
    pairs = match_episodes(a, b)
    both = [(ra, rb) for ra, rb in pairs if ra.ok and rb.ok]
    for ra, rb in both:
        check_navigation(ra)  # not the BERTScores: no Δ is made of them, and an older folder's may be NaN
        check_navigation(rb)
    n = len(both)
    if n == 0:
        return PairedComparison(None, None, None, 0, 0, 1.0, 0, len(pairs))
    sides: dict[str, dict[str, Statistic]] = {}
    for side, records in (("a", [ra for ra, _ in both]), ("b", [rb for _, rb in both])):
        sides[side] = {
            "SR": mean_of([r.SR for r in records]),
            "NE": mean_of([r.NE for r in records]),
            "ISR": ratio_of([r.ISR[0] for r in records], [r.ISR[1] for r in records]),
        }
    deltas = _deltas({m: _difference(sides["b"][m], sides["a"][m]) for m in ("SR", "NE", "ISR")}, n, resamples, seed)
    only_a = sum(1 for ra, rb in both if ra.SR == 1 and rb.SR == 0)
    only_b = sum(1 for ra, rb in both if ra.SR == 0 and rb.SR == 1)
    return PairedComparison(deltas["SR"], deltas["NE"], deltas["ISR"], only_a, only_b,
                            float(mcnemar_exact(only_a, only_b)), n, len(pairs) - n)
