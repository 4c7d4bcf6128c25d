"""The faithful protocol (docs/evaluator.md §4, §6), case by case, with hand-derived values.

Each expected number is derived in the comment next to it from the spec pseudo-code; the float
results are the exact IEEE values the authors' expressions produce (e.g. 5.4 - 4.0 = 1.4000000000000004).
The last section checks ``outcome_decided`` against ``score_episode`` on seeded random episodes.
"""

from __future__ import annotations

import doctest
import importlib
import json
import random

import pytest

from taravln_local.actions import ACTIONS
from taravln_local.data.episode import Segment, first_stop_start as sst_of
from taravln_local.errors import EpisodeAborted
from taravln_local.protocol.judge import (
    SPEED,
    VARIANT_START,
    Judged,
    JudgedIndex,
    forward_overlap,
    grid_times,
    judge_one,
    judge_predictions,
    stop_at,
    window_deviates,
)
from taravln_local.protocol.episode_score import EpisodeScore
from taravln_local.protocol.scoring import outcome_decided, score_episode
from taravln_local.timecode import to_seconds

F, L, R, S, W = "[FORWARD]", "[LEFT ROTATE]", "[RIGHT ROTATE]", "[STOP]", "[WAIT]"


def tc(tenths: int) -> str:
    return f"{tenths // 10}'{tenths % 10}"


def run(*spans: tuple[float, float, str | None]) -> list[tuple[str, str | None]]:
    """Predictions on the 0.2 s grid: ``(from_s, to_s, action)`` spans, both ends inclusive."""
    out = []
    for a, b, action in spans:
        out += [(tc(k), action) for k in range(round(a * 10), round(b * 10) + 1, 2)]
    return out


def fwd_stop(sst: float) -> list[Segment]:
    return [Segment(0.0, sst, F), Segment(sst, 999, S)]


def faithful(labels, preds, log=(), total=2, length=-1.0, variant="tara") -> EpisodeScore:
    return score_episode(labels, preds, list(log), total, length, protocol="faithful", variant=variant)


def log_entry(tenths: int, done: int, total: int = 4) -> dict:
    states = ["done"] * done + ["pending"] * (total - done)
    return {"time": tc(tenths), "subtask_list": [{"step": i + 1, "state": s} for i, s in enumerate(states)]}


# --- judging (§4.1, Q8) ------------------------------------------------------------------------------
JUDGE_LABELS = [
    Segment(0.0, 1.1, W), Segment(1.1, 2.2, F), Segment(2.2, 2.6, W), Segment(2.6, 3.3, L),
    # gap [3.3, 3.5): no label
    Segment(3.5, 5.0, R), Segment(5.0, 999, S),
]


@pytest.mark.parametrize("time, action, expected", [
    ("0'0", None, "True"),          # leading WAIT: prev neighbour is None, and None == None (Q8)
    ("0'0", F, "True"),             # WAIT: next neighbour
    ("0'0", S, "False"),
    ("1'0", L, "False"),
    ("1'2", F, "True"),
    ("1'2", "FORWARD", "False"),    # exact, case-sensitive match
    ("1'2", "[Forward]", "False"),
    ("1'2", "[FORWARD].", "False"),
    ("1'2", None, "False"),
    ("2'0", F, "True"),
    ("2'2", F, "True"),             # 2.2 is the start of the inner WAIT (half-open): prev = FORWARD
    ("2'2", L, "True"),             # next = LEFT ROTATE
    ("2'2", R, "False"),
    ("2'2", None, "False"),         # inner WAIT: neither neighbour is None
    ("3'2", L, "True"),
    ("3'4", L, "False"),            # gap -> "False" whatever the action
    ("3'4", R, "False"),
    ("5'0", S, "True"),             # STOP inside the STOP segment
    ("1000'0", S, "False"),         # past 999
])
def test_judge_table(time, action, expected):
    assert judge_one(JUDGE_LABELS, to_seconds(time), action) == expected


def test_judge_trailing_wait_none_and_order_kept():
    labels = [Segment(0.0, 1.0, F), Segment(1.0, 999, W)]
    # trailing WAIT: next neighbour is None, so None is judged "True" there too
    assert judge_one(labels, 2.0, None) == "True"
    s = faithful(fwd_stop(5.0), [("4'0", S), ("0'0", L), ("3'0", F)])
    assert s.judges == ["False", "False", "True"]  # input order, not time order


