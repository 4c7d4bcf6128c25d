"""``OUT/results.json`` (lm-eval-like) and ``OUT/profile.json``: the run's summary, built and read here.

Built from the per-episode records only (:func:`build_results`), so ``score`` (recomputing from a JSONL or
the authors' layout) and ``run`` produce the same file shape. Read only through :class:`RunResults`, the
typed form of the file (as :class:`~taravln_local.record.EpisodeRecord` is of one samples line): the
table, ``report``, ``sweep`` and ``score`` read its fields by name, never the dict.

    results = RunResults.read(Path("out/demo"))   # ResultsFileError (one line) when it cannot be used
    results.group("all").SR, results.n_samples.aborted, results.config.hash
    results.profile.decide.calls if results.profile else None
    results.spans("all").SR.low if results.intervals else None   # 95% intervals (absent from older files)
    RunResults.from_json(data).to_json() == data  # exact: same keys, same order, unknown keys kept

The JSON field names are a contract (README, "Outputs"): fields are only ever added.
"""

from __future__ import annotations

import logging
import subprocess
import sys
import time
from dataclasses import MISSING, dataclass, field, fields
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import taravln_local
from taravln_local.actions import ACTIONS
from taravln_local.config.run_config import RunConfig
from taravln_local.errors import UsageError
from taravln_local.outputs.atomic_file import write_atomically
from taravln_local.outputs.json_block import JsonBlock, ShapeError, json_key
from taravln_local.outputs.json_file import JsonFileError, read_json_file
from taravln_local.outputs.layout import RESULTS_NAME, FolderLayout
from taravln_local.protocol.aggregate import aggregate
from taravln_local.protocol.bootstrap import BOOTSTRAP, DEFAULT_RESAMPLES, DEFAULT_SEED, LEVEL
from taravln_local.protocol.intervals import SR_INTERVAL, NonFiniteValue, intervals_by_group
from taravln_local.record import EpisodeRecord
from taravln_local.stages import ALL_STAGES, CHECK, DECIDE, REPAIR, STL, TRANSLATE
from taravln_local.text_safety import dumps, non_finite_paths

log = logging.getLogger(__name__)

OVERALL = "all"  # the group of every episode
SPLITS = ("low", "high")  # the complexity groups; every other group is a scene
_RUN_FIELDS = {f.name: f for f in fields(RunConfig)}


def _run_default(name: str) -> Any:
    """``run``'s own default for a config key a results file may lack (taken from RunConfig, not re-typed)."""
    f = _RUN_FIELDS[name]
    if f.default is MISSING:
        return field(default_factory=f.default_factory)
    return field(default=f.default)


# ------------------------------------------------------------------------------------------ blocks
@dataclass
class BranchMetrics(JsonBlock):
    """NE over the episodes of one ``ne_branch`` ('length' and 'speed' are on different scales)."""

    NE: float | None = None
    n: int = 0


@dataclass
class GroupMetrics(JsonBlock):
    """One entry of ``results``: ``all``, a scene, ``low`` or ``high`` (see ``protocol/aggregate.py``)."""

    SR: float | None = None
    NE: float | None = None
    ISR: float | None = None
    ISR_counts: list[float] | None = None  # [sum done, sum total]
    bertscore_f1: float | None = None
    bertscore_f1_clean: float | None = None
    bertscore_f1_mistaken: float | None = None
    n: int = 0  # scored episodes
    aborted: int = 0
    NE_by_branch: dict[str, BranchMetrics] | None = None  # ``all`` only, when some episode has a branch


@dataclass
class MetricSpan(JsonBlock):
    """One metric's 95% interval in ``intervals`` (``protocol.bootstrap.MetricInterval.to_json``): the point is
    the ``results`` float itself; ``resamples`` and ``seed`` are null for a closed form (Wilson)."""

    point: float | None = None
    low: float | None = None
    high: float | None = None
    stderr: float | None = None
    method: str | None = None
    n: int = 0
    resamples: int | None = None
    seed: int | None = None


