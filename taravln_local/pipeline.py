"""``run``: wire a RunConfig into data, backends, roles, the runner and the outputs.

    from taravln_local.config import RunConfig
    from taravln_local.pipeline import run_evaluation
    results = run_evaluation(RunConfig(dataset="demo", output_path="out/demo", model="random"))

Order matters for resuming: the config hash is fixed (prompts and dataset path included), the output
folder locked and checked *before* any model loads, so a mismatched or busy folder fails in a second, not
after minutes of loading weights; and the folder is claimed (``run_config.json`` written) only once the
backends are built, so a command that fails to start leaves the folder as it was.

``sweep`` runs many configs in one process through this same path, handing in models it already loaded:
``backends=`` (a function of the config giving the navigator and translator/STL backends) and
``bertscorers=`` (``(model, layers) -> (scorer, reason)``). Models handed in belong to the caller, who
closes them; models this function builds itself it closes at the end of the run.

    run_evaluation(cfg, backends=pool.backends_for, bertscorers=pool.bertscorer)

Under a launcher (``torchrun --nproc_per_node N -m taravln_local.eval run ...``, ``accelerate launch``, SLURM)
the same steps run on every rank (``data_parallel.py``): rank 0 holds the folder lock, every other rank
its own ``.taravln.rank<r>.lock``; rank 0 alone checks the folder, makes the to-do list, claims the folder
and folds in part files a killed run left; each rank loads its own replica and runs ``todo[rank::world]``
into ``samples.rank<r>.jsonl``; after the last collective rank 0 merges by episode id (``outputs/part_files.py``)
and writes the results with the profile pooled and per rank. A one-line error on any rank ends every rank.
"""

from __future__ import annotations

import logging
import os
import time
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from taravln_local.backends.base import Backend, BackendError, GenerationConfig, parse_model_args
from taravln_local.backends.registry import create_backend
from taravln_local.config import RunConfig
from taravln_local.data_parallel import SingleProcess, TorchRanks, ranks
from taravln_local.data.episode import scene_of
from taravln_local.errors import IncompleteRun, UsageError
from taravln_local.identity import config_hash
from taravln_local.outputs.results import build_results, write_results
from taravln_local.outputs.folder_identity import check_output_folder, claim_output_folder
from taravln_local.outputs.folder_lock import LOCK_FILE, FolderLock, rank_lock_name
from taravln_local.outputs.part_files import RunLog, fold_part_files, missing_episodes, part_path
from taravln_local.outputs.samples import RecordQueries, SamplesFile
from taravln_local.outputs.table import format_table
from taravln_local.profiling import Profiler, ranked_summary
from taravln_local.progress import ProgressBar
from taravln_local.record import EpisodeRecord
from taravln_local.runner.loop import Runner, Stages
from taravln_local.stages import DECIDE, LANGUAGE_STAGES, STL, TRANSLATE

log = logging.getLogger(__name__)

#: cfg -> (navigator backend, translator/STL backend or None): what :func:`build_backends` does
BackendSource = Callable[[RunConfig], "tuple[Backend, Backend | None]"]
#: (model, layers) -> (scorer or None, reason when None): what ``bertscore.load_bertscorer`` does
BertScorerSource = Callable[[Any, Any], "tuple[Any, str | None]"]
Ranks = "SingleProcess | TorchRanks"

OFFLINE_VARS = ("HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE", "HF_DATASETS_OFFLINE")


def select_episodes(all_ids: list[str], cfg: RunConfig) -> list[str]:
    ids = list(all_ids)
    if cfg.scene_list:
        ids = [e for e in ids if scene_of(e) in cfg.scene_list]
    if cfg.episode_list:
        missing = [e for e in cfg.episode_list if e not in all_ids]
        if missing:
            raise UsageError(f"--episodes: not in the dataset: {', '.join(missing)}")
        wanted = set(cfg.episode_list)
        ids = [e for e in ids if e in wanted]
    if cfg.limit is not None:
        log.warning("WARNING: --limit %d runs only the first %d episodes. "
                    "Use it for testing only; the results are NOT comparable to the paper.", cfg.limit, cfg.limit)
        ids = ids[: cfg.limit]
    if not ids:
        raise UsageError("no episodes selected (check --scenes / --episodes)")
    return ids


@dataclass(frozen=True)
class BackendRequest:
    """One backend a run needs: its registry name, its parsed ``--model_args`` and the stages it serves."""

    name: str
    args: dict[str, str]
    stages: frozenset[str]


