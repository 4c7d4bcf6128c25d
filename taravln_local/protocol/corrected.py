"""The corrected protocol: the faithful measurements with the known evaluator quirks fixed.

Labelled ``protocol="corrected"`` in every record and never mixed into faithful numbers. The judge
rules, the grid, the window test, the FORWARD-only overlap NE and both NE branches are the
faithful ones (shared code in :mod:`.judge`); what changes, quirk by quirk (``docs/evaluator.md`` §6):

- Q1/Q2 -- the STOP test runs at every grid time from 0.0 to sst, so an early STOP counts and an
  episode with sst < 4 can succeed. The deviation test still starts at the variant's t0 (4.0 tara,
  2.0 agrivln / imac, 0.0 agrivln-2025) with the variant's window and test: before t0 the window is
  too short to mean anything. The variant's SR threshold holds (3 m in agrivln-2025).
- agrivln-2025 (docs/evaluator.md §5.1) -- a window without predictions is skipped, not a deviation,
  and the deviation stop time is ``round(t - 2, 1)`` floored at 0.0 (never before the episode).
- Q3 -- no_stop scores the whole path as the error (RNE 1): ``NE = length`` when ``length > 0``, else
  ``t2 * 1.3``; SR 0; stop_t = sst. ``ne_branch`` says which scale was used (Q11: keep the
  branches apart in reports).
- Q13 -- a missing ``length`` (None) is treated as -1.0, i.e. the speed branch. Any other
  non-number still aborts the episode (fail loudly).
- Q14 -- ISR is read from the actual log, with no overrides.
- Q15 -- a valid stop reads the log entry with the largest time <= ``stop_t + 0.2``: the entry
  written by the STOP step itself, so a subtask finished together with the final STOP counts.
  A deviation reads the entry <= stop_t (the state when the agent is assumed to have left the path).
  A no_stop reads the entry written by the last evaluated grid step (<= ``last_t + 0.2``).
- Q23 -- no ``[STOP]`` label aborts the episode with a clear reason (as faithful, but by design).

Unchanged on purpose: the first STOP label defines sst (Q12), overshoot is still invisible (Q4: no
geometry in A2A), SR is decided on the unrounded NE and NE is rounded to 3 decimals (Q10).

    >>> from taravln_local.data.episode import Segment
    >>> labels = [Segment(0.0, 2.0, "[FORWARD]"), Segment(2.0, 999, "[STOP]")]
    >>> preds = [("0'0", "[FORWARD]"), ("1'0", "[FORWARD]"), ("2'0", "[STOP]")]
    >>> s = score(labels, preds, [], 1, None)     # faithful: no_stop (sst < 4) and a length crash
    >>> (s.type, s.stop_t, s.SR, s.NE, s.ne_branch)
    ('valid_stop', 2.0, 1, 0.0, 'speed')
"""

from __future__ import annotations

from dataclasses import replace
from functools import cache
from typing import Any, Sequence

from taravln_local.data.episode import Segment
from taravln_local.errors import EpisodeAborted
from taravln_local.protocol.episode_score import EpisodeScore
from taravln_local.protocol.judge import (
    INTERVAL,
    SPEED,
    done_in_log,
    evaluation_loop,
    forward_overlap,
    grid_times,
    judge_predictions,
    length_branch,
    outcome_fixed,
    required_stop_start,
)
from taravln_local.protocol.revisions import Revision, revision

PROTOCOL = "corrected"
GRID_START = 0.0  # Q1/Q2: STOPs are looked for from the first frame on
MISSING_LENGTH = -1.0  # Q13: a missing length means "unknown", as the -1.0 template value does


@cache  # asked per decided frame; a Revision is frozen, so every caller may share one
def corrected_revision(variant: str) -> Revision:
    """The variant's rules with June 2025's empty-window deviation and negative stop time fixed."""
    rev = revision(variant)
    return replace(rev, empty_window_deviates=False, round_stop_t=True)


def _use_length(length: Any) -> bool:
    try:
        return length_branch(length)
    except TypeError as exc:
        raise EpisodeAborted(f"info.json: length {length!r} is not a number", upstream_exception="TypeError") from exc


def score(labels: Sequence[Segment], predictions: Sequence[tuple[str, str | None]],
          state_log: Sequence[dict], stl_total: int, path_length: Any, variant: str = "tara") -> EpisodeScore:
    """Judge, loop from 0.0, NE with the full path for no_stop, ISR from the real log."""
    rev = corrected_revision(variant)
    results = judge_predictions(labels, predictions)
    sst = required_stop_start(labels)
    outcome = evaluation_loop(results, grid_times(GRID_START, sst), deviation_from=rev.start, rev=rev)

    length = MISSING_LENGTH if path_length is None else path_length
    use_length = _use_length(length)
    t2 = forward_overlap(labels, 0.0, sst)

    if outcome.type == "no_stop":
        # Q3 fixed: the agent never arrived, so the error is the whole path (RNE = 1)
        stop_t, RNE, SR = sst, 1.0, 0
        NE = length if use_length else t2 * SPEED
        # the state written by the last evaluated step (entry at last_t + 0.2)
        bound = round(outcome.last_t + INTERVAL, 1) if outcome.last_t is not None else sst
    else:
        stop_t = max(0.0, outcome.stop_t)
        t1 = forward_overlap(labels, stop_t, sst)
        RNE = t1 / t2 if t2 > 0 else 0.0
        NE = RNE * length if use_length else t1 * SPEED
        SR = 1 if NE < rev.sr_threshold else 0
        # Q15 fixed for stops: include the state change emitted together with the final STOP
        bound = round(stop_t + INTERVAL, 1) if outcome.type == "valid_stop" else stop_t
    NE = round(NE, 3)

    return EpisodeScore(
        type=outcome.type,
        stop_t=stop_t,
        SR=SR,
        NE=NE,
        RNE=RNE,
        ISR=(done_in_log(state_log, bound), stl_total),  # Q14 fixed: no overrides
        judges=[r.judge for r in results],
        decided_at=outcome.decided_at,
        path_length=path_length,
        label_stop_time=sst,
        ne_branch="length" if use_length else "speed",
        protocol=PROTOCOL,
        variant=variant,
    )


def decided(labels: Sequence[Segment], predictions: Sequence[tuple[str, str | None]],
            variant: str, upto: float) -> bool:
    """Early-termination test, consistent with :func:`score` (see ``judge.loop_decided``)."""
    rev = corrected_revision(variant)
    return outcome_fixed(labels, predictions, GRID_START, rev.start, upto, rev)