@dataclass
class GroupSpans(JsonBlock):
    """One entry of ``intervals`` (same keys as ``results``); a metric is null where its group has no value.
    ``SR`` is the interval named by ``SR_interval`` (Wilson); the bootstrap one is kept as ``SR_bootstrap``."""

    SR: MetricSpan | None = None
    SR_bootstrap: MetricSpan | None = None
    NE: MetricSpan | None = None
    ISR: MetricSpan | None = None
    bertscore_f1: MetricSpan | None = None
    bertscore_f1_clean: MetricSpan | None = None
    bertscore_f1_mistaken: MetricSpan | None = None
    SR_interval: str | None = None

    def metric(self, name: str) -> MetricSpan | None:
        """``SR``, ``NE``, ``ISR``, ``bertscore_f1``, ``bertscore_f1_clean`` or ``bertscore_f1_mistaken``."""
        return getattr(self, name)


@dataclass
class IntervalMethod(JsonBlock):
    """``interval_method``: how every interval of ``intervals`` was made, so that anyone can make it again."""

    SR: str = SR_INTERVAL
    others: str = BOOTSTRAP
    level: float = LEVEL
    seed: int = DEFAULT_SEED
    resamples: int = DEFAULT_RESAMPLES


@dataclass
class SampleCounts(JsonBlock):
    """``n-samples``: episodes in the dataset, selected, scored, aborted; ``limit`` when ``--limit`` cut them."""

    original: int | None = None
    selected: int | None = None
    effective: int | None = None
    aborted: int | None = None
    internal_errors: int | None = None
    limit: int | None = None


@dataclass
class AbortedEpisode(JsonBlock):
    """One line of ``aborted``; ``kind`` is internal | transient | outcome."""

    episode_id: str | None = None
    reason: str | None = None
    stage: str | None = None
    upstream_exception: str | None = None
    kind: str | None = None


@dataclass
class CallTotals(JsonBlock):
    """``calls``: decision calls made and the authors' loop's, answers cut or unparsed (see :func:`call_totals`)."""

    n_decision_calls: int = 0
    n_decision_calls_ok: int = 0
    n_decision_calls_upstream: int | None = None
    n_decision_calls_upstream_range: list[int] | None = None  # [at least, at most]
    n_answers_cut_at_token_limit: dict[str, int] = field(default_factory=dict)  # per stage
    parse_failures: dict[str, int] = field(default_factory=dict)  # per stage
    n_translator_parse_failures: int = 0
    n_stl_fallbacks: int = 0
    # --method imac only (absent from every other run's file): IMAC's calls, and the list rewrites they made
    n_repair_calls: int | None = None
    n_check_calls: int | None = None
    n_check_calls_ok: int | None = None
    n_check_calls_upstream: int | None = None  # one per decided frame in the authors' loop
    n_check_calls_upstream_range: list[int] | None = None
    n_instructions_repaired: int | None = None
    n_subtask_rewrites: int | None = None


@dataclass
class ScoreSource(JsonBlock):
    """``config.source`` of a ``score`` output: what was scored (our folder, or the authors' ``runs/<exp>``)."""

    layout: str | None = None  # "samples" | "upstream"
    runs_path: str | None = None
    config_hash: str | None = None
    run_config: ResultsConfig | None = None  # our folder's run config, when it had one
    exp: str | None = None  # the authors' experiment folder name