def backend_requests(cfg: RunConfig) -> tuple[BackendRequest, BackendRequest | None]:
    """(the navigator's backend, a separate translator/STL backend or None: then the navigator's serves them,
    unless it is an action policy, which needs no language at all)."""
    nav_args = parse_model_args(cfg.model_args)
    if cfg.model == "random":
        nav_args.setdefault("seed", str(cfg.seed))
    if cfg.llm_model:
        return (BackendRequest(cfg.model, nav_args, frozenset({DECIDE})),
                BackendRequest(cfg.llm_model, parse_model_args(cfg.llm_model_args), LANGUAGE_STAGES))
    stages = frozenset({DECIDE, STL} | ({TRANSLATE} if cfg.translator == "on" else set()))
    return BackendRequest(cfg.model, nav_args, stages), None


def build_backends(cfg: RunConfig) -> tuple[Backend, Backend | None]:
    """(navigator backend, translator/STL backend or None for action policies)."""
    nav, llm = backend_requests(cfg)
    navigator = create_backend(nav.name, nav.args, nav.stages)
    if llm is not None:
        return navigator, create_backend(llm.name, llm.args, llm.stages)
    return navigator, (navigator if navigator.needs_language else None)


def generation_configs(cfg: RunConfig) -> dict[str, GenerationConfig]:
    """Per stage: the token budget, the seed, and with ``--guided on`` the stage's answer grammar."""
    from taravln_local.answer_grammar import ANSWER_FORMATS

    budget = {TRANSLATE: cfg.llm_max_new_tokens, STL: cfg.llm_max_new_tokens, DECIDE: cfg.max_new_tokens}
    return {stage: GenerationConfig(max_new_tokens=n, seed=cfg.seed,
                                    answer_format=ANSWER_FORMATS[stage] if cfg.guided == "on" else None)
            for stage, n in budget.items()}


def _bertscorer(cfg: RunConfig, uses_translator: bool,
                source: BertScorerSource | None = None) -> tuple[Any, dict[str, Any]]:
    if not uses_translator or cfg.bertscore == "off":
        return None, {"enabled": False, "reason": "translator off" if not uses_translator else "--bertscore off"}
    if source is None:
        from taravln_local.bertscore import load_bertscorer as source

    scorer, reason = source(cfg.bertscore_model, cfg.bertscore_layers)
    if scorer is None:
        log.warning("BERTScore disabled for this run: %s", reason)
        return None, {"enabled": False, "reason": reason}
    return scorer, {"enabled": True, **scorer.describe()}


@dataclass
class RunPlan:
    """What a run is, fixed before the output folder is touched: dataset, episodes, prompts, identity."""

    root: Path
    all_ids: list[str]
    selected: list[str]
    prompts: Any
    prompt_hashes: dict[str, str]
    run_hash: str

    def folder_config(self, cfg: RunConfig) -> dict[str, Any]:
        """What ``run_config.json`` holds."""
        return {**cfg.to_dict(), "dataset_path": str(self.root), "prompt_hashes": self.prompt_hashes}


def plan_run(cfg: RunConfig) -> RunPlan:
    from taravln_local.data.dataset_root import resolve_dataset_root
    from taravln_local.data.load import discover_episodes
    from taravln_local.roles.prompt_set import PromptSet

    root = resolve_dataset_root(cfg.dataset)
    all_ids = discover_episodes(root)
    selected = select_episodes(all_ids, cfg)
    prompts = PromptSet()
    prompt_hashes = prompts.hashes(cfg.principle_list)
    run_hash = config_hash(cfg.to_dict(), {"dataset_path": str(root), "prompt_hashes": prompt_hashes})
    return RunPlan(root, all_ids, selected, prompts, prompt_hashes, run_hash)


def episodes_to_run(plan: RunPlan, samples: RecordQueries, resume: bool) -> list[str]:
    """The selected episodes minus those already in the samples file; aborts a later run may not meet
    (a backend gave up, our code failed) are run again."""
    done = samples.latest_by_episode(plan.run_hash) if resume else {}
    retry = sorted(e for e in plan.selected if e in done and done[e].retry_on_resume)
    if retry:
        log.info("resuming: retrying %d episodes a backend gave up on or an internal error stopped (%s%s)",
                 len(retry), ", ".join(retry[:5]), " ..." if len(retry) > 5 else "")
    todo = [e for e in plan.selected if e not in done or e in retry]
    if len(todo) < len(plan.selected):
        log.info("resuming: %d of %d episodes already done in %s", len(plan.selected) - len(todo),
                 len(plan.selected), samples.path)
    return todo


