"""One episode in flight: its preparation, where it is in time, and when it is finished.

The runner advances every active episode by one frame per backend batch. This object carries the
state the authors' ``decide`` loop carries between iterations -- the subtask tracker (and with it
log.json) and the cumulative STOP count -- while the decisions themselves go straight into the
episode's record (``prep.record.steps``). An episode is finished when:

- ``horizon``: the last frame of the variant's upstream horizon was decided (T-araVLN ``0'0 .. int(sst)'8``;
  each revision's own loop, ``protocol/revisions.py``);
- ``third_stop``: the third [STOP] overall (the authors' cumulative break, Q21);
- ``decided``: early termination -- the evaluated outcome can no longer change;
- ``aborted``: something ended it early (the record says what).
"""

from __future__ import annotations

from dataclasses import dataclass

from taravln_local.actions import STOP
from taravln_local.record import EpisodeRecord, StepRecord
from taravln_local.roles.subtask_state import SubtaskTracker
from taravln_local.runner.language_stages import Preparation
from taravln_local.timecode import Timecode

STOP_BREAK = 3  # the authors break after the third [STOP], cumulative
NATURAL_ENDS = ("horizon", "third_stop")  # the authors' own loop ends exactly here


@dataclass
class ActiveEpisode:
    prep: Preparation
    horizon: list[Timecode]
    tracker: SubtaskTracker
    idx: int = 0
    stop_quantity: int = 0

    @property
    def record(self) -> EpisodeRecord:
        return self.prep.record

    @property
    def current(self) -> Timecode:
        return self.horizon[self.idx]

    @property
    def finished(self) -> bool:
        return self.record.end_reason is not None

    def add_step(self, step: StepRecord) -> None:
        """Record one decision (before its state is applied: the authors write predict.json first)."""
        self.record.steps.append(step)

    def advance(self, action: str | None) -> None:
        """Count STOPs and move to the next frame; set ``end_reason`` at the break or the horizon."""
        if action == STOP:
            self.stop_quantity += 1
        self.idx += 1
        if self.stop_quantity >= STOP_BREAK:
            self.record.end_reason = "third_stop"
        elif self.idx >= len(self.horizon):
            self.record.end_reason = "horizon"

    def upstream_calls(self) -> tuple[int, int]:
        """``(at least, at most)`` decision calls the authors' loop makes for this episode.

        Exact (both equal) when the episode ended where their loop ends. After early termination
        their loop would have gone on until the third STOP or the horizon: at least as many calls as
        it takes to reach the third STOP from here, at most the whole horizon.
        """
        made, full = len(self.record.steps), len(self.horizon)
        if self.record.end_reason in NATURAL_ENDS:
            return made, made
        return min(full, made + STOP_BREAK - self.stop_quantity), full

    def close(self, end_reason: str | None = None) -> EpisodeRecord:
        """Copy what navigation measured into the record (also before an abort) and return it."""
        rec = self.record
        if end_reason is not None:
            rec.end_reason = end_reason
        rec.state_log = self.tracker.log
        rec.state_rejections = list(self.tracker.rejections)
        rec.n_decision_calls = len(rec.steps)
        if rec.end_reason != "aborted":  # the authors' loop has no count for an episode it loses
            lo, hi = self.upstream_calls()
            rec.n_decision_calls_upstream_range = [lo, hi]
            rec.n_decision_calls_upstream = lo if lo == hi else None
        return rec