@dataclass
class ResultsConfig(JsonBlock):
    """``config``: everything that determines the outputs, with its ``hash``. Typed here are the keys readers
    use; the rest are kept as read. A key the file lacks is None, except those readers always took ``run``'s
    default for (translator, principles, complexity)."""

    hash: str | None = None
    command: str | None = None  # "run" | "score"
    dataset_path: str | None = None
    label: str | None = None
    protocol: str | None = None
    protocol_variant: str | None = None
    complexity: str = _run_default("complexity")
    model: str | None = None
    model_args: str | None = None
    llm_model: str | None = None
    llm_model_args: str | None = None
    translator: str | bool = True  # absent: on (RunConfig leaves it unset until the method resolves it: tara, on)
    method: str | None = None  # tara | agrivln | imac; absent from files written before --method
    principles: str | list[str] = _run_default("principles")
    instruction_field: str | None = None  # A2A-MI: what the model read; absent (None) in runs from before it
    translator_vision: str | None = None  # written only when set (first_frame): absent means off
    guided: str | bool | None = None
    scenes: str | list[str] | None = None
    episodes: str | list[str] | None = None
    limit: int | None = None
    follow_links: bool | None = None
    prompt_hashes: dict[str, Any] | None = None  # run_config.json's copy of the config carries them
    source: ScoreSource | None = None  # ``score`` only

    @property
    def guided_on(self) -> bool:
        return self.guided in ("on", True)


@dataclass
class BertScoreInfo(JsonBlock):
    """``bertscore``: whether it was computed (and why not), and with what encoder."""

    enabled: bool | None = None
    reason: str | None = None
    model: str | None = None
    hash: str | None = None


@dataclass
class Spread(JsonBlock):
    p50: float | None = None
    p95: float | None = None
    mean: float | None = None
    total: float | None = None


@dataclass
class StageProfile(JsonBlock):
    """One stage of ``profile`` (``profiling.StageStats.to_dict``); ``decide`` also has the authors' call count."""

    calls: int = 0
    cached_calls: int = 0  # answers a sweep reused: no model call
    batches: int = 0
    prompt_tokens: int = 0
    completion_tokens: int = 0
    prefix_cached_tokens: int = 0
    prefix_built_tokens: int = 0
    latency_s: Spread = field(default_factory=Spread)
    latency_kind: str | None = None  # measured | amortized | mixed
    amortized_per_call_s: float | None = None
    batch_wall_s: Spread = field(default_factory=Spread)
    batch_seconds: float = 0.0
    prefill_s: float | None = None
    decode_s: float | None = None
    ttft_s: Spread | None = None
    tokens_per_s: float | None = None
    prompt_tokens_per_s: float | None = None
    n_decision_calls_upstream: int | None = None
    n_decision_calls_upstream_range: list[int] | None = None
    n_calls_upstream: int | None = None  # ``check``: the authors' loop's check calls (one per decided frame)
    n_calls_upstream_range: list[int] | None = None


@dataclass
class Profile(JsonBlock):
    """``profile`` (also ``profile.json``): per stage, then wall time, memory, device; a launched run adds
    ``world_size`` and each rank's own profile (with its ``rank``)."""

    rank: int | None = None
    translate: StageProfile | None = None
    stl: StageProfile | None = None
    decide: StageProfile | None = None
    repair: StageProfile | None = None  # --method imac only
    check: StageProfile | None = None  # --method imac only
    wall_s: float | None = None
    peak_memory_bytes: dict[str, int | None] | None = None
    device: str | None = None
    world_size: int | None = None
    ranks: list[Profile] | None = None

    def stage(self, name: str) -> StageProfile | None:
        """``translate``, ``stl``, ``decide``, ``repair`` or ``check`` (None where the run made no such row)."""
        if name not in ALL_STAGES:
            raise ValueError(f"unknown stage {name!r}; expected one of {ALL_STAGES}")
        return getattr(self, name)


class ResultsFileError(UsageError):
    """``results.json`` cannot be used: one line. ``missing`` tells "no file" (an unfinished run) apart."""

    def __init__(self, message: str, missing: bool = False):
        super().__init__(message)
        self.missing = missing


