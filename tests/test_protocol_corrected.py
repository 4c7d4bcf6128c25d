"""The corrected protocol: each fixed quirk next to what the faithful protocol does on the same input.

Expected values are derived in the comments; helpers mirror tests/test_protocol_faithful.py.
"""

from __future__ import annotations

import pytest

from taravln_local.data.episode import Segment
from taravln_local.errors import EpisodeAborted
from taravln_local.protocol.episode_score import EpisodeScore
from taravln_local.protocol.scoring import score_episode

F, L, R, S, W = "[FORWARD]", "[LEFT ROTATE]", "[RIGHT ROTATE]", "[STOP]", "[WAIT]"


def tc(tenths: int) -> str:
    return f"{tenths // 10}'{tenths % 10}"


def run(*spans):
    out = []
    for a, b, action in spans:
        out += [(tc(k), action) for k in range(round(a * 10), round(b * 10) + 1, 2)]
    return out


def fwd_stop(sst: float) -> list[Segment]:
    return [Segment(0.0, sst, F), Segment(sst, 999, S)]


def log_entry(tenths: int, done: int, total: int = 4) -> dict:
    states = ["done"] * done + ["pending"] * (total - done)
    return {"time": tc(tenths), "subtask_list": [{"step": i + 1, "state": s} for i, s in enumerate(states)]}


def both(labels, preds, log=(), total=2, length=-1.0, variant="tara") -> tuple[EpisodeScore, EpisodeScore]:
    """(faithful, corrected) on the same input."""
    return tuple(score_episode(labels, preds, list(log), total, length, protocol=p, variant=variant)
                 for p in ("faithful", "corrected"))


def test_early_stop_counts_q1():
    preds = run((0, 1.8, F), (2.0, 2.0, S), (2.2, 9.8, F), (10.0, 10.0, S))
    fa, co = both(fwd_stop(10.0), preds)
    assert (fa.type, fa.stop_t, fa.SR) == ("valid_stop", 10.0, 1)
    # corrected stops at 2.0: t1 = 8.0, NE = 8.0 * 1.3 = 10.4, SR 0
    assert (co.type, co.stop_t, co.decided_at, co.NE, co.SR, co.protocol) == (
        "valid_stop", 2.0, 2.0, 10.4, 0, "corrected")


@pytest.mark.parametrize("sst", [0.0, 0.2, 1.1, 3.8])
def test_short_episode_can_succeed_q2(sst):
    # perfect agent: FORWARD until the STOP segment, then STOP
    k = round(sst * 10)
    first_stop = k + (k % 2)  # first grid point >= sst
    preds = run((0, (first_stop - 2) / 10, F)) if first_stop else []
    preds += run((first_stop / 10, first_stop / 10 + 0.4, S))
    fa, co = both(fwd_stop(sst), preds)
    assert (fa.type, fa.SR, fa.NE) == ("no_stop", 0, 0)
    if first_stop == k:  # sst on the grid: the STOP lands inside the evaluated range
        assert (co.type, co.stop_t, co.SR, co.NE) == ("valid_stop", sst, 1, 0.0)
    else:  # sst 1.1: the STOP at 1.2 is after sst, the last tested point is 1.0 (Q4 kept)
        assert (co.type, co.stop_t, co.SR) == ("no_stop", sst, 0)


@pytest.mark.parametrize("variant, decided_at, stop_t, NE", [
    ("tara", 4.0, 2.0, 23.4),    # NE = (20 - 2.0) * 1.3 = 23.400000000000002 -> 23.4
    ("agrivln", 2.0, 0.0, 26.0),  # NE = 20.0 * 1.3
])
def test_deviation_only_from_variant_start(variant, decided_at, stop_t, NE):
    # every action wrong from 0.0: the STOP test runs from 0.0 but the window test only from t0
    s = score_episode(fwd_stop(20.0), run((0, 6.0, L)), [], 2, -1.0, "corrected", variant)
    assert (s.type, s.decided_at, s.stop_t, s.NE) == ("deviation", decided_at, stop_t, NE)


def test_same_window_rule_as_faithful():
    # exactly 0.5 at 4.0 and 6.0 does not trigger, 9/19 at 6.2 does (see the faithful tests)
    fa, co = both(fwd_stop(20.0), run((0, 3.8, F), (4.0, 5.8, L)))
    assert (co.type, co.decided_at, co.stop_t, co.NE) == (fa.type, fa.decided_at, fa.stop_t, fa.NE) == (
        "deviation", 6.2, 4.2, 20.54)


