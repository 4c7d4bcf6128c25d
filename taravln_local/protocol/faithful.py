"""The faithful protocol: the authors' T-araVLN ``evaluate.py``, reproduced bit for bit.

Use it to reproduce the paper tables. Every quirk of ``docs/evaluator.md`` §4/§6 is kept on
purpose -- fixing any of them is the job of :mod:`.corrected`, never of this module:

- the loop starts at the variant's t0 -- 4.0 (``tara``), 2.0 (``agrivln``, ``imac``: the 2026 code) or
  0.0 (``agrivln-2025``) -- and walks ``round(t + 0.2, 1)`` while ``t <= sst``: STOPs before t0 are
  ignored (Q1), sst < t0 is always no_stop (Q2), the last t is the last grid point <= sst (Q17);
- the STOP test comes before the deviation test (Q6); the window is inclusive, an empty one is
  skipped, and the test is strict ``< 0.5`` (Q7); a deviation sets ``stop_t = round(t - 2, 1)`` (Q5);
  June 2025 (``agrivln-2025``, docs/evaluator.md §5.1): a 2 s window where *every* judge is False,
  an empty window deviates, and ``stop_t = t - 2.0`` unrounded (negative before 2.0 s);
- NE is the FORWARD-only time left (Q9), scaled by ``t1/t2 * length`` when ``length > 0`` and by
  1.3 m/s otherwise (Q11); SR is decided on the unrounded NE, which is then rounded to 3 (Q10),
  against 2.0 m (3.0 m in June 2025);
- no_stop: SR 0, NE the int 0 (Q3), stop_t = sst;
- ISR reads the log entry with the largest time <= stop_t (Q15), then the 2025.6.15 overrides:
  no_stop -> ``total - 1``, SR 1 -> ``total`` (Q14);
- where the authors' code crashes the episode is aborted with the exception it would raise:
  no ``[STOP]`` label (Q23, TypeError), ``length`` missing on a valid stop or deviation (Q13,
  TypeError). A no_stop with a missing length is scored and keeps ``path_length=None``.

    >>> from taravln_local.data.episode import Segment
    >>> labels = [Segment(0.0, 5.4, "[FORWARD]"), Segment(5.4, 999, "[STOP]")]
    >>> preds = [(f"{k // 5}'{k % 5 * 2}", "[FORWARD]") for k in range(20)] + [("4'0", "[STOP]")]
    >>> s = score(labels, preds, [], 2, -1.0)
    >>> (s.type, s.stop_t, s.NE, s.SR)   # t1 = 5.4 - 4.0 = 1.4000000000000004; * 1.3 = 1.8200000000000005
    ('valid_stop', 4.0, 1.82, 1)
"""

from __future__ import annotations

from typing import Any, Sequence

from taravln_local.data.episode import Segment
from taravln_local.errors import EpisodeAborted
from taravln_local.protocol.episode_score import EpisodeScore
from taravln_local.protocol.judge import (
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
from taravln_local.protocol.revisions import revision

PROTOCOL = "faithful"


def score(labels: Sequence[Segment], predictions: Sequence[tuple[str, str | None]],
          state_log: Sequence[dict], stl_total: int, path_length: Any, variant: str = "tara") -> EpisodeScore:
    """§4 end to end: judge, loop, NE/SR, ISR with the overrides -- with the variant's revision rules."""
    rev = revision(variant)
    results = judge_predictions(labels, predictions)
    sst = required_stop_start(labels)
    outcome = evaluation_loop(results, grid_times(rev.start, sst), deviation_from=rev.start, rev=rev)

    if outcome.type == "no_stop":
        # Q3: the int 0, which lowers the NE mean for agents that never stop
        SR, NE, RNE, stop_t, branch = 0, 0, 0.0, sst, "none"
    else:
        stop_t = outcome.stop_t
        t1 = forward_overlap(labels, stop_t, sst)
        t2 = forward_overlap(labels, 0.0, sst)
        RNE = t1 / t2 if t2 > 0 else 0.0
        try:
            use_length = length_branch(path_length)
        except TypeError as exc:
            raise EpisodeAborted(
                f"info.json: length is {path_length!r}; `length > 0` fails for a {outcome.type}",
                upstream_exception="TypeError",
            ) from exc
        NE = RNE * path_length if use_length else t1 * SPEED
        branch = "length" if use_length else "speed"
        SR = 1 if NE < rev.sr_threshold else 0  # Q10: before rounding
        NE = round(NE, 3)

    total = stl_total
    done = done_in_log(state_log, stop_t)
    # Revision 2025.6.15 (Q14): progress is ignored for no_stop and for successes
    if outcome.type == "no_stop":
        done = total - 1
    elif SR == 1:
        done = total

    return EpisodeScore(
        type=outcome.type,
        stop_t=stop_t,
        SR=SR,
        NE=NE,
        RNE=RNE,
        ISR=(done, total),
        judges=[r.judge for r in results],
        decided_at=outcome.decided_at,
        path_length=path_length,
        label_stop_time=sst,
        ne_branch=branch,
        protocol=PROTOCOL,
        variant=variant,
    )


def decided(labels: Sequence[Segment], predictions: Sequence[tuple[str, str | None]],
            variant: str, upto: float) -> bool:
    """Early-termination test, consistent with :func:`score` (see ``judge.loop_decided``)."""
    rev = revision(variant)
    return outcome_fixed(labels, predictions, rev.start, rev.start, upto, rev)