def run_evaluation(cfg: RunConfig, backends: BackendSource | None = None,
                   bertscorers: BertScorerSource | None = None) -> dict[str, Any]:
    """Run and evaluate; raises :class:`IncompleteRun` (exit 3) after writing the results when some episode
    hit an internal error. ``backends`` / ``bertscorers``: models the caller loaded and closes (see above).

    Under a launcher (``torchrun``, ``accelerate launch``) every rank runs this same function on its share
    of the episodes and rank 0 merges them (module ``data_parallel``, ``outputs/part_files.py``)."""
    started = time.time()
    if cfg.offline:
        for var in OFFLINE_VARS:
            os.environ[var] = "1"
    world = ranks()
    if not world.is_main:  # one voice: rank 0 logs, prints and shows progress; the others only say errors
        logging.getLogger("taravln_local").setLevel(logging.ERROR)
    plan = plan_run(cfg)
    out = Path(cfg.output_path)
    with ExitStack() as held:
        _on_every(world, lambda: held.enter_context(
            FolderLock(out, "run", name=LOCK_FILE if world.is_main else rank_lock_name(world.rank))))
        results = _run_in_folder(cfg, plan, out, started, backends, bertscorers, world)
    n_internal = results["n-samples"]["internal_errors"]
    if n_internal:
        raise IncompleteRun(f"{n_internal} episodes hit an internal error (a bug, not the model or the data; "
                            "tracebacks in the log above); the same command retries them once it is fixed")
    return results


# ------------------------------------------------------------------------- steps shared by the ranks
_SHARED_ERRORS = (UsageError, BackendError, IncompleteRun)


def _raise(error: tuple[str, str]) -> None:
    kind, text = error
    raise {e.__name__: e for e in _SHARED_ERRORS}[kind](text)


def _on_main(world: Ranks, step: Callable[[], Any]) -> Any:
    """``step()`` on rank 0; its value -- or the one-line error it raised -- on every rank."""
    if world.world == 1:
        return step()
    outcome: Any = None
    if world.is_main:
        try:
            outcome = ("ok", step())
        except _SHARED_ERRORS as exc:
            outcome = ("error", (type(exc).__name__, str(exc)))
    kind, value = world.broadcast(outcome)
    if kind == "error":
        _raise(value)
    return value


def _on_every(world: Ranks, step: Callable[[], Any], undo: Callable[[Any], None] | None = None) -> Any:
    """``step()`` on every rank; when it raised a one-line error on any rank, every rank raises the first
    (in rank order), after ``undo(value)`` where its own step had succeeded."""
    if world.world == 1:
        return step()
    value, error = None, None
    try:
        value = step()
    except _SHARED_ERRORS as exc:
        error = (type(exc).__name__, str(exc))
    errors = [e for e in world.gather(error) if e is not None]
    if errors:
        if error is None and undo is not None:
            undo(value)
        _raise(errors[0])
    return value


def _close_backends(pair: tuple[Backend, Backend | None]) -> None:
    navigator_backend, llm_backend = pair
    navigator_backend.close()
    if llm_backend is not None and llm_backend is not navigator_backend:
        llm_backend.close()


