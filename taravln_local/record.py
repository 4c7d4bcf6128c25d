"""One episode's record: the single shape an episode has from the runner to every report.

Its life: the runner creates an :class:`EpisodeRecord` for every episode it is given (also one that
fails to load) and fills it as the episode goes -- translation, BERTScore, subtask list, one
:class:`StepRecord` per decision -- then either scores it (:meth:`EpisodeRecord.set_score`) or
aborts it (:meth:`EpisodeRecord.abort`), keeping everything measured up to that point.
:class:`~taravln_local.outputs.samples.SamplesFile` writes it as one line of ``samples_a2a.jsonl``
(:meth:`EpisodeRecord.to_json`); ``score`` reads it back (:meth:`EpisodeRecord.from_json`) or builds
it from the authors' layout, and re-scores it with the same :meth:`set_score`; ``aggregate``,
``results.json``, the table and the authors'-layout export read its attributes.

    rec = EpisodeRecord("farm_1", "farm", before_instruction="go to the barrel")
    rec.steps.append(StepRecord("0'0", "[FORWARD]", state="Subtask NO.1 keeps state of doing"))
    rec.set_score(score_episode(labels, rec.predictions(), log, 2, -1.0))
    line = rec.to_json()                      # the samples_a2a.jsonl object
    assert EpisodeRecord.from_json(line) == rec

The JSON field names are a contract (docs/outputs.md): fields are only ever added.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Any

from taravln_local.data.episode import scene_of
from taravln_local.errors import EpisodeAborted
from taravln_local.stages import ABORT_STAGES, SCORE

if TYPE_CHECKING:  # annotations only: a record is read by reports and scoring without backend code, and
    # importing protocol/ runs its scoring, which imports this module
    from taravln_local.backends.base import Generation
    from taravln_local.protocol.episode_score import EpisodeScore

OK = "ok"
ABORTED = "aborted"

# Facts a backend reports per answer (``Generation.extra``) that belong in the record: a navigator
# answer cut at the token limit (finish_reason "length") must be visible; raw texts are kept elsewhere.
# ``cached``: the answer was reused from an earlier variant of a sweep (backends/answer_cache.py).
# ``refused_facts``: server facts of the wrong type or size, recorded as unknown (backends/server_facts.py).
# ``sample_seed``: the seed a sampled answer drew with, from (seed, episode, stage, step) (sample_seeds.py).
GENERATION_FACTS = ("finish_reason", "visual_tokens", "tries", "retry_reasons", "served_model", "guided",
                    "prefix_cached_tokens", "replaced_code_points", "truncated_chars", "oom_batch_size",
                    "cached", "refused_facts", "sample_seed")


#: record fields a run writes only when it uses them (--method imac): every other run's lines stay as they were
WRITTEN_WHEN_SET = ("repair", "checks", "subtask_rewrites")


def generation_facts(gen: Generation) -> dict[str, Any]:
    """Token counts and the :data:`GENERATION_FACTS` of one ``Generation``."""
    facts = {"prompt_tokens": gen.prompt_tokens, "completion_tokens": gen.completion_tokens}
    facts.update({k: gen.extra[k] for k in GENERATION_FACTS if k in gen.extra})
    return facts


@dataclass
class StepRecord:
    """One decision: the frame time (``S'T``), the parsed answer, its judge once scored, and facts."""

    time: str
    action: str | None
    state: str | None = None
    thought: str | None = None
    judge: str | None = None  # "True" / "False" once scored
    latency_s: float | None = None
    raw: str | None = None  # the answer as the backend returned it (``<think>`` removed)
    generation: dict[str, Any] = field(default_factory=dict)  # see generation_facts()

    def to_json(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> StepRecord:
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in names})


