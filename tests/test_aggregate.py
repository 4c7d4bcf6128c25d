"""Aggregation: exact means over ok episodes, aborted counted, micro ISR, scenes, low/high split.

The values are chosen so every sum is exact in binary floating point (halves and quarters).
"""

from __future__ import annotations

import pytest

from taravln_local.protocol.aggregate import aggregate, complexity_count
from taravln_local.record import EpisodeRecord


def rec(eid, scene, SR=0, NE=0.0, ISR=(0, 2), status="ok", bert=None, count=None, source="label", **extra):
    return EpisodeRecord(eid, scene, status=status, SR=SR, NE=NE, ISR=list(ISR) if ISR is not None else None,
                         bertscore_f1=bert, subtask_count=count,
                         subtask_count_source=source if count is not None else None, **extra)


RECORDS = [
    rec("village_1", "village", SR=1, NE=0.5, ISR=(3, 3), bert=0.75, count=3),
    rec("farm_1", "farm", SR=1, NE=1.5, ISR=(2, 2), bert=0.5, count=2),
    rec("farm_2", "farm", SR=0, NE=0, ISR=(1, 2), count=2),          # faithful no_stop: int 0 NE (Q3)
    rec("farm_3", "farm", SR=None, NE=None, ISR=None, status="aborted", count=4),
    rec("forest_1", "forest", SR=0, NE=4.0, ISR=(0, 4), bert=0.25, count=5),
    rec("forest_2", "forest", SR=0, NE=2.0, ISR=(-1, 0), count=1),   # total 0 -> done -1 kept as is
]


def test_all_group_exact():
    a = aggregate(RECORDS)["results"]["all"]
    # ok: village_1, farm_1, farm_2, forest_1, forest_2 -> n 5
    # SR = (1+1+0+0+0)/5 = 0.4; NE = (0.5+1.5+0+4+2)/5 = 1.6
    # ISR = (3+2+1+0-1)/(3+2+2+4+0) = 5/11; bertscore = (0.75+0.5+0.25)/3 = 0.5
    assert a == {"SR": 0.4, "NE": 1.6, "ISR": 5 / 11, "ISR_counts": [5, 11], "bertscore_f1": 0.5, "bertscore_f1_clean": None, "bertscore_f1_mistaken": None,
                 "n": 5, "aborted": 1}


def test_scenes_in_authors_order():
    out = aggregate(RECORDS)["results"]
    assert list(out) == ["all", "farm", "forest", "village", "low", "high"]
    # farm ok: farm_1, farm_2 -> SR 0.5, NE 0.75, ISR 3/4; farm_3 aborted
    assert out["farm"] == {"SR": 0.5, "NE": 0.75, "ISR": 0.75, "ISR_counts": [3, 4], "bertscore_f1": 0.5, "bertscore_f1_clean": None, "bertscore_f1_mistaken": None,
                           "n": 2, "aborted": 1}
    # forest: ISR (0 + -1) / (4 + 0) = -0.25, exactly what the micro ratio gives
    assert out["forest"]["ISR"] == -0.25 and out["forest"]["NE"] == 3.0
    assert out["village"]["n"] == 1 and out["village"]["bertscore_f1"] == 0.75


def test_low_high_split():
    out = aggregate(RECORDS)
    low, high = out["results"]["low"], out["results"]["high"]
    # low = count 2: farm_1, farm_2; high = count >= 3: village_1, forest_1, farm_3 (aborted)
    assert (low["n"], low["aborted"], low["SR"], low["NE"], low["ISR_counts"]) == (2, 0, 0.5, 0.75, [3, 4])
    assert (high["n"], high["aborted"], high["SR"], high["NE"], high["ISR_counts"]) == (2, 1, 0.5, 2.25, [3, 7])
    assert out["unsplit"] == 1  # forest_2 (count 1)
    assert out["complexity_source"] == "label"


def test_empty_groups_and_no_bertscore():
    out = aggregate([rec("garden_1", "garden", status="aborted", ISR=None)])
    a = out["results"]["all"]
    assert a == {"SR": None, "NE": None, "ISR": None, "ISR_counts": [0, 0], "bertscore_f1": None, "bertscore_f1_clean": None, "bertscore_f1_mistaken": None,
                 "n": 0, "aborted": 1}
    assert out["complexity_source"] == "none" and out["unsplit"] == 1
    assert aggregate([])["results"]["all"]["n"] == 0


@pytest.mark.parametrize("complexity, source, low_ids, high_ids, unsplit", [
    # a: label 2, STL total 3; b: stl-sourced 3; c: no count, STL total 2
    ("auto", "mixed", {"a"}, {"b"}, 1),
    ("label", "label", {"a"}, set(), 2),
    ("stl", "stl", {"c"}, {"a", "b"}, 0),  # the ISR total is len(STL.json)
])
def test_complexity_source_choice(complexity, source, low_ids, high_ids, unsplit):
    recs = [rec("a", "farm", ISR=(1, 3), count=2, source="label"),
            rec("b", "farm", ISR=(1, 3), count=3, source="stl"),
            rec("c", "farm", ISR=(1, 2), count=None)]
    out = aggregate(recs, complexity=complexity)
    assert out["complexity_source"] == source and out["unsplit"] == unsplit
    by_id = {r.episode_id: r for r in recs}
    assert out["results"]["low"]["n"] == len(low_ids)
    assert out["results"]["high"]["n"] == len(high_ids)
    assert {e for e in by_id if complexity_count(by_id[e], complexity)[0] == 2} == low_ids


def test_unknown_complexity_raises():
    with pytest.raises(ValueError):
        aggregate(RECORDS, complexity="paper")


def test_ne_by_branch_for_corrected_reports():
    recs = [rec("a", "farm", NE=1.0, ne_branch="speed"), rec("b", "farm", NE=3.0, ne_branch="speed"),
            rec("c", "farm", NE=10.5, ne_branch="length"),
            rec("d", "farm", NE=None, status="aborted", ne_branch="length")]
    a = aggregate(recs)["results"]["all"]
    assert a["NE_by_branch"] == {"length": {"NE": 10.5, "n": 1}, "speed": {"NE": 2.0, "n": 2}}
    assert "NE_by_branch" not in aggregate(RECORDS)["results"]["all"]


def test_unknown_scene_sorted_after_known_ones():
    out = aggregate([rec("demo_1", "demo"), rec("farm_1", "farm")])["results"]
    assert list(out) == ["all", "farm", "demo", "low", "high"]