@dataclass
class RunResults(JsonBlock):
    """The whole of ``results.json``. ``results`` and ``config`` are required; every other block may be
    absent from an older or a hand-made file (then its default)."""

    results: dict[str, GroupMetrics]
    config: ResultsConfig
    complexity_source: str | None = None  # label | stl | mixed | none
    unsplit: int = 0  # episodes in neither low nor high
    intervals: dict[str, GroupSpans] | None = None  # same groups as ``results``; absent from older files
    interval_method: IntervalMethod | None = None
    n_samples: SampleCounts = field(default_factory=SampleCounts, metadata=json_key("n-samples"))
    aborted: list[AbortedEpisode] = field(default_factory=list)
    calls: CallTotals = field(default_factory=CallTotals)
    backends: dict[str, dict[str, Any] | None] | None = None
    bertscore: BertScoreInfo | None = None
    prompt_hashes: dict[str, Any] | None = None
    versions: dict[str, Any] | None = None
    profile: Profile | None = None
    date: str | None = None
    total_evaluation_time_seconds: float | None = None
    runs_path: str | None = None  # ``score``: the folder it read

    @classmethod
    def from_json(cls, data: object, where: str = "") -> RunResults:
        if not isinstance(data, dict) or not isinstance(data.get("results"), dict) \
                or not isinstance(data.get("config"), dict):
            raise ShapeError(where or RESULTS_NAME, "has no 'results' and 'config' blocks")
        return super().from_json(data, where)

    @classmethod
    def read(cls, folder: Path) -> RunResults:
        """``folder``'s ``results.json``; :class:`ResultsFileError` (one line naming the folder) when it is
        missing, unreadable, not JSON or of the wrong shape."""
        path = FolderLayout(Path(folder)).results
        try:
            data = read_json_file(path)  # regular files only, size-capped, depth-safe
        except FileNotFoundError:
            raise ResultsFileError(f"{folder}: no {RESULTS_NAME} (a run that has not finished, or not an "
                                   "output folder)", missing=True) from None
        except JsonFileError as exc:
            raise ResultsFileError(f"{folder}: {RESULTS_NAME} cannot be read ({exc})") from None
        try:
            return cls.from_json(data)
        except RecursionError:  # blocks nested as deep as the JSON reader allows (``profile.ranks`` in ranks ...)
            raise ResultsFileError(f"{folder}: {RESULTS_NAME} nests its blocks deeper than any run writes") from None
        except ShapeError as exc:
            detail = str(exc) if exc.path == RESULTS_NAME else f"{RESULTS_NAME}: {exc}"
            raise ResultsFileError(f"{folder}: {detail}") from None

    def group(self, name: str) -> GroupMetrics | None:
        """One block of ``results`` (``all``, ``low``, ``high`` or a scene), or None."""
        return self.results.get(name)

    def spans(self, name: str) -> GroupSpans | None:
        """One block of ``intervals`` (a group of ``results``), or None (also for an older file without them)."""
        return self.intervals.get(name) if self.intervals is not None else None

    def scene_names(self) -> list[str]:
        """The scene groups, in file order (the writer puts the authors' scenes first)."""
        return [k for k in self.results if k != OVERALL and k not in SPLITS]

    def groups_json(self) -> dict[str, Any]:
        """``results`` as written: what the report compares with a fresh aggregation."""
        return {name: g.to_json() for name, g in self.results.items()}



def versions() -> dict[str, Any]:
    """Package versions without importing heavy libraries that the run did not already load."""
    from importlib import metadata

    out: dict[str, Any] = {"taravln_local": taravln_local.__version__, "python": sys.version.split()[0]}
    for dist in ("torch", "transformers", "accelerate", "bitsandbytes", "bert-score", "httpx", "pillow"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    try:
        repo = Path(__file__).resolve().parents[2]
        out["git_hash"] = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True,
                                         text=True, timeout=5).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        out["git_hash"] = None
    return out