@dataclass
class EpisodeRecord:
    episode_id: str
    scene: str
    status: str = OK  # "ok" | "aborted"
    abort_reason: str | None = None
    abort_stage: str | None = None  # load | translate | stl | decide | score
    upstream_exception: str | None = None  # what the authors' code raises here (faithful)
    abort_transient: bool | None = None  # a backend gave up: a resumed run tries the episode again
    abort_internal: bool | None = None  # our code failed (a bug, not the model or the data): retried on resume
    # --- evaluation (None while unscored or when aborted)
    type: str | None = None  # valid_stop | deviation | no_stop
    stop_t: float | None = None
    SR: int | None = None
    NE: float | int | None = None
    ISR: list[int] | None = None  # [done, total]
    RNE: float | None = None
    ne_branch: str | None = None
    decided_at: float | None = None
    path_length: Any = None
    label_stop_time: float | None = None
    protocol: str | None = None
    protocol_variant: str | None = None
    # --- decisions
    n_decision_calls: int = 0  # VLM calls actually made
    n_decision_calls_upstream: int | None = None  # calls the authors' loop makes, when known exactly
    n_decision_calls_upstream_range: list[int] | None = None  # [at least, at most] the authors' loop makes
    end_reason: str | None = None  # horizon | third_stop | decided | aborted | upstream
    # --- instruction and translation
    before_instruction: str | None = None  # what the model read (--instruction_field)
    clean_instruction: str | None = None  # A2A-MI: info.json "instruction" when a mistake-injected field was read
    after_instruction: str | None = None
    translator_thought: str | None = None
    translator_parsed: bool | None = None
    translator_raw: str | None = None
    translator_generation: dict[str, Any] | None = None
    translator_frame: str | None = None  # --translator_vision first_frame: the frame the translator saw ("0'0")
    translator_visual_tokens: int | None = None  # that frame's visual tokens (hf; None where unknown, openai)
    bertscore_f1: float | None = None  # translation vs before_instruction
    bertscore_f1_clean: float | None = None  # A2A-MI: translation vs clean_instruction (how much was repaired)
    bertscore_f1_mistaken: float | None = None  # A2A-MI: before_instruction vs clean_instruction (the mistake's cost)
    # --- subtask list and states
    stl_raw: str | None = None
    stl_parsed: bool | None = None  # False: the answer held no usable list (aborted, or --stl_fallback single)
    stl_generation: dict[str, Any] | None = None
    subtask_list: list[Any] | None = None
    stl_fallback_used: bool = False
    subtask_count: int | None = None  # the count used for the low/high split
    subtask_count_source: str | None = None  # "label" | "stl"
    subtask_count_label: int | None = None
    subtask_count_stl: int | None = None
    state_log: list[dict[str, Any]] | None = None
    state_rejections: list[dict[str, Any]] = field(default_factory=list)
    # --- IMAC-AgriVLN (--method imac; written only when set, docs/outputs.md): the repair answer, every check
    # answer, every rewrite of a subtask's text in the list
    repair: dict[str, Any] | None = None
    checks: list[dict[str, Any]] | None = None
    subtask_rewrites: list[dict[str, Any]] | None = None
    steps: list[StepRecord] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)  # non-fatal dataset findings for this episode
    config_hash: str | None = None
    # keys this version does not know (a newer writer's), kept so a rewrite loses nothing
    unknown: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)

    # ------------------------------------------------------------------ state
    @property
    def ok(self) -> bool:
        return self.status == OK

    def predictions(self) -> list[tuple[str, str | None]]:
        """``(time, action)`` in decision order: what the evaluator judges."""
        return [(s.time, s.action) for s in self.steps]

    def abort(self, exc: EpisodeAborted, stage: str) -> None:
        """Mark aborted at ``stage``; what was measured before (translation, steps, ...) stays."""
        if stage not in ABORT_STAGES:
            raise ValueError(f"unknown abort stage {stage!r}; expected one of {ABORT_STAGES}")
        exc = exc.for_episode(self.episode_id)
        self.status, self.abort_reason, self.abort_stage = ABORTED, exc.reason, stage
        self.upstream_exception = exc.upstream_exception
        self.abort_transient = exc.transient or None
        self.abort_internal = exc.internal or None
        self.clear_score()

    @property
    def retry_on_resume(self) -> bool:
        """Aborted for a reason a later run may not meet: a backend gave up, or our code failed."""
        return bool(self.abort_transient or self.abort_internal)

    @property
    def rescorable(self) -> bool:
        """Whether ``score`` may score this record again: it finished its stages (ok, or aborted only by
        the evaluator). An episode aborted while loading or running keeps its abort."""
        return self.ok or self.abort_stage == SCORE

    def clear_score(self) -> None:
        for name in _SCORE_FIELDS:
            setattr(self, name, None)
        for step in self.steps:
            step.judge = None

    def set_score(self, score: EpisodeScore) -> None:
        """Copy an ``EpisodeScore`` in: status ok, the metrics, one judge per step."""
        if len(score.judges) != len(self.steps):
            raise ValueError(f"{self.episode_id}: {len(score.judges)} judges for {len(self.steps)} steps")
        self.status, self.abort_reason, self.abort_stage = OK, None, None
        self.upstream_exception, self.abort_transient, self.abort_internal = None, None, None
        self.type, self.stop_t, self.SR, self.NE = score.type, score.stop_t, score.SR, score.NE
        self.ISR = [score.ISR[0], score.ISR[1]]
        self.RNE, self.ne_branch, self.decided_at = score.RNE, score.ne_branch, score.decided_at
        self.path_length, self.label_stop_time = score.path_length, score.label_stop_time
        self.protocol, self.protocol_variant = score.protocol, score.variant
        for step, judge in zip(self.steps, score.judges):
            step.judge = judge

    def set_subtask_counts(self, label_count: int | None, complexity: str) -> None:
        """The count the low/high split uses: ``label`` / ``stl`` / ``auto`` (labelled when present)."""
        self.subtask_count_label = label_count
        stl = self.subtask_count_stl
        if complexity == "stl" or (complexity == "auto" and label_count is None):
            self.subtask_count, self.subtask_count_source = stl, ("stl" if stl is not None else None)
        else:
            self.subtask_count = label_count
            self.subtask_count_source = "label" if label_count is not None else None

    # ------------------------------------------------------------------- JSON
    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in fields(self):
            if f.name == "unknown" or (f.name in _VISION_FIELDS and self.translator_frame is None):
                continue
            if f.name in WRITTEN_WHEN_SET and getattr(self, f.name) is None:
                continue
            value = getattr(self, f.name)
            out[f.name] = [s.to_json() for s in value] if f.name == "steps" else value
        out.update({k: v for k, v in self.unknown.items() if k not in out})
        return out

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> EpisodeRecord:
        """A record from one JSONL object; missing fields take their defaults (older files)."""
        if not isinstance(data, dict) or not isinstance(data.get("episode_id"), str):
            raise ValueError("a samples record must be an object with a string episode_id")
        names = {f.name for f in fields(cls)} - {"unknown"}
        kwargs = {k: v for k, v in data.items() if k in names}
        kwargs.setdefault("scene", scene_of(data["episode_id"]))
        steps = kwargs.get("steps") or []
        if not isinstance(steps, list) or not all(isinstance(s, dict) for s in steps):
            raise ValueError(f"{data['episode_id']}: steps must be a list of objects")
        kwargs["steps"] = [StepRecord.from_json(s) for s in steps]
        for name in ("state_rejections", "warnings"):
            if kwargs.get(name) is None:
                kwargs.pop(name, None)
        record = cls(**kwargs)
        record.unknown = {k: v for k, v in data.items() if k not in names}
        return record


# written only for a translator that saw a frame (--translator_vision first_frame): every other record's line
# stays as it was before the vision translator existed
_VISION_FIELDS = ("translator_frame", "translator_visual_tokens")
_SCORE_FIELDS = ("type", "stop_t", "SR", "NE", "ISR", "RNE", "ne_branch", "decided_at", "path_length",
                 "label_stop_time", "protocol", "protocol_variant")