def test_bad_time_string_aborts():
    with pytest.raises(EpisodeAborted) as exc:
        faithful(fwd_stop(5.0), [("3.2", F)])
    assert exc.value.upstream_exception == "ValueError"


# --- the main loop (§4.2) ----------------------------------------------------------------------------
def test_stop_before_4_ignored_q1():
    # E10: FORWARD [0,10), STOP from 10. A STOP at 2.0 is never tested (loop starts at 4.0);
    # at 4.0 the window holds 21 predictions, 20 True -> no deviation; STOP at 10.0 -> valid stop.
    preds = run((0, 1.8, F), (2.0, 2.0, S), (2.2, 9.8, F), (10.0, 10.0, S))
    s = faithful(fwd_stop(10.0), preds)
    # t1 = overlap([0,10],[10,10]) = 0 -> NE 0.0, SR 1, ISR overridden to (2, 2)
    assert (s.type, s.stop_t, s.decided_at, s.SR, s.NE, s.ISR) == ("valid_stop", 10.0, 10.0, 1, 0.0, (2, 2))


def test_sst_below_4_always_no_stop_q2():
    # perfect agent, sst 3.8: `while 4.0 <= 3.8` never runs
    preds = run((0, 3.6, F), (3.8, 4.2, S))
    s = faithful(fwd_stop(3.8), preds, total=3)
    assert (s.type, s.stop_t, s.SR, s.NE, s.RNE, s.ISR) == ("no_stop", 3.8, 0, 0, 0.0, (2, 3))
    assert type(s.NE) is int and s.decided_at is None and s.ne_branch == "none"
    assert s.label_stop_time == 3.8


def test_sst_equal_4_runs_once():
    assert grid_times(4.0, 4.0) == [4.0]
    s = faithful(fwd_stop(4.0), run((0, 3.8, F), (4.0, 4.0, S)))
    assert (s.type, s.stop_t, s.SR, s.NE) == ("valid_stop", 4.0, 1, 0.0)
    # a STOP one step later is beyond the only grid point -> no_stop
    s = faithful(fwd_stop(4.0), run((0, 4.0, F), (4.2, 4.2, S)))
    assert (s.type, s.stop_t) == ("no_stop", 4.0)


def test_odd_tenth_sst_last_grid_point_q17():
    assert grid_times(4.0, 9.3)[-1] == 9.2
    # STOP at 9.2 (judged False: still inside FORWARD) is the last tested grid point
    s = faithful(fwd_stop(9.3), run((0, 9.0, F), (9.2, 9.2, S)))
    # t1 = 9.3 - 9.2 = 0.10000000000000142; NE = t1 * 1.3 = 0.13000000000000184 -> 0.13
    assert (s.type, s.stop_t, s.SR, s.NE, s.judges[-1]) == ("valid_stop", 9.2, 1, 0.13, "False")
    # a STOP after sst is never seen (Q4): no_stop
    s = faithful(fwd_stop(9.3), run((0, 9.2, F), (9.4, 9.8, S)))
    assert (s.type, s.stop_t, s.NE) == ("no_stop", 9.3, 0)


@pytest.mark.parametrize("n_wrong, expected_type", [
    (11, "deviation"),  # window [0, 4.0]: 21 items, 10 True -> 10/21 < 0.5
    (10, "no_stop"),    # 11/21 >= 0.5; later windows lose wrong items and stay >= 0.5
])
def test_window_10_of_21(n_wrong, expected_type):
    preds = run((0, (n_wrong - 1) * 0.2, L), (n_wrong * 0.2, 4.0, F))
    assert len(preds) == 21
    s = faithful(fwd_stop(20.0), preds)
    assert s.type == expected_type
    if expected_type == "deviation":
        # stop_t = round(4.0 - 2.0, 1) = 2.0; t1 = 18.0; NE = 18.0 * 1.3 = 23.400000000000002 -> 23.4
        assert (s.decided_at, s.stop_t, s.NE, s.SR) == (4.0, 2.0, 23.4, 0)


