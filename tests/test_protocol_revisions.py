"""Every row of docs/evaluator.md §5 where the evaluator revisions differ, one case per row, with the
values derived by hand from the spec (``/work/shared/docs/a2a-protocol.md`` §5 and its June-2025 notes).

Variants: ``tara`` (T-araVLN 2025-10-17), ``agrivln`` (AgriVLN HEAD 2026), ``imac`` (IMAC/MDE 2026: AgriVLN
HEAD's evaluation, its own horizon), ``agrivln-2025`` (AgriVLN ``evaluate.py`` of 2025-06-19).
"""

from __future__ import annotations

import pytest

from taravln_local.data.episode import Segment
from taravln_local.errors import EpisodeAborted
from taravln_local.protocol.revisions import VARIANTS, revision
from taravln_local.protocol.scoring import score_episode
from taravln_local.roles.subtask_state import SubtaskTracker

F, L, S = "[FORWARD]", "[LEFT ROTATE]", "[STOP]"
LATER = ("agrivln", "imac")  # the 2026 code: one evaluation, two horizons


def tc(tenths: int) -> str:
    return f"{tenths // 10}'{tenths % 10}"


def preds(action_at, upto: float = 9.8) -> list[tuple[str, str | None]]:
    """One prediction per grid time 0.0 .. ``upto``; ``action_at(tenths)`` -> action (None: no prediction)."""
    out = [(tc(k), action_at(k)) for k in range(0, round(upto * 10) + 1, 2)]
    return [(t, a) for t, a in out if a is not None]


def fwd_stop(sst: float) -> list[Segment]:
    return [Segment(0.0, sst, F), Segment(sst, 999, S)]


def score(labels, predictions, variant, protocol="faithful", log=(), total=2):
    return score_episode(labels, predictions, list(log), total, -1.0, protocol=protocol, variant=variant)


def facts(s):
    return s.type, s.stop_t, s.SR, s.NE, s.ISR, s.decided_at


def test_the_variant_names():
    # scripts rely on "agrivln-2025" exactly
    assert VARIANTS == ("tara", "agrivln", "imac", "agrivln-2025")


# --- row "eval loop start": 4.0 / 2.0 / 0.0 ------------------------------------------------------------
def test_loop_start_sst_1_is_only_reachable_in_june_2025():
    p = preds(lambda k: S if k == 10 else F, upto=1.0)  # FORWARD 0.0-0.8, STOP at 1.0 = sst
    for v in ("tara", *LATER):  # sst 1.0 < 4.0 / 2.0: the loop never runs (Q2)
        assert facts(score(fwd_stop(1.0), p, v)) == ("no_stop", 1.0, 0, 0, (1, 2), None)
    # June: t = 0.0 .. 1.0; the STOP at 1.0 is valid; NE = overlap([1.0, 1.0]) * 1.3 = 0.0; SR 1 -> ISR total
    assert facts(score(fwd_stop(1.0), p, "agrivln-2025")) == ("valid_stop", 1.0, 1, 0.0, (2, 2), 1.0)


def test_a_stop_on_the_first_frame_counts_only_in_june_2025():
    p = preds(lambda k: S if k == 0 else F)
    labels = [Segment(0.0, 5.0, F), Segment(5.0, 999, S)]
    # June: valid stop at 0.0, NE = 5.0 * 1.3 = 6.5 >= 3 -> SR 0
    assert facts(score(labels, p, "agrivln-2025"))[:4] == ("valid_stop", 0.0, 0, 6.5)
    assert score(labels, p, "tara").type == "no_stop"  # Q1: ignored, and every window from 4.0 is right


# --- row "threshold (window)" and "deviation rule" -------------------------------------------------------
def test_window_accuracy_rule_versus_all_wrong_rule():
    p = preds(lambda k: F if k % 10 == 0 else L)  # right once a second, wrong in between; sst 10.0
    # tara: t = 4.0, window [0, 4.0] holds 21 predictions, 5 right: 5/21 < 0.5 -> deviation, stop_t 2.0,
    # NE = (10.0 - 2.0) * 1.3 = 10.4
    assert facts(score(fwd_stop(10.0), p, "tara")) == ("deviation", 2.0, 0, 10.4, (0, 2), 4.0)
    # 2026: t = 2.0, window [0, 2.0] 3/11 -> deviation, stop_t round(0.0, 1) = 0.0 (Q5), NE 13.0
    for v in LATER:
        assert facts(score(fwd_stop(10.0), p, v)) == ("deviation", 0.0, 0, 13.0, (0, 2), 2.0)
    # June: every 2 s window holds a whole second, judged right: never all wrong -> no stop
    assert facts(score(fwd_stop(10.0), p, "agrivln-2025")) == ("no_stop", 10.0, 0, 0, (1, 2), None)


