"""Rules shared by both evaluation protocols: hyper-parameters, judging, windows, NE overlap, ISR lookup.

Everything here is a pure function over plain values (labels, ``(time, action)`` predictions, the
``log.json`` snapshots) so that the faithful and the corrected protocol use literally the same code
for the parts they agree on, and a difference between them can only come from their own modules.

The float expressions are written in the same form and order as the pseudo-code of docs/evaluator.md
(``docs/evaluator.md`` §4): the faithful numbers must be bit-identical to the authors', and
``1.4 * 1.3 == 1.8200000000000005`` is the kind of detail that otherwise drifts.

    >>> from taravln_local.data.episode import Segment
    >>> labels = [Segment(0.0, 1.1, "[WAIT]"), Segment(1.1, 5.0, "[FORWARD]"), Segment(5.0, 999, "[STOP]")]
    >>> [j.judge for j in judge_predictions(labels, [("0'0", None), ("1'2", "[FORWARD]"), ("5'0", "[LEFT ROTATE]")])]
    ['True', 'True', 'False']
    >>> forward_overlap(labels, 0.0, 5.0)
    3.9
"""

from __future__ import annotations

from bisect import bisect_left, bisect_right
from typing import Any, NamedTuple, Sequence

from taravln_local.actions import FORWARD, FORWARD_SPEED, STOP, WAIT
from taravln_local.data.episode import Segment, first_stop_start
from taravln_local.errors import EpisodeAborted
from taravln_local.protocol.revisions import ALL_WRONG, REVISIONS, Revision, revision
from taravln_local.timecode import to_seconds

# --- hyper-parameters (upstream hyperparameter.py values) --------------------------------------------
INTERVAL = 0.2  # grid step of the evaluation loop, seconds
THRESHOLD = 4.0  # window length ("time range"), and the T-araVLN loop start
SPEED = FORWARD_SPEED  # 1.3 m/s, NE fallback when the path length is unknown
ACCURACY_THRESHOLD = 0.5  # deviation when the window accuracy is strictly below
#: how far before its detection a deviation's stop_t lies, 2.0 s exactly in every revision whatever its window
#: (Q5; ``4.0 * 0.5`` is exactly ``2.0``, so the values are those of ``round(t - 2.0, 1)`` and ``t - 2.0``)
STOP_T_BACK = THRESHOLD * 0.5

# Loop start per variant (T-araVLN 4.0, AgriVLN HEAD/IMAC/MDE 2.0, June 2025 0.0); the rest of each
# revision's rules is its Revision (revisions.py).
VARIANT_START = {name: r.start for name, r in REVISIONS.items()}
TARA = revision("tara")

class Judged(NamedTuple):
    """One prediction after judging: float time, raw action (may be None), and "True"/"False"."""

    time: float
    action: str | None
    judge: str


def required_stop_start(labels: Sequence[Segment]) -> float:
    """Start of the first ``[STOP]`` label (Q12); no STOP label aborts the episode.

    The authors' code crashes there with a ``TypeError`` (``t <= None`` in evaluate, ``int(None)`` in
    decide, Q23); the corrected protocol refuses it too, by design: the episode has no goal to score.
    """
    sst = first_stop_start(labels)
    if sst is None:
        raise EpisodeAborted("label.json: no [STOP] segment", upstream_exception="TypeError")
    return sst


def judge_one(labels: Sequence[Segment], time: float, action: str | None) -> str:
    """The authors' judge for one prediction (§4.1, Q8).

    The first label with ``start <= time < end`` decides; no such label (a gap, past the end) is
    "False". Inside ``[WAIT]`` either neighbour's action is right, and a missing neighbour is
    ``None`` -- which is why an untagged (None) action in a leading WAIT is judged "True".
    """
    for i, seg in enumerate(labels):
        if seg.start <= time < seg.end:
            if seg.action == WAIT:
                prev_action = labels[i - 1].action if i > 0 else None
                next_action = labels[i + 1].action if i < len(labels) - 1 else None
                return "True" if (action == prev_action or action == next_action) else "False"
            return str(action == seg.action)
    return "False"