def test_window_exactly_half_does_not_trigger():
    # predictions end at 3.8: at 4.0 the window holds 20 items, 10 True -> 0.5, not < 0.5
    preds = run((0, 1.8, L), (2.0, 3.8, F))
    assert faithful(fwd_stop(20.0), preds).type == "no_stop"
    # one more wrong item: 9/20 -> deviation at 4.0
    preds = run((0, 2.0, L), (2.2, 3.8, F))
    s = faithful(fwd_stop(20.0), preds)
    assert (s.type, s.decided_at, s.stop_t) == ("deviation", 4.0, 2.0)


def test_shrinking_window_triggers_after_predictions_end():
    # 0.0-3.8 right (20), 4.0-5.8 wrong (10), nothing after 5.8.
    # t=5.8: [1.8,5.8] -> 11 True / 21; t=6.0: [2.0,6.0] -> 10/20 = 0.5 (inclusive lower bound!);
    # t=6.2: [2.2,6.2] -> 9/19 < 0.5 -> deviation, stop_t = round(6.2 - 2.0, 1) = 4.2.
    preds = run((0, 3.8, F), (4.0, 5.8, L))
    s = faithful(fwd_stop(20.0), preds)
    # t1 = 20 - 4.2 = 15.8; NE = 15.8 * 1.3 -> 20.54
    assert (s.type, s.decided_at, s.stop_t, s.NE, s.SR) == ("deviation", 6.2, 4.2, 20.54, 0)


def test_stop_tested_before_deviation_q6():
    # at 4.0 the window is 9/21 (would deviate) but the STOP at 4.0 wins
    preds = run((0, 2.0, L), (2.2, 3.8, F), (4.0, 4.0, S))
    s = faithful(fwd_stop(20.0), preds)
    # t1 = 20 - 4.0 = 16.0; NE = 16.0 * 1.3 = 20.8
    assert (s.type, s.stop_t, s.NE, s.SR) == ("valid_stop", 4.0, 20.8, 0)


def test_first_stop_label_defines_sst_q12():
    labels = [Segment(0.0, 5.0, F), Segment(5.0, 6.0, S), Segment(6.0, 8.0, F), Segment(8.0, 999, S)]
    s = faithful(labels, run((0, 7.8, F), (8.0, 8.0, S)))
    assert (s.type, s.stop_t, s.label_stop_time) == ("no_stop", 5.0, 5.0)
    # t2 is FORWARD time in [0, 5.0] only: t1 = 5.0 - 4.6 = 0.40000000000000036, RNE = t1 / 5.0,
    # NE = RNE * 10.0 = 0.8000000000000007 -> 0.8 (with [6,8] in t2 it would be 0.571...)
    s = faithful(labels, run((0, 4.4, F), (4.6, 4.6, S)), length=10.0)
    assert (s.type, s.stop_t, s.NE, s.RNE) == ("valid_stop", 4.6, 0.8, (5.0 - 4.6) / 5.0)


def test_no_stop_label_aborts_q23():
    labels = [Segment(0.0, 10.0, F)]
    with pytest.raises(EpisodeAborted) as exc:
        faithful(labels, run((0, 9.8, F)))
    assert exc.value.upstream_exception == "TypeError"
    with pytest.raises(EpisodeAborted):
        outcome_decided(labels, run((0, 1.0, F)), [], 2, -1.0, "faithful", "tara", 1.0)


# --- NE and SR (§4.3, Q9-Q11, Q13) ----------------------------------------------------------------
def test_float_noise_of_the_speed_branch_q10():
    labels = fwd_stop(5.4)
    t1 = forward_overlap(labels, 4.0, 5.4)
    assert t1 == 1.4000000000000004 and t1 * SPEED == 1.8200000000000005
    assert 1.4 * SPEED == 1.8199999999999998  # the literal product is on the other side
    s = faithful(labels, run((0, 3.8, F), (4.0, 4.0, S)))
    assert (s.NE, s.SR, s.ne_branch) == (1.82, 1, "speed")


