"""Paired comparison: exact McNemar, discordant counts, a paired bootstrap equal to a loop, refused mismatches."""

from __future__ import annotations

import doctest
import math
import random
from fractions import Fraction

import pytest

import taravln_local.protocol.paired as paired
from taravln_local.protocol.aggregate import aggregate
from taravln_local.protocol.bootstrap import PAIRED_BOOTSTRAP
from taravln_local.protocol.intervals import NonFiniteValue
from taravln_local.protocol.paired import EpisodeSetMismatch, compare_runs, match_episodes, mcnemar_exact
from taravln_local.record import EpisodeRecord


def rec(eid, SR=0, NE=0.0, ISR=(0, 2), status="ok"):
    return EpisodeRecord(eid, "farm", status=status, SR=SR, NE=NE, ISR=list(ISR) if ISR is not None else None)


def run(outcomes, seed=5):
    """One record per SR outcome, with NE and ISR drawn from ``seed``."""
    rng = random.Random(seed)
    return [rec(f"farm_{i}", SR=sr, NE=rng.uniform(0, 5), ISR=(rng.randrange(0, 4), 3))
            for i, sr in enumerate(outcomes)]


# ----------------------------------------------------------------------------- McNemar
def binomial_p(b, c):
    """Two-sided exact p as the doubled smaller tail of binomial(b + c, 1/2), term by term."""
    n = b + c
    if n == 0:
        return Fraction(1)
    tail = Fraction(0)
    for k in range(min(b, c) + 1):
        tail += Fraction(math.factorial(n), math.factorial(k) * math.factorial(n - k)) / 2 ** n
    return min(Fraction(1), 2 * tail)


def test_mcnemar_known_tables():
    assert mcnemar_exact(10, 2) == Fraction(79, 2048) and round(float(mcnemar_exact(10, 2)), 4) == 0.0386
    assert mcnemar_exact(0, 0) == 1 and mcnemar_exact(5, 5) == 1 and mcnemar_exact(1, 0) == 1
    assert mcnemar_exact(6, 0) == Fraction(1, 32)


@pytest.mark.parametrize("b,c", [(0, 3), (2, 10), (7, 8), (30, 12), (1, 40)])
def test_mcnemar_equals_binomial_sum_and_is_symmetric(b, c):
    assert mcnemar_exact(b, c) == binomial_p(b, c) == mcnemar_exact(c, b)


def test_discordant_counts_and_p_from_known_outcomes():
    # 10 episodes only A solved, 2 only B solved, 5 both, 3 neither
    a = run([1] * 10 + [0] * 2 + [1] * 5 + [0] * 3)
    b = run([0] * 10 + [1] * 2 + [1] * 5 + [0] * 3, seed=6)
    c = compare_runs(a, b, resamples=200)
    assert (c.only_a, c.only_b, c.n, c.excluded) == (10, 2, 20, 0)
    assert c.mcnemar_p == float(Fraction(79, 2048))
    assert c.SR.point == 7 / 20 - 15 / 20 and not c.SR.includes_zero


# ----------------------------------------------------------------------------- paired bootstrap
def reference_delta(a, b, statistic, resamples, seed):
    """(low, high, stderr) of B - A, drawing the same episode positions for both runs."""
    rng = random.Random(seed)
    n, reps = len(a), []
    for _ in range(resamples):
        picks = [int(rng.random() * n) for _ in range(n)]
        vb, va = statistic([b[i] for i in picks]), statistic([a[i] for i in picks])
        if vb is not None and va is not None:
            reps.append(vb - va)
    reps.sort()

    def quantile(q):
        pos = q * (len(reps) - 1)
        below = int(pos)
        above = min(below + 1, len(reps) - 1)
        return reps[below] * (1 - (pos - below)) + reps[above] * (pos - below)

    mean = sum(reps) / len(reps)
    return quantile(0.025), quantile(0.975), math.sqrt(sum((x - mean) ** 2 for x in reps) / (len(reps) - 1))


def mean(records, name):
    return sum(getattr(r, name) for r in records) / len(records)


