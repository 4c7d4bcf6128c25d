"""Step-synchronous batched episode loop with slot refill, early termination and per-episode records.

Up to ``batch_size`` episodes are active. Each iteration sends the current frame of *every* active
episode to the navigator backend as one batch (one ``generate`` for ``hf``, concurrent requests for
``openai``), applies the answers, and retires finished episodes; freed slots are refilled before the
next batch. Translation and subtask lists are made ahead, also one batch per ``batch_size`` episodes.

With ``--method imac`` (``Stages.verifier``) the repair call replaces the translation, and each iteration
first sends one ``check`` batch -- the current subtask of every active episode with its frame -- whose
rewrites change the subtask list. Faithful, the iteration's decide prompts were built from the list as it was
before that check (the authors' loop merges the list, then checks, then decides on the merged copy: Q37), so a
rewrite shows from the next frame on; corrected, it shows at once.

Every episode given to :meth:`Runner.run` comes out as exactly one :class:`~taravln_local.record.EpisodeRecord`
through ``on_record``: scored, or aborted with the stage and the reason (and whatever was measured
before). Nothing here imports torch: models sit behind the backend protocol.

Two kinds of abort are kept apart. :class:`EpisodeAborted` is the model or the data doing something
bad (an unparsable answer, a missing frame, a server that gave up): the episode's outcome. Any other
exception -- raised by a parser, the tracker, a backend's ``chat`` -- is our code failing: the episode (or
the whole batch, when a backend call raised) is recorded as an *internal* abort with the traceback in the
log, ``results.json`` counts it (``n-samples.internal_errors``), and the command exits 3 at the end; with
``fail_fast`` the exception is raised at once, after the record is written.

    runner = Runner(stages, batch_size=8, on_record=samples.append)
    runner.run(episode_ids, load=lambda eid: load_episode(root, eid, strict=True))
"""

from __future__ import annotations

import logging
from collections import deque
from pathlib import Path
from typing import Callable, Iterable

from taravln_local.backends.base import Backend, Generation
from taravln_local.bertscore import score_translations
from taravln_local.data.episode import Episode, scene_of
from taravln_local.errors import EpisodeAborted
from taravln_local.messages import Conversation
from taravln_local.profiling import Profiler
from taravln_local.protocol.revisions import revision
from taravln_local.protocol.scoring import outcome_decided, score_record
from taravln_local.record import EpisodeRecord, StepRecord, generation_facts
from taravln_local.roles.verifier import NO_CURRENT, Verdict, current_subtask
from taravln_local.runner.active import ActiveEpisode
from taravln_local.runner.episode_stages import Stages
from taravln_local.runner.language_stages import Failure, Preparation, build_subtask_lists, repair, translate
from taravln_local.stages import CHECK, DECIDE, LOAD, REPAIR, SCORE, STL, TRANSLATE, VLM_STAGES
from taravln_local.text_safety import cap, sanitize

log = logging.getLogger(__name__)


def _safe(gens: list[Generation]) -> list[Generation]:
    """Model text as it leaves a backend: cut to MAX_ANSWER_CHARS and lone surrogates replaced, both counted
    with the answer (text_safety.py)."""
    for g in gens:
        g.text, cut = cap(g.text)
        g.text, n = sanitize(g.text)
        if g.error:
            g.error = sanitize(cap(g.error, 1000)[0])[0]
        if n:
            g.extra["replaced_code_points"] = n
        if cut:
            g.extra["truncated_chars"] = cut
            log.warning("an answer of %d characters was cut to %d", len(g.text) + cut, len(g.text))
    return gens


def current_of(merged: list, mode: str) -> tuple | None:
    """The ``(step, text)`` a check reads, or None when there is none (corrected, every subtask done)."""
    current = current_subtask(merged, mode)
    return None if current is NO_CURRENT else current


def apply_check(a: ActiveEpisode, step: object, text: object, verdict: Verdict, gen: Generation) -> None:
    """Record one check answer and, when it changes the subtask, rewrite it in the list (and record that)."""
    t = str(a.current)
    rec = a.record
    rec.checks.append({"time": t, "step": step, "subtask": text, "mistake": verdict.mistake,
                       "corrected_subtask": verdict.corrected, "decision_summary": verdict.summary,
                       "parsed": verdict.parsed, "changed": verdict.changes, "raw": gen.text,
                       "latency_s": gen.latency_s, "generation": generation_facts(gen)})
    if not verdict.changes or (a.tracker.mode != "faithful" and verdict.new_text == text):
        return
    matched, before = a.tracker.rewrite_subtask(step, verdict.new_text)
    if matched:
        rec.subtask_rewrites.append({"time": t, "step": step, "before": before, "after": verdict.new_text})