def _run_in_folder(cfg: RunConfig, plan: RunPlan, out: Path, started: float,
                   backends: BackendSource | None = None,
                   bertscorers: BertScorerSource | None = None,
                   world: Ranks | None = None) -> dict[str, Any]:
    from taravln_local.data.load import load_episode
    from taravln_local.data.validate import check_frame_readable
    from taravln_local.protocol.revisions import revision
    from taravln_local.roles.navigator import Navigator
    from taravln_local.roles.subtask_state import SubtaskTracker
    from taravln_local.roles.subtasks import SubtaskListBuilder
    from taravln_local.roles.translator import Translator

    world = world or SingleProcess()
    resume = cfg.resume == "on"
    run_log = RunLog(out) if world.is_main else None  # samples_a2a.jsonl + what ranks of a killed run left

    def what_to_run() -> list[str]:
        if not resume:  # the folder's old run is discarded at claim time: nothing to check, nothing done
            return list(plan.selected)
        found = run_log.snapshot()  # one read of the folder's records for both questions
        check_output_folder(out, plan.run_hash, plan.folder_config(cfg), resume, found)
        return episodes_to_run(plan, found, resume)

    todo = _on_main(world, what_to_run)  # one list, made once: every rank takes its slice of the same order
    mine = todo[world.rank::world.world]

    # model_args are validated here; under a launcher each rank loads its own replica (cuda:<local_rank>)
    navigator_backend, llm_backend = _on_every(world, lambda: (backends or build_backends)(cfg),
                                               undo=None if backends is not None else _close_backends)

    def claim() -> None:
        claim_output_folder(out, plan.run_hash, plan.folder_config(cfg), resume)
        fold_part_files(out)  # a killed launched run's records join the samples file before new ones

    _on_main(world, claim)
    mode, prompts = cfg.protocol, plan.prompts
    rev = revision(cfg.protocol_variant)  # its decide horizon and missing-state rule (docs/evaluator.md §5)
    translator = Translator(prompts, cfg.principle_list, mode) if cfg.translator == "on" else None
    uses_translator = llm_backend is not None and translator is not None
    bertscorer, bertscore_info = _bertscorer(cfg, uses_translator, bertscorers)
    stages = Stages(
        navigator_backend=navigator_backend, llm_backend=llm_backend,
        translator=translator if llm_backend is not None else None,
        stl_builder=SubtaskListBuilder(prompts, mode), navigator=Navigator(prompts, mode),
        tracker_factory=lambda stl, eid: SubtaskTracker(stl, mode, episode_id=eid, none_keeps=rev.state_none_keeps),
        check_frame=lambda path: check_frame_readable(path, root=plan.root, follow_links=cfg.follow_links),
        generation=generation_configs(cfg),
        protocol=cfg.protocol, variant=cfg.protocol_variant, early_stop=cfg.early_stop == "on",
        bertscorer=bertscorer, complexity=cfg.complexity, stl_fallback=cfg.stl_fallback,
    )
    profiler = Profiler()
    selected = plan.selected
    if world.world == 1:
        samples = run_log.samples
        progress = ProgressBar(total=len(selected), already=len(selected) - len(todo), mode=cfg.progress)
    else:
        samples = SamplesFile(part_path(out, world.rank))
        log.info("data parallel: %d ranks share %d episodes; the progress bar shows rank 0's %d",
                 world.world, len(todo), len(mine))
        progress = ProgressBar(total=len(mine), mode=cfg.progress if world.is_main else "off")

    def on_record(record: EpisodeRecord) -> None:
        record.config_hash = plan.run_hash
        samples.append(record)

    try:
        Runner(stages, cfg.batch_size, on_record, profiler, progress.update, fail_fast=cfg.fail_fast).run(
            mine, load=lambda eid: load_episode(plan.root, eid, mode == "corrected", follow_links=cfg.follow_links,
                                                horizon=rev.horizon, instruction_field=cfg.instruction_field))
    finally:
        progress.close()
        if backends is None:  # ours to close; handed-in backends are the caller's
            _close_backends((navigator_backend, llm_backend))

    # the barrier: every rank's records are in its part file once every rank has sent its profile
    profiles = world.gather((profiler.stages, profiler.summary()))

    def finish() -> dict[str, Any]:
        fold_part_files(out)  # none with one process; SamplesFile reads its path afresh, so this sees the fold
        done = run_log.samples.latest_by_episode(plan.run_hash)
        missing = missing_episodes(selected, done) if world.world > 1 else []
        if missing:
            raise IncompleteRun(f"after merging the ranks' part files {len(missing)} selected episodes have no "
                                f"record ({', '.join(missing[:10])}{' ...' if len(missing) > 10 else ''}); "
                                "the same command runs them")
        wanted = set(selected)
        records = [r for eid, r in done.items() if eid in wanted]
        config = {**cfg.to_dict(), "dataset_path": str(plan.root), "hash": plan.run_hash, "command": "run"}
        results = build_results(
            records, config=config, prompt_hashes=plan.prompt_hashes,
            profile=profiles[0][1] if world.world == 1 else ranked_summary(profiles), started=started,
            complexity=cfg.complexity, limit=cfg.limit,
            backends={"navigator": navigator_backend.describe(),
                      "llm": llm_backend.describe() if llm_backend is not None else None},
            bertscore=bertscore_info, n_selected=len(selected), n_in_dataset=len(plan.all_ids),
        )
        write_results(out, results)
        if cfg.export_upstream:
            from taravln_local.outputs.upstream import export_run

            export_run(records, out / "runs" / "taravln_local")
        print(format_table(results))
        return results

    return _on_main(world, finish)