def micro(records):
    total = sum(r.ISR[1] for r in records)
    return sum(r.ISR[0] for r in records) / total if total > 0 else None


@pytest.mark.parametrize("seed", [0, 9])
def test_paired_bootstrap_equals_reference_loop(seed):
    rng = random.Random(1)
    a = run([int(rng.random() < 0.5) for _ in range(60)], seed=2)
    b = run([int(rng.random() < 0.7) for _ in range(60)], seed=3)
    c = compare_runs(a, b, seed=seed, resamples=300)
    statistics = {"SR": lambda rs: mean(rs, "SR"), "NE": lambda rs: mean(rs, "NE"), "ISR": micro}
    for name, statistic in statistics.items():
        delta = getattr(c, name)
        low, high, stderr = reference_delta(a, b, statistic, 300, seed)
        assert (delta.method, delta.n, delta.seed, delta.resamples) == (PAIRED_BOOTSTRAP, 60, seed, 300)
        assert delta.low == pytest.approx(low, rel=1e-12, abs=1e-15)
        assert delta.high == pytest.approx(high, rel=1e-12, abs=1e-15)
        assert delta.stderr == pytest.approx(stderr, rel=1e-9, abs=1e-15)


def test_points_are_differences_of_the_aggregates():
    a, b = run([1, 0, 1, 1, 0, 0, 1], seed=1), run([0, 0, 1, 1, 1, 1, 1], seed=4)
    c = compare_runs(a, b, resamples=50)
    ra, rb = aggregate(a)["results"]["all"], aggregate(b)["results"]["all"]
    assert (c.SR.point, c.NE.point, c.ISR.point) == (rb["SR"] - ra["SR"], rb["NE"] - ra["NE"], rb["ISR"] - ra["ISR"])


def test_identical_runs_give_zero_delta_with_zero_width():
    a = run([1, 0, 1, 1, 0, 1, 0, 0, 1, 1])
    c = compare_runs(a, [EpisodeRecord.from_json(r.to_json()) for r in reversed(a)], resamples=200)
    for delta in (c.SR, c.NE, c.ISR):
        assert (delta.point, delta.low, delta.high, delta.stderr) == (0.0, 0.0, 0.0, 0.0)
        assert delta.includes_zero
    assert (c.only_a, c.only_b, c.mcnemar_p) == (0, 0, 1.0)
    assert c.to_json()["SR"]["includes_zero"] is True


def test_aborted_in_either_run_is_excluded_and_counted():
    a = run([1, 1, 0, 0])
    b = run([0, 1, 1, 0])
    b[0] = rec("farm_0", SR=None, NE=None, ISR=None, status="aborted")
    a[3] = rec("farm_3", SR=None, NE=None, ISR=None, status="aborted")
    c = compare_runs(a, b, resamples=50)
    assert (c.n, c.excluded, c.only_a, c.only_b) == (2, 2, 0, 1)
    assert c.to_json()["excluded"] == 2
    empty = compare_runs(a[:1], b[:1])
    assert (empty.SR, empty.n, empty.excluded, empty.mcnemar_p) == (None, 0, 1, 1.0)


# ----------------------------------------------------------------------------- refusals
def test_different_episode_sets_are_refused_in_one_line():
    a, b = run([1, 0, 1, 0]), run([1, 0, 1, 0])
    b[3] = rec("farm_99")
    with pytest.raises(EpisodeSetMismatch) as err:
        compare_runs(a, b)
    message = str(err.value)
    assert "\n" not in message and "2 episode ids differ" in message and isinstance(err.value, ValueError)
    with pytest.raises(EpisodeSetMismatch, match="1 episode ids differ"):
        match_episodes(a, a[:3])


def test_duplicate_ids_and_non_finite_values_are_refused():
    a = run([1, 0])
    with pytest.raises(ValueError, match="twice"):
        compare_runs(a, a + [rec("farm_0")])
    b = run([1, 0])
    b[1].NE = math.nan
    with pytest.raises(NonFiniteValue, match="farm_1: NE"):
        compare_runs(a, b)


def test_docstring_examples():
    failed, attempted = doctest.testmod(paired)
    assert failed == 0 and attempted > 0
