"""Before an episode's first frame: translate its instruction (or, with ``--method imac``, repair it on frame
0'0) and build its subtask list, one backend batch per stage for a whole group of episodes (the runner
prepares ``batch_size`` at a time).

Each stage returns ``(live, failures)``: the episodes that go on to the next stage, and the ones that
failed this stage with the abort to record. What a stage measured stays in the episode's record
either way (a translation keeps its BERTScore when the subtask list then fails).

    live, failures = translate(stages, preps, run_batch)       # or repair(...) for --method imac
    live, more = build_subtask_lists(stages, live, run_batch)
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from taravln_local.backends.base import Generation
from taravln_local.bertscore import score_translations
from taravln_local.data.episode import Episode
from taravln_local.errors import EpisodeAborted
from taravln_local.messages import Conversation
from taravln_local.record import EpisodeRecord, generation_facts
from taravln_local.roles.translator import TRANSLATOR_FRAME
from taravln_local.roles.verifier import Verdict
from taravln_local.runner.episode_stages import Stages
from taravln_local.stages import REPAIR, STL, TRANSLATE

log = logging.getLogger(__name__)

#: one profiled backend call: (stage, conversations) -> one generation per conversation
RunBatch = Callable[[str, list[Conversation]], list[Generation]]


@dataclass
class Preparation:
    """An episode and the record it fills as it goes (created by the runner, one per episode)."""

    episode: Episode
    record: EpisodeRecord

    @classmethod
    def start(cls, episode: Episode) -> Preparation:
        return cls(episode, EpisodeRecord(episode.episode_id, episode.scene, before_instruction=episode.instruction,
                                          clean_instruction=episode.clean_instruction,
                                          warnings=list(episode.warnings)))


@dataclass
class Failure:
    """An episode that a stage could not finish."""

    prep: Preparation
    error: EpisodeAborted
    stage: str


def single_subtask(instruction: str) -> list[dict]:
    """``--stl_fallback single``: the whole instruction as one subtask, when the LLM gave no usable list."""
    return [{"step": 1, "subtask": instruction, "start_condition": "always",
             "end_condition": "the instruction is completed"}]


def stl_input(record: EpisodeRecord, protocol: str) -> str:
    """What the subtask-list builder is given.

    Faithful: the cleaned translation ("." when it was empty, as upstream) or, with the translator off,
    the original instruction (AgriVLN). Corrected: an empty translation falls back to the original.
    """
    after = record.after_instruction
    if after is None or (not after and protocol != "faithful"):
        return record.before_instruction
    return after


def translate(stages: Stages, preps: list[Preparation], run_batch: RunBatch) -> tuple[list[Preparation], list[Failure]]:
    """One translator batch. A seeing translator (``--translator_vision first_frame``) is shown each episode's
    frame 0'0, checked like a navigator's frame: one that cannot be sent fails its episode at this stage."""
    failures: list[Failure] = []
    if stages.translator.vision:
        preps, failures = with_first_frame(stages, preps, TRANSLATE, "translator: ")
        for f in failures:
            f.prep.record.translator_frame = TRANSLATOR_FRAME
    convs = [stages.translator.conversation(p.episode.episode_id, p.episode.instruction, _frame(stages, p))
             for p in preps]
    gens = run_batch(TRANSLATE, convs)
    live = []
    for p, gen in zip(preps, gens):
        rec = p.record
        rec.translator_generation = generation_facts(gen)
        if stages.translator.vision:
            rec.translator_frame, rec.translator_visual_tokens = TRANSLATOR_FRAME, _visual_tokens(gen)
        if gen.error:
            failures.append(Failure(p, EpisodeAborted(f"translator: {gen.error}", transient=gen.error_transient), TRANSLATE))
            continue
        tr = stages.translator.parse(gen.text)
        rec.after_instruction, rec.translator_thought = tr.after_instruction, tr.thought
        rec.translator_parsed, rec.translator_raw = tr.parsed, gen.text
        live.append(p)
    if stages.bertscorer is not None and live:
        score_translations(stages.bertscorer, [p.record for p in live])
    return live, failures


def _frame(stages: Stages, prep: Preparation) -> Path | None:
    return prep.episode.frame_path(TRANSLATOR_FRAME) if stages.translator.vision else None


def with_first_frame(stages: Stages, preps: list[Preparation], stage: str,
                     prefix: str = "") -> tuple[list[Preparation], list[Failure]]:
    """The episodes whose frame 0'0 can be sent, and a failure at ``stage`` (its reason after ``prefix``) for each
    one whose frame cannot: the seeing translator and IMAC's repair both show that frame."""
    ready, failures = [], []
    for p in preps:
        try:
            stages.check_frame(p.episode.frame_path(TRANSLATOR_FRAME))
        except EpisodeAborted as exc:
            error = _after_episode_id(exc, p.episode.episode_id, prefix) if prefix else exc
            failures.append(Failure(p, error, stage))
            continue
        ready.append(p)
    return ready, failures


