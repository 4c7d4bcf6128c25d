"""``run``: one evaluation as four named steps -- plan, claim, execute (this rank's share), finish.

    from taravln_local.config.run_config import RunConfig, config_block
    from taravln_local.commands.run_command import run_evaluation
    results = run_evaluation(RunConfig(dataset="demo", output_path="out/demo", model="random"))

The steps (:class:`Run`), in the order resuming needs:

1. **plan** (:func:`plan_run`, then :meth:`Run.to_do` under the folder lock): the dataset, the episodes,
   the prompts and the config hash are fixed, and the folder is checked *before* any model loads, so a
   mismatched or busy folder fails in a second, not after minutes of loading weights;
2. **claim** (:meth:`Run.claim`): the backends are built, and only then is the folder claimed
   (``run_config.json`` written), so a command that fails to start leaves the folder as it was;
3. **execute** (:meth:`Run.execute`): the episode loop over this process's share of the to-do list;
4. **finish** (:meth:`Run.finish`): records folded and read back, ``results.json`` written (and, once,
   ``first_requests.json``: each stage's first request as the model got it), the table printed.

The output folder is used only through :class:`~taravln_local.outputs.run_folder.RunFolder`, and the world
(one process, or the ranks of ``torchrun`` / ``accelerate launch`` / SLURM) only through its collectives
(:mod:`taravln_local.data_parallel`), which are identities in one process: a step that must happen once runs
``on_main`` (rank 0, its value or its one-line error on every rank), one that every rank does runs
``on_every`` (an error on any rank ends every rank). Under a launcher rank 0 holds the folder lock and every
other rank its own; each rank runs ``todo[rank::world]`` into its own part file, and rank 0 folds them in.

``sweep`` runs many configs in one process through this same path, handing in models it already loaded:
``backends=`` (a function of the config giving the :class:`BackendPair`) and ``bertscorers=``
(``(model, layers) -> (scorer, reason)``). Models handed in belong to the caller, who closes them; models
this function builds itself it closes at the end of the run.

    run_evaluation(cfg, backends=pool.backends_for, bertscorers=pool.bertscorer)
"""

from __future__ import annotations

import logging
import os
import time
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from taravln_local.backends.base import BackendError
from taravln_local.backends.first_requests import first_requests, watch_pair
from taravln_local.bertscore import ScorerSource
from taravln_local.config.run_config import RunConfig, config_block
from taravln_local.data.dataset_root import resolve_dataset_root
from taravln_local.data.load import discover_episodes
from taravln_local.data_parallel import World, ranks
from taravln_local.errors import IncompleteRun, UsageError
from taravln_local.config.identity import config_hash
from taravln_local.config.methods import IMAC
from taravln_local.outputs.results import RunResults, build_results
from taravln_local.outputs.run_folder import RunFolder
from taravln_local.outputs.samples import RecordQueries
from taravln_local.outputs.table import format_table
from taravln_local.profiling import Profiler
from taravln_local.progress import ProgressBar
from taravln_local.roles.prompt_set import PromptSet
from taravln_local.roles.translator import FIRST_FRAME
from taravln_local.runner.backend_pair import (BackendPair, build_backends, check_pair, check_requests,
                                               refuse_blind_translator)
from taravln_local.runner.loop import Runner
from taravln_local.runner.wiring import generation_configs, wire_loop
from taravln_local.stages import ALL_STAGES, STAGES

log = logging.getLogger(__name__)

#: cfg -> the run's backends: what :func:`~taravln_local.runner.backend_pair.build_backends` does
BackendSource = Callable[[RunConfig], BackendPair]
#: the one-line errors a step on one rank passes to every rank (each ends the command: exit 2 or 3)
SHARED_ERRORS = (UsageError, BackendError, IncompleteRun)
OFFLINE_VARS = ("HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE", "HF_DATASETS_OFFLINE")


@dataclass
class RunPlan:
    """What a run is, fixed before the output folder is touched: dataset, episodes, prompts, identity."""

    root: Path
    all_ids: list[str]
    selected: list[str]
    prompts: PromptSet
    prompt_hashes: dict[str, str]
    run_hash: str
    resume: bool
    folder_config: dict[str, Any]  # what run_config.json holds
    written: dict[str, Any]  # cfg.to_dict(), made once: the hash, the folder's config and a sweep's check read it