@pytest.mark.parametrize("length, SR, NE, branch", [
    # FORWARD [0,5), stop at 4.2: t1 = 5.0 - 4.2 = 0.7999999999999998, t2 = 5.0, RNE = 0.15999999999999998
    (12.5, 1, 2.0, "length"),   # RNE * 12.5 = 1.9999999999999998 < 2 (exactly 2 in real numbers) -> SR 1, rounds to 2.0
    (12.6, 0, 2.016, "length"),  # 2.0159999999999996 -> SR 0
    (12.4966, 1, 1.999, "length"),  # 1.99945... -> SR 1, rounds to 1.999
    (-1.0, 1, 1.04, "speed"),    # t1 * 1.3 = 1.0399999999999998
    (0, 1, 1.04, "speed"),       # length 0 is not > 0
    (0.0, 1, 1.04, "speed"),
])
def test_sr_on_unrounded_ne(length, SR, NE, branch):
    s = faithful(fwd_stop(5.0), run((0, 4.0, F), (4.2, 4.2, S)), length=length)
    assert (s.type, s.stop_t, s.SR, s.NE, s.ne_branch) == ("valid_stop", 4.2, SR, NE, branch)


@pytest.mark.parametrize("length, SR, NE, branch", [
    # FORWARD [0,10), stop at 8.0: t1 = 2.0, t2 = 10.0, RNE = 0.2
    (10.0, 0, 2.0, "length"),   # exactly 2.0 is not < 2.0
    (9.0, 1, 1.8, "length"),
    (12.0, 0, 2.4, "length"),   # 0.2 * 12.0 = 2.4000000000000004
    (-1.0, 0, 2.6, "speed"),    # 2.0 * 1.3
])
def test_length_branch_vs_speed_branch_q11(length, SR, NE, branch):
    s = faithful(fwd_stop(10.0), run((0, 7.8, F), (8.0, 8.0, S)), length=length, log=[log_entry(80, 1, 2)])
    assert (s.SR, s.NE, s.ne_branch, s.RNE) == (SR, NE, branch, 0.2)
    assert s.ISR == ((2, 2) if SR else (1, 2))


def test_ne_counts_forward_time_only_q9():
    # rotations after the deviation point add nothing: all-wrong agent, t1 = 0 -> NE 0.0, SR 1
    labels = [Segment(0.0, 2.0, F), Segment(2.0, 10.0, L), Segment(10.0, 999, S)]
    s = faithful(labels, run((0, 4.0, R)))
    assert (s.type, s.stop_t, s.NE, s.SR) == ("deviation", 2.0, 0.0, 1)


def test_missing_length_crashes_only_when_ne_is_computed_q13():
    with pytest.raises(EpisodeAborted) as exc:  # valid stop
        faithful(fwd_stop(10.0), run((0, 7.8, F), (8.0, 8.0, S)), length=None)
    assert exc.value.upstream_exception == "TypeError"
    with pytest.raises(EpisodeAborted):  # deviation
        faithful(fwd_stop(10.0), run((0, 4.0, L)), length=None)
    s = faithful(fwd_stop(10.0), run((0, 9.8, F)), length=None)  # no_stop: fine
    assert (s.type, s.path_length, s.NE) == ("no_stop", None, 0)
    assert json.loads(json.dumps(s.to_dict()))["path_length"] is None


# --- ISR (Q14, Q15) ----------------------------------------------------------------------------------
DEVIATION_AT_2 = run((0, 2.0, L), (2.2, 4.0, F))  # deviation at t = 4.0, stop_t = 2.0, SR 0


@pytest.mark.parametrize("log, done", [
    # unsorted: the entry with the largest time <= 2.0 is 2'0 (inclusive), whatever the file order
    ([log_entry(30, 3), log_entry(10, 1), log_entry(20, 2), log_entry(22, 3), log_entry(0, 0)], 2),
    ([log_entry(22, 3), log_entry(18, 1)], 1),
    ([log_entry(22, 3)], 0),                     # no entry qualifies -> (0, total)
    ([], 0),
    ([log_entry(20, 1), log_entry(20, 3)], 1),   # equal times: the first in file order
])
def test_isr_log_lookup(log, done):
    s = faithful(fwd_stop(20.0), DEVIATION_AT_2, log=log, total=4)
    assert (s.type, s.stop_t, s.SR, s.ISR) == ("deviation", 2.0, 0, (done, 4))