def call_totals(records: list[EpisodeRecord]) -> dict[str, Any]:
    """Decision calls made, and what the authors' loop would have made for the same scored episodes.

    ``n_decision_calls_upstream`` is exact (None when early termination hid how many the authors' loop
    would have made); ``n_decision_calls_upstream_range`` always bounds it: ``[at least, at most]``.
    """
    ok = [r for r in records if r.ok]
    ranges = []
    for r in ok:
        if r.n_decision_calls_upstream_range is not None:
            ranges.append(r.n_decision_calls_upstream_range)
        else:  # a record of the authors' layout, or an older file: the calls made are the loop's
            n = r.n_decision_calls_upstream if r.n_decision_calls_upstream is not None else r.n_decision_calls
            ranges.append([n, n])
    lo, hi = sum(x[0] for x in ranges), sum(x[1] for x in ranges)
    return {
        "n_decision_calls": sum(r.n_decision_calls for r in records),
        "n_decision_calls_ok": sum(r.n_decision_calls for r in ok),
        "n_decision_calls_upstream": lo if lo == hi else None,
        "n_decision_calls_upstream_range": [lo, hi],
        "n_answers_cut_at_token_limit": answers_cut(records),
        "parse_failures": parse_failures(records),
        "n_translator_parse_failures": sum(1 for r in records if r.translator_parsed is False),
        "n_stl_fallbacks": sum(1 for r in records if r.stl_fallback_used),
        **imac_totals(records, ranges),
    }


def uses_imac(records: list[EpisodeRecord]) -> bool:
    """Whether any record holds IMAC's calls (a ``--method imac`` run, or its re-score)."""
    return any(r.repair is not None or r.checks is not None for r in records)


def imac_totals(records: list[EpisodeRecord], ranges: list[list[int]]) -> dict[str, Any]:
    """IMAC's call counts, only for a run that made them. The authors' loop checks every frame it decides, so
    its check calls are its decision calls (``ranges``, over the scored records)."""
    if not uses_imac(records):
        return {}
    lo, hi = sum(x[0] for x in ranges), sum(x[1] for x in ranges)
    return {
        "n_repair_calls": sum(1 for r in records if r.repair is not None and r.repair.get("raw") is not None),
        "n_check_calls": sum(len(r.checks or []) for r in records),
        "n_check_calls_ok": sum(len(r.checks or []) for r in records if r.ok),
        "n_check_calls_upstream": lo if lo == hi else None,
        "n_check_calls_upstream_range": [lo, hi],
        "n_instructions_repaired": sum(1 for r in records if r.repair is not None and r.repair.get("changed")),
        "n_subtask_rewrites": sum(len(r.subtask_rewrites or []) for r in records),
    }


def answers_cut(records: list[EpisodeRecord]) -> dict[str, int]:
    """Answers that ran into ``max_new_tokens`` (finish_reason "length"), per stage."""
    def cut(facts: dict[str, Any] | None) -> bool:
        return bool(facts) and facts.get("finish_reason") == "length"

    out = {TRANSLATE: sum(cut(r.translator_generation) for r in records),
           STL: sum(cut(r.stl_generation) for r in records),
           DECIDE: sum(cut(s.generation) for r in records for s in r.steps)}
    if uses_imac(records):
        out[REPAIR] = sum(cut((r.repair or {}).get("generation")) for r in records)
        out[CHECK] = sum(cut(c.get("generation")) for r in records for c in r.checks or [])
    return out


def parse_failures(records: list[EpisodeRecord]) -> dict[str, int]:
    """Answers the parsers could not use, per stage: a translation without <after_instruction>, a
    subtask list without a usable list, a decision without one of the four actions or without a state."""
    out = {TRANSLATE: sum(1 for r in records if r.translator_parsed is False),
           STL: sum(1 for r in records if r.stl_parsed is False),
           DECIDE: sum(1 for r in records for s in r.steps if s.action not in ACTIONS or s.state is None)}
    if uses_imac(records):  # IMAC's: an answer without <mistake>, or a mistake without its corrected text
        out[REPAIR] = sum(1 for r in records if r.repair is not None and r.repair.get("parsed") is False)
        out[CHECK] = sum(1 for r in records for c in r.checks or [] if c.get("parsed") is False)
    return out


def interval_blocks(records: list[EpisodeRecord], complexity: str, seed: int = DEFAULT_SEED,
                    resamples: int = DEFAULT_RESAMPLES) -> dict[str, Any]:
    """``intervals`` and ``interval_method`` as JSON: :func:`~taravln_local.protocol.intervals.intervals_by_group`
    over the same groups as ``results``. An ok record holding a NaN or infinite metric is refused (one line):
    such a value must never reach a mean."""
    try:
        by_group = intervals_by_group(records, complexity, seed, resamples)
    except NonFiniteValue as exc:
        raise UsageError(f"cannot summarise the run: {exc}") from None
    method = IntervalMethod(seed=seed, resamples=resamples)
    return {"intervals": {name: g.to_json() for name, g in by_group.items()}, "interval_method": method.to_json()}