def test_june_2025_deviation_on_the_first_frame_has_a_negative_stop_time():
    p = preds(lambda k: L)  # all wrong
    # t = 0.0: window [0, 0] = one wrong judge -> deviation, stop_t = 0.0 - 2.0 = -2.0 (not rounded, not
    # floored); NE = overlap([-2, 10]) * 1.3 = 13.0; ISR: no log entry at or before -2.0 -> 0 done
    log = [{"time": "0'0", "subtask_list": [{"step": 1, "state": "doing"}, {"step": 2, "state": "pending"}]}]
    s = score(fwd_stop(10.0), p, "agrivln-2025", log=log)
    assert facts(s) == ("deviation", -2.0, 0, 13.0, (0, 2), 0.0)
    # corrected keeps the rule but never puts the deviation before the episode
    assert facts(score(fwd_stop(10.0), p, "agrivln-2025", "corrected", log=log))[:4] == ("deviation", 0.0, 0, 13.0)


def test_june_2025_stop_time_is_not_rounded():
    p = preds(lambda k: F if k <= 2 else L)  # right at 0.0 and 0.2, then wrong
    # t = 2.2: window [round(0.2000..02, 1) = 0.2, 2.2] holds the right 0.2; t = 2.4: [0.4, 2.4] all wrong
    s = score(fwd_stop(10.0), p, "agrivln-2025")
    assert (s.type, s.decided_at) == ("deviation", 2.4)
    assert s.stop_t == 0.3999999999999999 != 0.4  # 2.4 - 2.0 as Python computes it
    assert s.NE == round((10.0 - 0.3999999999999999) * 1.3, 3) and s.SR == 0
    # the other revisions round: tara decides at 4.0 (window [0, 4] has 2/21 right) -> round(4.0 - 2.0, 1)
    assert score(fwd_stop(10.0), p, "tara").stop_t == 2.0


def test_june_2025_empty_window_is_a_deviation_where_the_others_skip_it():
    p = preds(lambda k: F, upto=1.0)  # right answers 0.0 .. 1.0, then nothing (the run ended early)
    # June: t = 3.0 still sees 1.0; t = 3.2: window [1.2, 3.2] is empty, all([]) is True -> deviation,
    # stop_t = 3.2 - 2.0 = 1.2000000000000002, NE = (10 - stop_t) * 1.3
    s = score(fwd_stop(10.0), p, "agrivln-2025")
    assert (s.type, s.decided_at, s.stop_t) == ("deviation", 3.2, 1.2000000000000002)
    assert s.NE == round((10.0 - 1.2000000000000002) * 1.3, 3)
    # T-araVLN / 2026: windows shrink to 6/6, then 1/1 right, then empty (skipped, Q7): no stop
    for v in ("tara", *LATER):
        assert score(fwd_stop(10.0), p, v).type == "no_stop"
    # corrected fixes it: an empty window is skipped
    assert score(fwd_stop(10.0), p, "agrivln-2025", "corrected").type == "no_stop"


# --- row "SR threshold": 2 m / 2 m / 3 m ---------------------------------------------------------------
def test_sr_threshold_is_3_m_in_june_2025():
    p = preds(lambda k: S if k == 80 else F, upto=8.0)  # valid stop at 8.0, 2.0 s of FORWARD short
    log = [{"time": "8'0", "subtask_list": [{"step": 1, "state": "done"}, {"step": 2, "state": "doing"}]}]
    # NE = 2.0 * 1.3 = 2.6: not < 2.0 (SR 0, ISR from the log: 1 done) but < 3.0 (SR 1, ISR total)
    for v in ("tara", *LATER):
        assert facts(score(fwd_stop(10.0), p, v, log=log)) == ("valid_stop", 8.0, 0, 2.6, (1, 2), 8.0)
    assert facts(score(fwd_stop(10.0), p, "agrivln-2025", log=log)) == ("valid_stop", 8.0, 1, 2.6, (2, 2), 8.0)
    assert score(fwd_stop(10.0), p, "agrivln-2025", "corrected", log=log).SR == 1  # the variant's threshold