@pytest.mark.parametrize("total, isr", [(3, (2, 3)), (1, (0, 1)), (0, (-1, 0))])
def test_no_stop_override_q14(total, isr):
    log = [log_entry(0, 0, total), log_entry(50, total, total)]  # progress is ignored
    s = faithful(fwd_stop(20.0), run((0, 19.8, F)), log=log, total=total)
    assert (s.type, s.ISR) == ("no_stop", isr)


def test_success_override_q14():
    s = faithful(fwd_stop(10.0), run((0, 9.8, F), (10.0, 10.0, S)), log=[log_entry(100, 0, 3)], total=3)
    assert (s.SR, s.ISR) == (1, (3, 3))


# --- the AgriVLN variant (t0 = 2.0) ----------------------------------------------------------------
def test_agrivln_variant_starts_at_2():
    preds = run((0, 1.8, F), (2.0, 2.0, S), (2.2, 9.8, F), (10.0, 10.0, S))
    s = faithful(fwd_stop(10.0), preds, variant="agrivln")
    # STOP at 2.0 is tested now: t1 = 8.0, NE = 8.0 * 1.3 = 10.4, SR 0
    assert (s.type, s.stop_t, s.NE, s.SR, s.variant) == ("valid_stop", 2.0, 10.4, 0, "agrivln")
    # sst 3.8 is reachable in this variant
    s = faithful(fwd_stop(3.8), run((0, 3.6, F), (3.8, 3.8, S)), variant="agrivln")
    assert (s.type, s.SR) == ("valid_stop", 1)


@pytest.mark.parametrize("variant, decided_at, stop_t, NE", [
    ("agrivln", 2.0, 0.0, 26.0),  # window [0,2.0]: 0/11; stop_t = round(2.0 - 2.0, 1) = 0.0 (Q5); NE = 20 * 1.3
    ("tara", 4.0, 2.0, 23.4),     # window [0,4.0]: 0/11 (predictions end at 2.0)
])
def test_deviation_stop_t_can_be_zero_q5(variant, decided_at, stop_t, NE):
    s = faithful(fwd_stop(20.0), run((0, 2.0, L)), variant=variant)
    assert (s.type, s.decided_at, s.stop_t, s.NE, s.SR) == ("deviation", decided_at, stop_t, NE, 0)


def test_unknown_protocol_or_variant():
    with pytest.raises(ValueError):
        score_episode(fwd_stop(5.0), [], [], 1, -1.0, protocol="paper")
    with pytest.raises(ValueError):
        score_episode(fwd_stop(5.0), [], [], 1, -1.0, variant="june")


def test_to_dict_is_json_ready():
    d = faithful(fwd_stop(10.0), run((0, 9.8, F), (10.0, 10.0, S))).to_dict()
    assert json.loads(json.dumps(d)) == d
    assert d["ISR"] == [2, 2] and d["protocol"] == "faithful" and d["type"] == "valid_stop"


# --- outcome_decided --------------------------------------------------------------------------------
@pytest.mark.parametrize("protocol, upto, expected", [
    ("faithful", 5.8, False), ("faithful", 6.0, True),   # STOP at 6.0 decides at 6.0
    ("corrected", 1.8, False), ("corrected", 2.0, True),  # corrected sees the STOP at 2.0
])
def test_outcome_decided_at_the_stop(protocol, upto, expected):
    preds = run((0, 1.8, F), (2.0, 2.0, S), (2.2, 5.8, F), (6.0, 6.0, S))
    assert outcome_decided(fwd_stop(10.0), preds, [], 2, -1.0, protocol, "tara", upto) is expected


def test_outcome_decided_no_stop():
    preds = run((0, 9.8, F))
    args = (fwd_stop(9.3), preds, [], 2, -1.0, "faithful", "tara")
    assert not outcome_decided(*args, 9.0) and outcome_decided(*args, 9.2)  # last grid point is 9.2
    # sst < 4: nothing is ever tested, decided from the first step
    assert outcome_decided(fwd_stop(3.0), run((0, 0.0, F)), [], 2, -1.0, "faithful", "tara", 0.0)