def run_stages(cfg: RunConfig) -> tuple[str, ...]:
    """The stages this run's profile lists: the three of every run, and IMAC's two for ``--method imac``."""
    return ALL_STAGES if cfg.method == IMAC else STAGES


def plan_run(cfg: RunConfig) -> RunPlan:
    """Step 1: the dataset read, the episodes selected, the prompts and the config hash fixed."""
    root = resolve_dataset_root(cfg.dataset)
    all_ids = discover_episodes(root)
    selected = cfg.selection.select(all_ids)
    prompts = PromptSet()
    refuse_blind_translator(cfg)  # before anything is written
    check_requests(cfg, generation_configs(cfg))  # every model_arg in range, no top_k for server=openai
    prompt_hashes = prompts.hashes(cfg.principle_list, vision=cfg.translator_vision == FIRST_FRAME,
                                   imac=cfg.method == IMAC)
    located = {"dataset_path": str(root), "prompt_hashes": prompt_hashes}
    written = cfg.to_dict()
    return RunPlan(root, all_ids, selected, prompts, prompt_hashes, config_hash(written, located),
                   resume=cfg.resume, folder_config=config_block(written, root, prompt_hashes=prompt_hashes),
                   written=written)


def pending(plan: RunPlan, samples: RecordQueries, resume: bool) -> tuple[list[str], list[str]]:
    """``(to do, retried)``: the selected episodes minus those already in the folder's records, and among them
    the aborts a later run may not meet (a backend gave up, our code failed), which are run again. The one
    decision of what a run still has to do: ``run`` resumes by it, a sweep's finished check asks it too."""
    done = samples.latest_by_episode(plan.run_hash) if resume else {}
    retry = sorted(e for e in plan.selected if e in done and done[e].retry_on_resume)
    return [e for e in plan.selected if e not in done or e in retry], retry


def episodes_to_run(plan: RunPlan, samples: RecordQueries, resume: bool) -> list[str]:
    """:func:`pending`'s episodes to do, saying what a resume skips and retries."""
    todo, retry = pending(plan, samples, resume)
    if retry:
        log.info("resuming: retrying %d episodes a backend gave up on or an internal error stopped (%s%s)",
                 len(retry), ", ".join(retry[:5]), " ..." if len(retry) > 5 else "")
    if len(todo) < len(plan.selected):
        log.info("resuming: %d of %d episodes already done in %s", len(plan.selected) - len(todo),
                 len(plan.selected), samples.path)
    return todo


@dataclass
class Executed:
    """What :meth:`Run.execute` leaves for the results: the profile (pooled over the ranks) and the
    ``bertscore`` block (the encoder used, or why none was)."""

    profile: dict[str, Any]
    bertscore: dict[str, Any]
    first_requests: dict[str, Any]  # each stage's first request on this rank (backends/first_requests.py)