def parse_time(text: str, source: str = "predict.json") -> float:
    """``S'T`` -> seconds; an unparsable time ends the episode as the authors' ValueError would."""
    try:
        return to_seconds(text)
    except (ValueError, TypeError) as exc:
        raise EpisodeAborted(f"{source}: bad time string {text!r}", upstream_exception="ValueError") from exc


def judge_predictions(labels: Sequence[Segment], predictions: Sequence[tuple[str, str | None]]) -> list[Judged]:
    """Judge every prediction, keeping the input order (the order of ``predict.json``)."""
    out = []
    for time_str, action in predictions:
        t = parse_time(time_str)
        out.append(Judged(t, action, judge_one(labels, t, action)))
    return out


# --- the two tests of one loop iteration ---------------------------------------------------------------
def stop_at(results: Sequence[Judged], t: float) -> bool:
    """A ``[STOP]`` predicted exactly at grid time ``round(t, 1)`` (float equality, as upstream)."""
    rt = round(t, 1)
    return any(r.time == rt and r.action == STOP for r in results)


def window_deviates(results: Sequence[Judged], t: float, rev: Revision = TARA) -> bool:
    """The deviation test of revision ``rev`` at grid time ``t``, over the inclusive window
    ``[round(max(0, t - window), 1), round(t, 1)]``.

    T-araVLN / AgriVLN HEAD (Q7): accuracy strictly below 0.5; an empty window never deviates; a window
    shrunk by predictions that ended early is judged on what is left, so it can land exactly on 0.5.
    June 2025 (§5.1): every judge False -- ``all()`` of an empty window is True, so it deviates.
    """
    lo = round(max(0.0, t - rev.window), 1)
    hi = round(t, 1)
    win = [r for r in results if lo <= r.time <= hi]
    return _deviates(sum(1 for r in win if r.judge == "True"), len(win), rev)


def _deviates(n_true: int, n: int, rev: Revision) -> bool:
    if n == 0:
        return rev.empty_window_deviates
    if rev.rule == ALL_WRONG:
        return n_true == 0
    return n_true / n < ACCURACY_THRESHOLD


class JudgedIndex:
    """The two tests above in O(log n) per grid time, for the runner's per-step ``outcome_decided``.

    Same semantics as :func:`stop_at` / :func:`window_deviates` (float equality for the STOP time,
    inclusive window bounds, empty window skipped); the spec-form functions stay as the reference
    the tests compare this against.
    """

    def __init__(self, results: Sequence[Judged]):
        ordered = sorted(results, key=lambda r: r.time)
        self.times = [r.time for r in ordered]
        self.true_before = [0]  # true_before[k] = number of "True" among the first k
        for r in ordered:
            self.true_before.append(self.true_before[-1] + (r.judge == "True"))
        self.stop_times = {r.time for r in results if r.action == STOP}

    def stop_at(self, t: float) -> bool:
        return round(t, 1) in self.stop_times

    def deviates(self, t: float, rev: Revision = TARA) -> bool:
        lo = round(max(0.0, t - rev.window), 1)
        hi = round(t, 1)
        i, j = bisect_left(self.times, lo), bisect_right(self.times, hi)
        n = max(0, j - i)
        return _deviates(self.true_before[j] - self.true_before[i] if n else 0, n, rev)


def deviation_stop_t(t: float, rev: Revision = TARA) -> float:
    """Where a deviation is assumed to have started: :data:`STOP_T_BACK` (2 s) before detection (Q5) in every
    revision. T-araVLN and AgriVLN HEAD round it, ``round(t - 2.0, 1)``; June 2025 keeps ``t - 2.0`` as is
    (§5.1), so it is negative for a deviation found before 2.0 s and carries the float noise (``2.2 - 2.0``)."""
    if rev.round_stop_t:
        return round(t - STOP_T_BACK, 1)
    return t - STOP_T_BACK