def _random_episode(rng: random.Random):
    """Labels with odd-tenth boundaries (sometimes a gap or a 2nd STOP), a noisy agent, a log."""
    labels, t10 = [], 0
    sst10 = rng.randrange(0, 130)
    while t10 < sst10:
        end = min(sst10, t10 + rng.randrange(1, 40))
        labels.append(Segment(t10 / 10, end / 10, rng.choice([F, F, L, R, W])))
        t10 = end + (1 if rng.random() < 0.1 else 0)
    labels.append(Segment(sst10 / 10, 999, S))
    if rng.random() < 0.1:
        labels.append(Segment(1000.0, 1001.0, S))
    horizon10 = rng.choice([(sst10 // 10) * 10 + 8, max(0, sst10 - rng.randrange(0, 40))])
    p_right, p_stop = rng.random(), rng.choice([0.0, 0.02, 0.1])
    preds = []
    for k in range(0, horizon10 + 1, 2):
        truth = next((s.action for s in labels if s.start <= k / 10 < s.end), F)
        if rng.random() < p_stop or (k >= sst10 and rng.random() < 0.5):
            action = S
        elif rng.random() < p_right:
            action = F if truth == W else truth
        else:
            action = rng.choice(list(ACTIONS) + [None, "FORWARD"])
        preds.append((tc(k), action))
    total = rng.randrange(0, 5)
    done, log = 0, []
    for k in range(0, horizon10 + 3, 2):
        done = min(total, done + (rng.random() < 0.1))
        log.append(log_entry(k, done, total))
    rng.shuffle(log)
    length = rng.choice([-1.0, 0, 12.3, 31.0, None])
    return labels, preds, log, total, length, horizon10


@pytest.mark.parametrize("protocol", ["faithful", "corrected"])
@pytest.mark.parametrize("variant", ["tara", "agrivln"])
def test_outcome_decided_matches_score(protocol, variant):
    rng = random.Random(f"{protocol}-{variant}")
    seen_types, compared = set(), 0
    for _ in range(400):
        labels, preds, log, total, length, horizon10 = _random_episode(rng)

        def score(p, lg):
            try:
                return score_episode(labels, p, lg, total, length, protocol, variant)
            except EpisodeAborted as exc:
                return exc.upstream_exception

        full = score(preds, log)
        first = next((k for k in range(0, horizon10 + 1, 2)
                      if outcome_decided(labels, preds, log, total, length, protocol, variant, k / 10)), None)
        if first is None:  # only possible when the predictions stop before the last grid point
            grid = grid_times(0.0 if protocol == "corrected" else VARIANT_START[variant], sst_of(labels))
            assert grid and horizon10 / 10 < grid[-1]
            continue
        compared += 1
        upto = first / 10
        cut = score([p for p in preds if to_seconds(p[0]) <= upto],
                    [e for e in log if to_seconds(e["time"]) <= upto + 0.2 + 1e-9])
        if isinstance(full, str):
            assert cut == full
            continue
        seen_types.add(full.type)
        keys = ("type", "stop_t", "SR", "NE", "ISR", "decided_at", "ne_branch")
        assert {k: getattr(cut, k) for k in keys} == {k: getattr(full, k) for k in keys}
        assert full.decided_at is None or full.decided_at == upto
    assert seen_types == {"valid_stop", "deviation", "no_stop"} and compared >= 250


def test_index_matches_spec_scan():
    rng = random.Random(7)
    for _ in range(200):
        results = [Judged(to_seconds(tc(rng.randrange(0, 60, 2))), rng.choice([F, S, None]),
                          rng.choice(["True", "False"])) for _ in range(rng.randrange(0, 25))]
        index = JudgedIndex(results)
        for t in grid_times(0.0, 8.0):
            assert index.stop_at(t) == stop_at(results, t)
            assert index.deviates(t) == window_deviates(results, t)


def test_judge_predictions_keeps_raw_action():
    (j,) = judge_predictions(fwd_stop(5.0), [("1'0", None)])
    assert j == Judged(1.0, None, "False")


@pytest.mark.parametrize("module", ["judge", "scoring", "faithful", "corrected", "aggregate", "revisions"])
def test_docstring_examples(module):
    mod = importlib.import_module(f"taravln_local.protocol.{module}")
    failed, attempted = doctest.testmod(mod)
    assert failed == 0 and attempted > 0