@dataclass
class Run:
    """One run's fixed parts -- config, plan, output folder, world -- with the steps after planning."""

    cfg: RunConfig
    plan: RunPlan
    folder: RunFolder
    world: World
    started: float

    def to_do(self) -> list[str]:
        """The episodes this run still has to run (rank 0, under the lock), after the folder check."""
        found = self.folder.run_log()  # opened (a partial last line cut) whether or not it is read
        if not self.plan.resume:  # the folder's old run is discarded at claim time: nothing to check
            return list(self.plan.selected)
        snapshot = found.snapshot()  # one read of the folder's records for both questions
        self.folder.check(self.plan.run_hash, self.plan.folder_config, True, snapshot)
        return episodes_to_run(self.plan, snapshot, True)

    def claim(self, source: BackendSource | None) -> BackendPair:
        """Step 2: the backends built on every rank (their model_args validated; under a launcher each rank
        loads its own replica) and asked whether they take the run's settings (a server detected as OpenAI's
        has no top_k), then the folder claimed once."""
        build = source or build_backends
        generation = generation_configs(self.cfg)

        def built(cfg: RunConfig) -> BackendPair:
            pair = build(cfg)
            try:
                check_pair(pair, generation)
            except BaseException:
                if source is None:  # ours: closed here; handed-in backends are the caller's
                    pair.close()
                raise
            return pair

        pair = BackendPair(*self.world.on_every(built, self.cfg,
                                                undo=None if source is not None else BackendPair.close))
        self.world.on_main(self.folder.claim, self.plan.run_hash, self.plan.folder_config, self.plan.resume)
        return pair

    def execute(self, todo: list[str], backends: BackendPair, owned: bool,
                bertscorers: ScorerSource | None) -> Executed:
        """Step 3: this process's share of ``todo`` through the episode loop, each record appended as it
        comes; ``owned`` backends are closed after it. Returns once every rank is done (the barrier)."""
        cfg, plan = self.cfg, self.plan
        watched = watch_pair(backends.navigator, backends.llm)
        parts = wire_loop(cfg, plan.root, plan.prompts, BackendPair(*watched), bertscorers)
        share = self.world.share(todo, len(plan.selected))
        progress = ProgressBar(total=share.total, already=share.already,
                               mode=cfg.progress if self.world.is_main else "off")
        writer = self.folder.writer(self.world.rank, self.world.world, plan.run_hash)
        profiler = Profiler(run_stages(cfg))
        try:
            Runner(parts.stages, cfg.batch_size, writer.append, profiler, progress.update,
                   fail_fast=cfg.fail_fast).run(share.mine, load=parts.load)
        finally:
            progress.close()
            if owned:  # handed-in backends are the caller's
                backends.close()
        return Executed(self.world.pooled_profile(profiler), parts.bertscore, first_requests(*watched))

    def finish(self, backends: BackendPair, executed: Executed) -> RunResults:
        """Step 4 (rank 0): the part files folded in, every selected episode's record read back, the results
        written and printed."""
        cfg, plan = self.cfg, self.plan
        self.folder.fold()  # none in one process; the samples file is read afresh, so this sees the fold
        done = self.folder.done(plan.run_hash)
        missing = [e for e in plan.selected if e not in done]  # a rank that lost work
        if missing:
            raise IncompleteRun(f"after merging the ranks' part files {len(missing)} selected episodes have no "
                                f"record ({', '.join(missing[:10])}{' ...' if len(missing) > 10 else ''}); "
                                "the same command runs them")
        wanted = set(plan.selected)
        records = [r for eid, r in done.items() if eid in wanted]
        config = config_block(cfg, plan.root, hash=plan.run_hash, command="run")
        results = build_results(
            records, config=config, prompt_hashes=plan.prompt_hashes, profile=executed.profile,
            started=self.started, complexity=cfg.complexity, limit=cfg.limit, backends=backends.describe(),
            bertscore=executed.bertscore, n_selected=len(plan.selected), n_in_dataset=len(plan.all_ids),
        )
        self.folder.write_results(results)
        self.folder.write_first_requests(plan.run_hash, executed.first_requests)
        if cfg.export_upstream:
            self.folder.export_upstream(records)
        print(format_table(results))
        return results


def run_evaluation(cfg: RunConfig, backends: BackendSource | None = None,
                   bertscorers: ScorerSource | None = None) -> RunResults:
    """Run and evaluate; raises :class:`IncompleteRun` (exit 3) after writing the results when some episode
    hit an internal error. ``backends`` / ``bertscorers``: models the caller loaded and closes (see above)."""
    started = time.time()
    if cfg.offline:
        os.environ.update(dict.fromkeys(OFFLINE_VARS, "1"))
    world = ranks(SHARED_ERRORS)
    if not world.is_main:  # one voice: rank 0 logs, prints and shows progress; the others only say errors
        logging.getLogger("taravln_local").setLevel(logging.ERROR)
    run = Run(cfg, plan_run(cfg), RunFolder(cfg.output_path), world, started)
    with ExitStack() as held:
        world.on_every(held.enter_context, run.folder.lock("run", world.rank))
        todo = world.on_main(run.to_do)  # one list, made once: every rank takes its share of the same order
        pair = run.claim(backends)
        executed = run.execute(todo, pair, owned=backends is None, bertscorers=bertscorers)
        results = world.on_main(run.finish, pair, executed)
    n_internal = results.n_samples.internal_errors
    if n_internal:
        raise IncompleteRun(f"{n_internal} episodes hit an internal error (a bug, not the model or the data; "
                            "tracebacks in the log above); the same command retries them")
    return results
