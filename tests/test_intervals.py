"""Per-group intervals: the aggregate's exact points, a bootstrap equal to a loop written here, Wilson's closed form.

The reference bootstrap below is written independently of :mod:`taravln_local.protocol.bootstrap`:
the same recorded procedure (``random.Random(seed)``, indices ``int(random() * n)``, percentiles
interpolated linearly, sample standard deviation) in a plain loop.
"""

from __future__ import annotations

import doctest
import importlib
import math
import random

import pytest

from taravln_local.protocol.aggregate import aggregate
from taravln_local.protocol.bootstrap import BOOTSTRAP, MetricInterval, bootstrap, percentile
from taravln_local.protocol.intervals import (SR_INTERVAL, WILSON, NonFiniteValue, group_intervals, groups,
                                              intervals_by_group, wilson)
from taravln_local.record import EpisodeRecord


def rec(eid, scene, SR=0, NE=0.0, ISR=(0, 2), status="ok", bert=None, count=None, **extra):
    return EpisodeRecord(eid, scene, status=status, SR=SR, NE=NE, ISR=list(ISR) if ISR is not None else None,
                         bertscore_f1=bert, subtask_count=count,
                         subtask_count_source="label" if count is not None else None, **extra)


RECORDS = [
    rec("village_1", "village", SR=1, NE=0.5, ISR=(3, 3), bert=0.75, count=3),
    rec("farm_1", "farm", SR=1, NE=1.5, ISR=(2, 2), bert=0.5, count=2),
    rec("farm_2", "farm", SR=0, NE=0, ISR=(1, 2), count=2),          # faithful no_stop: int 0 NE
    rec("farm_3", "farm", SR=None, NE=None, ISR=None, status="aborted", count=4),
    rec("forest_1", "forest", SR=0, NE=4.0, ISR=(0, 4), bert=0.25, count=5),
    rec("forest_2", "forest", SR=0, NE=2.0, ISR=(-1, 0), count=1),   # total 0 -> done -1 kept as is
    rec("forest_3", "forest", SR=1, NE=0.1, ISR=(2, 3), bert=0.1 + 0.2, count=3),
]


def synthetic(n, seed=7):
    rng = random.Random(seed)
    return [rec(f"farm_{i}", "farm", SR=int(rng.random() < 0.6), NE=rng.uniform(0, 6),
                ISR=(rng.randrange(0, 4), 3), bert=rng.random()) for i in range(n)]


# ----------------------------------------------------------------------------- reference
def reference(values, statistic, resamples, seed):
    """(low, high, stderr, used) of a percentile bootstrap, as a plain loop."""
    rng = random.Random(seed)
    reps = []
    for _ in range(resamples):
        draw = []
        for _ in range(len(values)):
            draw.append(values[int(rng.random() * len(values))])
        value = statistic(draw)
        if value is not None:
            reps.append(value)
    reps.sort()

    def quantile(q):
        pos = q * (len(reps) - 1)
        below, frac = int(pos), pos - int(pos)
        above = min(below + 1, len(reps) - 1)
        return reps[below] * (1 - frac) + reps[above] * frac

    mean = sum(reps) / len(reps)
    stderr = math.sqrt(sum((x - mean) ** 2 for x in reps) / (len(reps) - 1))
    return quantile(0.025), quantile(0.975), stderr, len(reps)


def mean(draw):
    return sum(draw) / len(draw)


def micro(draw):
    total = sum(t for _, t in draw)
    return sum(d for d, _ in draw) / total if total > 0 else None


def assert_matches(interval: MetricInterval, ref, n, seed):
    low, high, stderr, used = ref
    assert interval.method == BOOTSTRAP and interval.n == n and interval.seed == seed and interval.resamples == used
    assert interval.low == pytest.approx(low, rel=1e-12, abs=1e-15)
    assert interval.high == pytest.approx(high, rel=1e-12, abs=1e-15)
    assert interval.stderr == pytest.approx(stderr, rel=1e-9, abs=1e-15)


@pytest.mark.parametrize("seed", [0, 11])
def test_bootstrap_equals_reference_loop(seed):
    recs = synthetic(40)
    g = group_intervals(recs, seed=seed, resamples=300)
    assert_matches(g.SR_bootstrap, reference([r.SR for r in recs], mean, 300, seed), 40, seed)
    assert_matches(g.NE, reference([r.NE for r in recs], mean, 300, seed), 40, seed)
    assert_matches(g.ISR, reference([tuple(r.ISR) for r in recs], micro, 300, seed), 40, seed)
    assert_matches(g.bertscore_f1, reference([r.bertscore_f1 for r in recs], mean, 300, seed), 40, seed)


def test_isr_resamples_episodes_and_drops_undefined_draws():
    # one episode carries all of Σtotal: draws that miss it have no ratio, and are left out
    recs = [rec("farm_1", "farm", ISR=(1, 2))] + [rec(f"farm_{i}", "farm", ISR=(-1, 0)) for i in range(2, 6)]
    g = group_intervals(recs, resamples=400)
    ref = reference([tuple(r.ISR) for r in recs], micro, 400, 0)
    assert_matches(g.ISR, ref, 5, 0)
    assert g.ISR.resamples < 400