# --- row "decide horizon" ------------------------------------------------------------------------------
# last frame per sst: tara / June `t_a < int(sst)+1`; AgriVLN `t_a < sst + 0.4`; IMAC `t_a + t_b/10 < sst + 0.4`
@pytest.mark.parametrize("sst, tara, agrivln, imac", [
    (0.8, "0'8", "1'8", "1'2"),  # 1.2000000000000002: t_a 1 < it, and 1 + 0.2 = 1.2 < it
    (6.2, "6'8", "6'8", "6'6"),  # 6.6000000000000005: 6.6 < it
    (6.8, "6'8", "7'8", "7'0"),  # 7.2: 7.2 < 7.2 fails
    (7.0, "7'8", "7'8", "7'2"),  # 7.4
    (7.6, "7'8", "7'8", "7'8"),  # 8.0: t_a 8 < 8.0 fails; 7.8 < 8.0
])
def test_decide_horizon_per_variant(sst, tara, agrivln, imac):
    expect = {"tara": tara, "agrivln": agrivln, "imac": imac, "agrivln-2025": tara}
    for v, last in expect.items():
        h = [str(t) for t in revision(v).horizon(sst)]
        s, t = map(int, last.split("'"))
        assert h == [tc(k) for k in range(0, s * 10 + t + 1, 2)], v


# --- row "state None": crash / keep / crash ------------------------------------------------------------
@pytest.mark.parametrize("variant", VARIANTS)
def test_missing_state_per_variant(variant):
    stl = [{"step": 1, "subtask": "a", "start_condition": "always", "end_condition": "b"}]
    tracker = SubtaskTracker(stl, "faithful", none_keeps=revision(variant).state_none_keeps)
    tracker.apply("Subtask NO.1 changes from pending to doing", "0'0", "0'2")
    if variant in LATER:
        tracker.apply(None, "0'2", "0'4")
        assert tracker.log[-1] == {"time": "0'4", "subtask_list": [{"step": 1, "state": "doing"}]}
    else:
        with pytest.raises(EpisodeAborted) as exc:
            tracker.apply(None, "0'2", "0'4")
        assert exc.value.upstream_exception == "TypeError"


# --- row "evaluate.json extra keys" --------------------------------------------------------------------
def test_evaluate_json_keys_per_variant(tmp_path):
    import json

    from taravln_local.outputs.upstream import export_episode
    from taravln_local.record import EpisodeRecord, StepRecord

    for v in VARIANTS:
        rec = EpisodeRecord("farm_1", "farm", steps=[StepRecord("0'0", S)])
        rec.set_score(score([Segment(0.0, 0.0, F), Segment(0.0, 999, S)], [("0'0", S)], v))
        export_episode(rec, tmp_path / v, "exp")
        keys = list(json.loads((tmp_path / v / "farm_1" / "evaluate.json").read_text()))
        base = ["exp", "episode_id", "SR", "NE", "ISR", "stop_t"]
        assert keys == (base if v == "agrivln-2025" else base + ["type", "path_length", "label_stop_time"]), v


# --- early termination agrees with the full score for the new rules ------------------------------------
@pytest.mark.parametrize("protocol", ["faithful", "corrected"])
def test_outcome_decided_matches_score_june_2025(protocol):
    import random

    from taravln_local.protocol.scoring import outcome_decided

    rng = random.Random(f"june-{protocol}")
    for _ in range(300):
        sst = rng.randrange(0, 60, 2) / 10
        labels = fwd_stop(sst) if rng.random() < 0.5 else [Segment(0.0, 1.0, L), Segment(1.0, sst + 1, F),
                                                            Segment(sst + 1, 999, S)]
        end = rng.randrange(0, round(sst * 10) + 10, 2)
        p = [(tc(k), rng.choice([F, L, S, None])) for k in range(0, end + 1, 2)]
        full = score(labels, p, "agrivln-2025", protocol)
        first = next((k for k in range(0, end + 1, 2)
                      if outcome_decided(labels, p, [], 2, -1.0, protocol, "agrivln-2025", k / 10)), None)
        if first is None:
            continue
        cut = score(labels, [x for x in p if int(x[0].split("'")[0]) * 10 + int(x[0].split("'")[1]) <= first],
                    "agrivln-2025", protocol)
        assert facts(cut)[:4] == facts(full)[:4]