@pytest.mark.parametrize("length, NE, branch", [
    # FORWARD [0,20) then STOP at 20; the agent never stops: the whole path is the error (RNE 1)
    (12.5, 12.5, "length"),
    (-1.0, 26.0, "speed"),   # t2 * 1.3 = 20.0 * 1.3
    (0, 26.0, "speed"),
    (None, 26.0, "speed"),   # missing length -> -1.0 (Q13)
])
def test_no_stop_scores_the_full_path_q3(length, NE, branch):
    fa, co = both(fwd_stop(20.0), run((0, 19.8, F)), length=length)
    assert (fa.NE, fa.ne_branch) == (0, "none")
    assert (co.type, co.stop_t, co.SR, co.NE, co.RNE, co.ne_branch, co.decided_at) == (
        "no_stop", 20.0, 0, NE, 1.0, branch, None)
    assert co.path_length is length  # raw value kept


def test_missing_length_is_speed_branch_on_a_stop_q13():
    preds = run((0, 7.8, F), (8.0, 8.0, S))
    with pytest.raises(EpisodeAborted):
        score_episode(fwd_stop(10.0), preds, [], 2, None, "faithful")
    s = score_episode(fwd_stop(10.0), preds, [], 2, None, "corrected")
    # t1 = 2.0, NE = 2.0 * 1.3 = 2.6
    assert (s.NE, s.SR, s.ne_branch, s.path_length) == (2.6, 0, "speed", None)


def test_non_numeric_length_fails_loudly():
    with pytest.raises(EpisodeAborted):
        score_episode(fwd_stop(10.0), run((0, 9.8, F)), [], 2, "12 m", "corrected")


def test_no_stop_label_fails_loudly():
    with pytest.raises(EpisodeAborted) as exc:
        score_episode([Segment(0.0, 10.0, F)], run((0, 9.8, F)), [], 2, -1.0, "corrected")
    assert "no [STOP]" in exc.value.reason


def test_valid_stop_counts_the_final_state_change_q15():
    # SR 0 stop at 8.0 (NE 2.6); the STOP step marks the last subtask done: entry 8'2 has 3 of 3
    log = [log_entry(78, 1, 3), log_entry(80, 2, 3), log_entry(82, 3, 3), log_entry(84, 0, 3)]
    fa, co = both(fwd_stop(10.0), run((0, 7.8, F), (8.0, 8.0, S)), log=log, total=3)
    assert (fa.SR, fa.ISR) == (0, (2, 3))  # entry <= 8.0
    assert (co.SR, co.ISR) == (0, (3, 3))  # entry <= round(8.0 + 0.2, 1) = 8.2


def test_deviation_reads_log_at_stop_t():
    # deviation at 4.0, stop_t 2.0 -> entry 2'0 in both protocols
    log = [log_entry(20, 1, 3), log_entry(22, 2, 3)]
    fa, co = both(fwd_stop(20.0), run((0, 2.0, L), (2.2, 4.0, F)), log=log, total=3)
    assert fa.ISR == co.ISR == (1, 3)


def test_no_overrides_q14():
    # success with 1 of 2 done in the log: faithful says 2/2, corrected reports the log
    preds = run((0, 9.8, F), (10.0, 10.0, S))
    fa, co = both(fwd_stop(10.0), preds, log=[log_entry(100, 1, 2), log_entry(102, 1, 2)])
    assert (fa.SR, fa.ISR) == (1, (2, 2))
    assert (co.SR, co.ISR) == (1, (1, 2))


@pytest.mark.parametrize("total, log, isr", [
    # sst 9.3: last grid point 9.2, whose step writes entry 9'4; 9'6 is later (past the horizon of evaluation)
    (3, [log_entry(92, 1, 3), log_entry(94, 2, 3), log_entry(96, 3, 3)], (2, 3)),
    (0, [], (0, 0)),  # faithful would write done = -1
    (2, [], (0, 2)),
])
def test_no_stop_reads_the_last_evaluated_step(total, log, isr):
    fa, co = both(fwd_stop(9.3), run((0, 9.8, F)), log=log, total=total)
    assert fa.ISR == (total - 1, total)
    assert (co.type, co.ISR) == ("no_stop", isr)


def test_judges_are_the_faithful_ones():
    labels = [Segment(0.0, 1.0, W), Segment(1.0, 5.0, F), Segment(5.0, 999, S)]
    preds = [("0'0", None), ("0'2", "forward"), ("1'0", F), ("5'0", S), ("6'0", L)]
    fa, co = both(labels, preds)
    assert co.judges == fa.judges == ["True", "False", "True", "True", "False"]


def test_stop_still_beats_deviation_q6():
    preds = run((0, 2.0, L), (2.2, 3.8, F), (4.0, 4.0, S))
    _, co = both(fwd_stop(20.0), preds)
    assert (co.type, co.stop_t) == ("valid_stop", 4.0)