# --- navigation error --------------------------------------------------------------------------------
def forward_overlap(labels: Sequence[Segment], a: float, b: float) -> float:
    """Σ over ``[FORWARD]`` labels of the overlap of ``[start, end]`` with ``[a, b]`` (Q9: FORWARD only)."""
    total = 0.0
    for seg in labels:
        if seg.action == FORWARD:
            total += max(0.0, min(seg.end, b) - max(seg.start, a))
    return total


def length_branch(path_length: Any) -> bool:
    """``path_length > 0`` exactly as upstream: raises TypeError for None or a non-number (Q13)."""
    return path_length > 0


# --- ISR ---------------------------------------------------------------------------------------------
def done_in_log(state_log: Sequence[dict], bound: float) -> int:
    """Number of ``done`` subtasks in the log entry with the largest time ``<= bound``; 0 if none.

    Order-independent (upstream ``calculate_ISR`` takes the maximum, unlike decide's file-order
    scan, Q29). Among entries sharing the largest time the first in file order wins.
    """
    best_time, best = None, None
    for entry in state_log:
        et = parse_time(entry.get("time"), "log.json")
        if et <= bound and (best_time is None or et > best_time):
            best_time, best = et, entry
    if best is None:
        return 0
    return sum(1 for item in best.get("subtask_list", []) if item.get("state") == "done")


# --- the evaluation loop -------------------------------------------------------------------------------
# Both protocols walk the same 0.2 s grid with the same two tests; they differ only in where the grid
# starts and from when the deviation test applies, so the loop lives here once.
EPS = 1e-6  # tolerance when comparing a caller's grid time with ours (grid points are 0.2 s apart)


class LoopOutcome(NamedTuple):
    type: str  # 'valid_stop' | 'deviation' | 'no_stop'
    stop_t: float | None  # None for no_stop (each protocol sets its own value)
    decided_at: float | None  # grid t where the loop broke
    last_t: float | None  # last grid t evaluated (None when the loop never ran)


def grid_times(start: float, sst: float) -> list[float]:
    """``t = start; while t <= sst: ...; t = round(t + 0.2, 1)`` -- the exact upstream grid."""
    out, t = [], start
    while t <= sst:
        out.append(t)
        t = round(t + INTERVAL, 1)
    return out


def evaluation_loop(results: Sequence[Judged], grid: Sequence[float], deviation_from: float,
                    rev: Revision = TARA) -> LoopOutcome:
    """Run the STOP test, then the deviation test (Q6), at each grid time; break at the first hit.

    ``deviation_from`` is the first grid time at which the deviation test applies (the faithful
    protocol passes its own loop start, so the condition is always true there).
    """
    index, last = JudgedIndex(results), None
    for t in grid:
        last = t
        if index.stop_at(t):
            return LoopOutcome("valid_stop", t, t, t)
        if t >= deviation_from and index.deviates(t, rev):
            return LoopOutcome("deviation", deviation_stop_t(t, rev), t, t)
    return LoopOutcome("no_stop", None, None, last)


def loop_decided(results: Sequence[Judged], grid: Sequence[float], deviation_from: float, upto: float,
                 rev: Revision = TARA) -> bool:
    """True when the predictions up to ``upto`` (inclusive) already fix the loop's outcome.

    The tests at grid time t only read predictions with time <= t, so a break at t <= upto is final;
    without a break the outcome is final once every grid point has been seen (no_stop).
    """
    limit = upto + EPS
    seen = [r for r in results if r.time <= limit]
    grid_seen = [t for t in grid if t <= limit]
    outcome = evaluation_loop(seen, grid_seen, deviation_from, rev)
    return outcome.type != "no_stop" or len(grid_seen) == len(grid)


def outcome_fixed(labels: Sequence[Segment], predictions: Sequence[tuple[str, str | None]],
                  grid_start: float, deviation_from: float, upto: float, rev: Revision = TARA) -> bool:
    """Early-termination test of either protocol: judge, then :func:`loop_decided` on its grid."""
    results = judge_predictions(labels, predictions)
    return loop_decided(results, grid_times(grid_start, required_stop_start(labels)), deviation_from, upto, rev)