def build_results(records: list[EpisodeRecord], *, config: dict[str, Any], prompt_hashes: dict[str, str],
                  profile: dict[str, Any] | None, started: float, complexity: str, limit: int | None = None,
                  backends: dict[str, Any] | None = None, bertscore: dict[str, Any] | None = None,
                  n_selected: int | None = None, n_in_dataset: int | None = None,
                  runs_path: str | None = None) -> RunResults:
    """``config`` is the whole config block (with ``hash``, ``command`` and ``dataset_path``); ``runs_path``
    (``score``: the folder it read) is written last. The file is assembled as JSON and read back, so a
    built :class:`RunResults` is exactly what a later :meth:`RunResults.read` of it gives."""
    spans = interval_blocks(records, complexity)  # first: it refuses a record no mean may include
    agg = aggregate(records, complexity)
    aborted = [r for r in records if not r.ok]
    totals = call_totals(records)
    if profile is not None:  # the authors' call count beside the calls made (a copy: the caller's stays)
        profile = {**profile, "decide": {**profile["decide"],
                                         "n_decision_calls_upstream": totals["n_decision_calls_upstream"],
                                         "n_decision_calls_upstream_range": totals["n_decision_calls_upstream_range"]}}
        if CHECK in profile and "n_check_calls_upstream_range" in totals:
            profile[CHECK] = {**profile[CHECK], "n_calls_upstream": totals["n_check_calls_upstream"],
                              "n_calls_upstream_range": totals["n_check_calls_upstream_range"]}
    data = {
        "results": agg["results"],
        "complexity_source": agg["complexity_source"],
        "unsplit": agg["unsplit"],
        **spans,
        "n-samples": {
            "original": n_in_dataset if n_in_dataset is not None else len(records),
            "selected": n_selected if n_selected is not None else len(records),
            "effective": len(records) - len(aborted),
            "aborted": len(aborted),
            "internal_errors": sum(1 for r in aborted if r.abort_internal),
            "limit": limit,
        },
        "aborted": [{"episode_id": r.episode_id, "reason": r.abort_reason, "stage": r.abort_stage,
                     "upstream_exception": r.upstream_exception,
                     "kind": "internal" if r.abort_internal else "transient" if r.abort_transient else "outcome"}
                    for r in aborted],
        "calls": totals,
        "config": config,
        "backends": backends,
        "bertscore": bertscore,
        "prompt_hashes": prompt_hashes,
        "versions": versions(),
        "profile": profile,
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "total_evaluation_time_seconds": round(time.time() - started, 3),
    }
    if runs_path is not None:
        data["runs_path"] = runs_path
    return RunResults.from_json(data)


def write_json(path: Path, data: Any) -> None:
    """``data`` as indented JSON at ``path``, written beside it and renamed into place (atomic). A NaN or an
    infinity is written as null (``text_safety.dumps``: never the bare ``NaN`` / ``Infinity`` JSON has not),
    and named in a warning: no number a user gives can be one (they are range-checked first), so one here is
    something a library computed."""
    odd = non_finite_paths(data)
    if odd:
        log.warning("WARNING: %s: non-finite numbers written as null: %s%s", path.name, ", ".join(odd[:10]),
                    " ..." if len(odd) > 10 else "")
    write_atomically(path, dumps(data, indent=2, default=str))


def write_results(out: Path, results: RunResults) -> None:
    """``results.json``, and ``profile.json`` when the run has a profile (``score`` has none)."""
    out.mkdir(parents=True, exist_ok=True)
    layout = FolderLayout(out)
    write_json(layout.results, results.to_json())
    if results.profile is not None:
        write_json(layout.profile, results.profile.to_json())