# ----------------------------------------------------------------------------- points
def test_points_are_the_aggregates_floats_in_every_group():
    agg = aggregate(RECORDS)["results"]
    by_group = intervals_by_group(RECORDS, resamples=50)
    assert list(by_group) == list(agg)
    for name, g in by_group.items():
        a = agg[name]
        for metric in ("SR", "NE", "ISR", "bertscore_f1", "bertscore_f1_clean", "bertscore_f1_mistaken"):
            got = getattr(g, metric)
            assert (got.point if got is not None else None) == a[metric], (name, metric)
            if got is not None and metric in ("SR", "NE", "ISR"):
                assert got.n == a["n"], (name, metric)
        assert g.SR_bootstrap is None or (g.SR_bootstrap.point == a["SR"] and g.SR_bootstrap.n == a["n"])


def test_groups_match_the_aggregates_counts():
    agg = aggregate(RECORDS, complexity="stl")["results"]
    members = groups(RECORDS, complexity="stl")
    assert list(members) == list(agg)
    for name, recs in members.items():
        assert sum(r.ok for r in recs) == agg[name]["n"] and sum(not r.ok for r in recs) == agg[name]["aborted"]
    with pytest.raises(ValueError, match="unknown complexity"):
        groups(RECORDS, complexity="nope")


def test_empty_group_has_no_intervals():
    g = group_intervals([rec("farm_1", "farm", SR=None, NE=None, ISR=None, status="aborted")])
    assert g.to_json() == {"SR": None, "SR_bootstrap": None, "NE": None, "ISR": None, "bertscore_f1": None,
                           "bertscore_f1_clean": None, "bertscore_f1_mistaken": None, "SR_interval": SR_INTERVAL}


def test_to_json_and_reproducibility():
    recs = synthetic(30)
    g = group_intervals(recs, seed=3, resamples=100)
    assert g == group_intervals(recs, seed=3, resamples=100)
    assert g.NE != group_intervals(recs, seed=4, resamples=100).NE
    out = g.to_json()
    assert out["SR_interval"] == "wilson" and out["SR"]["method"] == "wilson"
    assert set(out["NE"]) == {"point", "low", "high", "stderr", "method", "n", "resamples", "seed"}
    assert (out["NE"]["seed"], out["NE"]["resamples"]) == (3, 100)
    assert (out["SR"]["seed"], out["SR"]["resamples"]) == (None, None)  # Wilson: a closed form
    with pytest.raises(ValueError, match="at least 2"):
        group_intervals(recs, resamples=1)


# ----------------------------------------------------------------------------- Wilson
def closed_form(k, n, z=1.959963984540054):
    p = k / n
    centre = (2 * n * p + z * z) / (2 * (n + z * z))
    half = z * math.sqrt(z * z + 4 * n * p * (1 - p)) / (2 * (n + z * z))
    return centre - half, centre + half


@pytest.mark.parametrize("k,n", [(63, 100), (0, 10), (10, 10), (1, 1), (250, 997)])
def test_wilson_equals_the_closed_form(k, n):
    w = wilson(k, n)
    low, high = closed_form(k, n)
    assert (w.low, w.high) == (pytest.approx(low, abs=1e-12), pytest.approx(high, abs=1e-12))
    assert w.point == k / n and w.method == WILSON and w.n == n
    assert w.stderr == pytest.approx(math.sqrt(k / n * (1 - k / n) / n))


def test_wilson_known_values():
    w = wilson(63, 100)
    assert (round(w.low, 4), round(w.high, 4)) == (0.5322, 0.7182)
    assert wilson(0, 10).low == pytest.approx(0.0, abs=1e-12) and round(wilson(0, 10).high, 4) == 0.2775


def test_reported_sr_interval_is_wilson_over_ok_episodes():
    g = group_intervals(RECORDS, resamples=50)
    assert g.SR_interval == WILSON and g.SR.method == WILSON
    assert (g.SR.low, g.SR.high) == pytest.approx(closed_form(3, 6))   # 6 ok episodes, 3 solved


# ----------------------------------------------------------------------------- behaviour
def test_intervals_shrink_as_episodes_are_added():
    small, large = group_intervals(synthetic(20), resamples=200), group_intervals(synthetic(2000), resamples=200)
    for metric in ("SR", "SR_bootstrap", "NE", "ISR", "bertscore_f1"):
        s, big = getattr(small, metric), getattr(large, metric)
        assert big.high - big.low < (s.high - s.low) / 3, metric
        assert big.stderr < s.stderr / 3, metric


@pytest.mark.parametrize("field,value", [("NE", math.nan), ("NE", math.inf), ("SR", None), ("SR", 0.5),
                                         ("bertscore_f1", -math.inf), ("ISR", [1, math.nan]), ("ISR", None)])
def test_non_finite_values_are_refused(field, value):
    bad = rec("farm_9", "farm", SR=1, NE=1.0)
    setattr(bad, field, value)
    with pytest.raises(NonFiniteValue, match=f"farm_9: {field}"):
        group_intervals(synthetic(5) + [bad], resamples=10)


def test_aborted_records_are_not_checked():
    aborted = rec("farm_9", "farm", SR=None, NE=math.nan, ISR=None, status="aborted")
    assert group_intervals(synthetic(5) + [aborted], resamples=10).NE.n == 5


def test_percentile_and_bootstrap_edges():
    assert percentile([1.0], 0.975) == 1.0 and percentile([0.0, 1.0], 0.5) == 0.5
    assert bootstrap(3, lambda idx: None, 5, 0) == []


@pytest.mark.parametrize("module", ["bootstrap", "intervals"])
def test_docstring_examples(module):
    failed, attempted = doctest.testmod(importlib.import_module(f"taravln_local.protocol.{module}"))
    assert failed == 0 and attempted > 0