def _after_episode_id(exc: EpisodeAborted, episode_id: str, prefix: str) -> EpisodeAborted:
    """``exc`` with ``prefix`` after the episode id the frame check starts its reason with: ``farm_1: translator:
    frames/frame_0'0.jpg: missing``, the id once (the record prefixes a reason with its id unless it has it)."""
    head = f"{episode_id}: "
    if exc.reason.startswith(head):
        return EpisodeAborted(f"{head}{prefix}{exc.reason[len(head):]}", transient=exc.transient)
    return EpisodeAborted(f"{prefix}{exc.reason}", transient=exc.transient)


def _visual_tokens(gen: Generation) -> int | None:
    """The one frame's visual tokens as the backend counted them (hf); None where it does not say."""
    counts = gen.extra.get("visual_tokens")
    return int(counts[0]) if isinstance(counts, list) and len(counts) == 1 else None


def repaired_text(verdict: Verdict, instruction: str, protocol: str) -> str:
    """The instruction the subtask list is built from after the repair.

    Faithful, as the authors' ``STL()`` reads ``IMAC_instruction.json``: the corrected text whenever the answer
    did not say ``None``/``None.`` -- formatted into the prompt, so a missing corrected text is the word
    ``None`` (Q34, Q35). Corrected: the corrected text only when the verdict changes something.
    """
    if not verdict.changes:
        return instruction
    return str(verdict.new_text) if protocol == "faithful" else verdict.new_text or instruction


def repair(stages: Stages, preps: list[Preparation], run_batch: RunBatch) -> tuple[list[Preparation], list[Failure]]:
    """IMAC's first call: the instruction and frame 0'0 to the VLM; its verdict gives ``after_instruction``
    (scored with BERTScore like a translation) and the record's ``repair``."""
    ready, failures = with_first_frame(stages, preps, REPAIR)
    convs = [stages.verifier.conversation(REPAIR, p.episode.episode_id, TRANSLATOR_FRAME, p.episode.instruction,
                                          p.episode.frame_path(TRANSLATOR_FRAME)) for p in ready]
    live = []
    for p, gen in zip(ready, run_batch(REPAIR, convs)):
        rec = p.record
        rec.checks, rec.subtask_rewrites = [], []  # an imac record has both lists, empty until a check is made
        if gen.error:
            rec.repair = {"mistake": None, "corrected_instruction": None, "decision_summary": None, "parsed": None,
                          "changed": None, "raw": None, "generation": generation_facts(gen)}
            failures.append(Failure(p, EpisodeAborted(f"repair: {gen.error}", transient=gen.error_transient), REPAIR))
            continue
        verdict = stages.verifier.parse(gen.text)
        rec.repair = {"mistake": verdict.mistake, "corrected_instruction": verdict.corrected,
                      "decision_summary": verdict.summary, "parsed": verdict.parsed, "changed": verdict.changes,
                      "raw": gen.text, "generation": generation_facts(gen)}
        rec.after_instruction = repaired_text(verdict, p.episode.instruction, stages.protocol)
        live.append(p)
    if stages.bertscorer is not None and live:
        score_translations(stages.bertscorer, [p.record for p in live])
    return live, failures


def build_subtask_lists(stages: Stages, preps: list[Preparation],
                        run_batch: RunBatch) -> tuple[list[Preparation], list[Failure]]:
    texts = [stl_input(p.record, stages.protocol) for p in preps]
    gens = run_batch(STL, [stages.stl_builder.conversation(p.episode.episode_id, t) for p, t in zip(preps, texts)])
    live, failures = [], []
    for p, gen, text in zip(preps, gens, texts):
        rec = p.record
        rec.stl_generation = generation_facts(gen)
        if gen.error:
            failures.append(Failure(p, EpisodeAborted(f"subtask list: {gen.error}", transient=gen.error_transient), STL))
            continue
        rec.stl_raw = gen.text
        try:
            stl = stages.stl_builder.parse(gen.text)
            rec.stl_parsed = True
        except EpisodeAborted as exc:
            rec.stl_parsed = False
            if stages.stl_fallback != "single":
                failures.append(Failure(p, exc, STL))
                continue
            log.warning("%s: subtask list unusable (%s); --stl_fallback single uses one subtask",
                        p.episode.episode_id, exc.reason)
            # a translation with no words left ("." in faithful mode) falls back to the original
            stl = single_subtask(text if re.search(r"[A-Za-z]", text) else p.episode.instruction)
            rec.stl_fallback_used = True
        rec.subtask_list, rec.subtask_count_stl = stl, len(stl)
        live.append(p)
    return live, failures