class Runner:
    def __init__(self, stages: Stages, batch_size: int, on_record: Callable[[EpisodeRecord], None],
                 profiler: Profiler | None = None, progress: Callable[[EpisodeRecord], None] | None = None,
                 fail_fast: bool = False):
        self.s = stages
        self.batch_size = batch_size
        self.on_record = on_record
        self.profiler = profiler or Profiler()
        self.progress = progress or (lambda record: None)
        self.fail_fast = fail_fast
        self._episodes: dict[str, Episode] = {}  # loaded and not yet emitted: their labelled subtask counts

    # ----------------------------------------------------------------- records
    def _emit(self, record: EpisodeRecord) -> None:
        episode = self._episodes.pop(record.episode_id, None)
        if episode is not None and record.subtask_count_source is None:  # aborted before scoring: still grouped
            record.set_subtask_counts(episode.subtask_count, self.s.complexity)  # into low / high by its count
        self.on_record(record)
        self.progress(record)

    def _abort(self, record: EpisodeRecord, exc: BaseException, stage: str) -> None:
        if not isinstance(exc, EpisodeAborted):
            self._abort_internal([record], exc, stage)
            return
        record.abort(exc, stage)
        log.warning("aborted %s", record.abort_reason)
        self._emit(record)

    def _abort_internal(self, records: list[EpisodeRecord], exc: Exception, stage: str) -> None:
        """Our code failed on these episodes (one, or a whole batch when a backend call raised)."""
        ids = ", ".join(r.episode_id for r in records)
        log.error("internal error at %s for %s -- a bug in taravln_local or a library, not the model or the data",
                  stage, ids, exc_info=exc)
        reason = sanitize(cap(f"internal error: {type(exc).__name__}: {exc}", 500)[0])[0]
        for record in records:
            record.abort(EpisodeAborted(reason, internal=True), stage)
            self._emit(record)
        if self.fail_fast:
            raise exc

    # ------------------------------------------------------------- preparation
    def _run_batch(self, stage: str, conversations: list[Conversation]) -> list[Generation]:
        """One profiled backend call for a stage before the first frame (the repair goes to the VLM)."""
        if not conversations:
            return []
        backend = self.s.navigator_backend if stage in VLM_STAGES else self.s.llm_backend
        with self.profiler.batch(stage) as rec:
            gens = backend.chat(conversations, self.s.generation[stage])
            rec.add(gens)
        return _safe(gens)

    def _prepare(self, episodes: list[Episode]) -> list[ActiveEpisode]:
        """Translate (one batch), score BERTScore, build subtask lists (one batch), set up trackers."""
        s = self.s
        live = [Preparation.start(ep) for ep in episodes]
        failures: list[Failure] = []
        if s.llm_backend is not None:  # action policies need neither stage
            stage_fns = (([(REPAIR, repair)] if s.verifier is not None else [])
                         + ([(TRANSLATE, translate)] if s.translator is not None else []) + [(STL, build_subtask_lists)])
            for stage, fn in stage_fns:
                try:
                    live, failed = fn(s, live, self._run_batch)
                except Exception as exc:  # a backend call or a stage's own code raised: the whole batch
                    self._abort_internal([p.record for p in live], exc, stage)
                    live, failed = [], []
                failures += failed
            if s.bertscorer is not None and s.translator is None and s.verifier is None and live:
                score_translations(s.bertscorer, [p.record for p in live])  # A2A-MI: the mistake's own cost
        for f in failures:
            self._abort(f.prep.record, f.error, f.stage)
        active = []
        for p in live:
            if p.record.subtask_list is None:  # an action policy: no subtask list was built
                p.record.subtask_list, p.record.subtask_count_stl = [], 0
            try:
                tracker = s.tracker_factory(p.record.subtask_list, p.episode.episode_id)
            except Exception as exc:  # e.g. a subtask list the tracker cannot hold
                self._abort(p.record, exc, DECIDE)
                continue
            # the variant's decide loop (docs/evaluator.md §5): which frames the authors' code of that revision reads
            horizon = revision(s.variant).horizon(p.episode.stop_start_time)
            active.append(ActiveEpisode(p, horizon, tracker))
        return active

    # ---------------------------------------------------------------- decisions
    def _decide(self, active: list[ActiveEpisode]) -> None:
        """One navigator batch: the current frame of every active episode (after its check batch, for IMAC)."""
        s = self.s
        framed: list[tuple[ActiveEpisode, Path, list]] = []
        for a in active:
            t = str(a.current)
            try:
                frame = a.prep.episode.frame_path(t)
                s.check_frame(frame)
                framed.append((a, frame, a.tracker.merged(t)))
            except Exception as exc:
                self._fail_active(a, exc)
        if s.verifier is not None:
            framed = self._check(framed)
        ready, convs = [], []
        for a, frame, merged in framed:
            try:
                convs.append(s.navigator.conversation(a.record.episode_id, str(a.current), merged, frame))
                ready.append(a)
            except Exception as exc:
                self._fail_active(a, exc)
        if not ready:
            return
        try:
            with self.profiler.batch(DECIDE) as rec:
                gens = s.navigator_backend.chat(convs, s.generation[DECIDE])
                rec.add(gens)
        except Exception as exc:  # the backend itself failed: every episode of the batch
            self._abort_internal([a.close("aborted") for a in ready], exc, DECIDE)
            return
        for a, gen in zip(ready, _safe(gens)):
            t = a.current
            try:
                if gen.error:
                    raise EpisodeAborted(f"navigator at {t}: {gen.error}", transient=gen.error_transient)
                d = s.navigator.parse(gen.text)
                step = StepRecord(str(t), d.action, d.state, d.thought, latency_s=gen.latency_s, raw=gen.text,
                                  generation=generation_facts(gen))
                a.add_step(step)
                a.tracker.apply(d.state, str(t), str(t.next()))
                a.advance(d.action)
                if s.early_stop and not a.finished and self._decided(a, t.value):
                    a.record.end_reason = "decided"
            except Exception as exc:
                self._fail_active(a, exc)

    def _check(self, framed: list[tuple[ActiveEpisode, Path, list]]) -> list[tuple[ActiveEpisode, Path, list]]:
        """IMAC's check: one VLM batch, the current subtask of every episode with the frame about to be decided.

        A reported mistake rewrites that subtask's text in the list (``subtask_rewrites``). Returns the
        episodes still running, each with the list its decide prompt shows: the one merged before the check
        (faithful, Q37) or merged again after it (corrected).
        """
        s = self.s
        asked, convs = [], []
        for a, frame, merged in framed:
            current = current_of(merged, s.verifier.mode)
            if current is None:  # corrected: no subtask left to check, so no call
                continue
            t = str(a.current)
            convs.append(s.verifier.conversation(CHECK, a.record.episode_id, t, current[1], frame))
            asked.append((a, current))
        if convs:
            try:
                with self.profiler.batch(CHECK) as rec:
                    gens = s.navigator_backend.chat(convs, s.generation[CHECK])
                    rec.add(gens)
            except Exception as exc:  # the backend itself failed: every episode of the batch
                self._abort_internal([a.close("aborted") for a, _ in asked], exc, CHECK)
                lost = {id(a) for a, _ in asked}
                return [f for f in framed if id(f[0]) not in lost]
            failed = set()
            for (a, (step, text)), gen in zip(asked, _safe(gens)):
                try:
                    if gen.error:
                        raise EpisodeAborted(f"check at {a.current}: {gen.error}", transient=gen.error_transient)
                    apply_check(a, step, text, s.verifier.parse(gen.text), gen)
                except Exception as exc:
                    self._abort(a.close("aborted"), exc, CHECK)
                    failed.add(id(a))
            framed = [f for f in framed if id(f[0]) not in failed]
        if s.verifier.mode == "faithful":
            return framed
        return [(a, frame, a.tracker.merged(str(a.current))) for a, frame, _ in framed]

    def _decided(self, a: ActiveEpisode, upto: float) -> bool:
        ep = a.prep.episode
        try:
            return outcome_decided(ep.labels, a.record.predictions(), a.tracker.log, len(a.record.subtask_list),
                                   ep.length, self.s.protocol, self.s.variant, upto=upto)
        except EpisodeAborted:
            return True  # scoring would crash the same way now and later: nothing left to learn

    def _fail_active(self, a: ActiveEpisode, exc: BaseException) -> None:
        self._abort(a.close("aborted"), exc, DECIDE)

    def _finish(self, a: ActiveEpisode) -> None:
        record = a.close()
        try:
            score_record(record, a.prep.episode, self.s.protocol, self.s.variant, self.s.complexity)
        except Exception as exc:  # the evaluator's own failure (its protocol outcomes are EpisodeAborted)
            self._abort_internal([record], exc, SCORE)
            return
        if not record.ok:
            log.warning("aborted %s", record.abort_reason)
        self._emit(record)

    # --------------------------------------------------------------------- loop
    def run(self, episode_ids: Iterable[str], load: Callable[[str], Episode]) -> None:
        queue = deque(episode_ids)
        prepared: deque[ActiveEpisode] = deque()
        active: list[ActiveEpisode] = []
        while queue or prepared or active:
            while len(active) < self.batch_size and (prepared or queue):
                if not prepared:
                    prepared.extend(self._prepare(self._load_next(queue, load)))
                    continue
                active.append(prepared.popleft())
            if not active:
                continue
            self._decide(active)
            for a in [a for a in active if a.finished]:
                if a.record.end_reason != "aborted":
                    self._finish(a)
                active.remove(a)

    def _load_next(self, queue: deque, load: Callable[[str], Episode]) -> list[Episode]:
        """Load up to ``batch_size`` episodes; a bad one is reported now and does not take a slot."""
        batch: list[Episode] = []
        while queue and len(batch) < self.batch_size:
            eid = queue.popleft()
            try:
                batch.append(load(eid))
                self._episodes[eid] = batch[-1]
            except Exception as exc:
                self._abort(EpisodeRecord(eid, scene_of(eid)), exc, LOAD)
        return batch
