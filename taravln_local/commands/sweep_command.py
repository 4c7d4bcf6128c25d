"""``sweep``: every variant of an experiment file in one process, each model loaded once, then the report.

    python -m taravln_local.eval sweep --config eval/ablation_principles.toml --dataset /data/A2A
    python -m taravln_local.eval sweep --config eval/comparison.toml --output_path out/cmp --variants random,fixed

Each variant is a ``run`` (:func:`taravln_local.commands.run_command.run_evaluation`, the same code path: folder lock,
identity check, resume, results) into ``<output_path>/<slug of its name>``; the sweep hands it the models
from one :class:`~taravln_local.sweep.models.ModelPool`, so a model that several rows use is loaded once,
and a translation or subtask list that several rows share is computed once. At the end ``report`` runs over
every variant that has results, into ``<output_path>/report``.

A variant whose folder already holds its finished run -- ``results.json`` under the same config hash and
episode selection, every selected episode done, none to retry -- is not run again: no model is loaded for
it, its ``results.json`` (and the profile in it) is kept, and its table is printed. A finished sweep run
again therefore loads nothing and asks no model anything. Any other variant resumes as ``run`` does.

``seeds = [0, 1]`` in the file (or ``--seeds 0,1``) runs each variant once per seed, into
``<slug>/seed-<k>``: each repeat is a variant of its own here (kept when finished, resumed otherwise, one
line when it fails), and the report folds a variant's repeats into one row (:mod:`taravln_local.report.seed_rows`).
Greedy translations and subtask lists do not depend on the seed, so the repeats share them (computed once).

Command-line options other than ``--config``, ``--output_path``, ``--variants``, ``--seeds`` and ``--report`` are
``run``'s options and apply to every variant (they win over the file): ``--dataset /mnt/A2A``,
``--limit 5``, ``--guided off``...

A variant that fails does not stop the sweep. Every variant is checked before anything runs (an unknown
key, a bad value: exit 2, nothing run); after that, a variant that cannot run -- its backend cannot be
built, its folder is busy or holds another config, its episodes are not in the dataset -- is reported in
one line and the sweep goes on with the next; variants needing a backend that failed to build fail at once
with the same line, without a second attempt. The report covers the variants that have results.

Exit codes: as ``run``'s, explained once in docs/commands.md ("Exit codes"); a summary line ends the output
when some variant could not run.
"""

from __future__ import annotations

import logging
import sys
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from taravln_local.backends.base import BackendError
from taravln_local.config.run_config import RunConfig
from taravln_local.config.fields import ON_OFF, check_fields, option, split_list
from taravln_local.errors import IncompleteRun, UsageError
from taravln_local.outputs.results import ResultsFileError, RunResults
from taravln_local.outputs.run_folder import RunFolder
from taravln_local.outputs.table import format_table
from taravln_local.commands.run_command import pending, plan_run, run_evaluation
from taravln_local.report.build import write_report
from taravln_local.report.inputs import comparable_key, read_inputs
from taravln_local.stages import STL, TRANSLATE
from taravln_local.sweep.experiment import DERIVED, REPORT_FOLDER, Variant, load_experiment, parse_seeds
from taravln_local.sweep.models import ModelPool

log = logging.getLogger(__name__)

#: results.json config keys that decide which episodes a run covers (not part of the config hash)
SELECTION_KEYS = ("scenes", "episodes", "limit")


@dataclass
class SweepConfig:
    config: str = option(None, "experiment file (TOML/JSON): shared run options and one [[variant]] table per row")
    output_path: str | None = option(None, "root folder: one folder per variant (the slug of its name) and report/ "
                                     "(default: output_path in the file)")
    variants: str | None = option(None, "run only these variants: names or folder names, comma-separated",
                                  takes="list")
    seeds: str | None = option(None, "run each variant once per seed, into <variant>/seed-<k> (e.g. 0,1,2; "
                               "wins over seeds in the file); report folds a variant's seeds into one row",
                               takes="list")
    report: bool = option(True, "write the report over all variants at the end", form=ON_OFF)

    def __post_init__(self) -> None:
        check_fields(self, ("config",))

    @property
    def variant_list(self) -> list[str] | None:
        return split_list(self.variants) or None

    @property
    def seed_list(self) -> list[int] | None:
        return parse_seeds("--seeds", self.seeds)


#: ``sweep``'s own options (SweepConfig's fields)
SWEEP_OPTIONS = tuple(f.name for f in fields(SweepConfig))
#: RunConfig options ``sweep`` does not take for its variants: its own, and those a variant's name sets
#: (``label``); every other RunConfig option given to ``sweep`` applies to all its variants
NOT_FOR_VARIANTS = tuple(dict.fromkeys(SWEEP_OPTIONS + tuple(DERIVED)))


@dataclass
class VariantOutcome:
    variant: Variant
    status: str  # "ran" | "kept" (already finished) | "incomplete" (internal errors) | "failed"

    @property
    def has_results(self) -> bool:
        return self.status in ("ran", "kept", "incomplete")


def select_variants(variants: list[Variant], wanted: list[str] | None) -> list[Variant]:
    if not wanted:
        return variants
    by = {v.name: v for v in variants} | {v.slug: v for v in variants}  # a row's name picks all its seeds
    unknown = [w for w in wanted if w not in by]
    if unknown:
        raise UsageError(f"--variants: no variant named {', '.join(map(repr, unknown))}; the variants are "
                         f"{', '.join(dict.fromkeys(v.slug for v in variants))}")
    chosen = {by[w].slug for w in wanted}
    return [v for v in variants if v.slug in chosen]


def finished_results(cfg: RunConfig) -> RunResults | None:
    """The folder's ``results.json`` when it already is this config's finished run (see the module
    docstring), else None. Raises what planning the run raises (an unreadable dataset, unknown episodes),
    which ``run`` would raise too."""
    if not cfg.resume:
        return None
    folder = RunFolder(cfg.output_path)
    try:
        results = folder.read_results()
    except ResultsFileError:
        return None  # nothing finished here (checked first: planning repeats run's --limit warning)
    config = results.config
    if config.command != "run":
        return None
    plan = plan_run(cfg)
    if config.hash != plan.run_hash:
        return None
    written = plan.written
    if any(getattr(config, k) != written[k] for k in SELECTION_KEYS):
        return None
    if results.n_samples.internal_errors:
        return None
    todo, _ = pending(plan, folder.read_log(), resume=True)  # what `run` would do here: nothing, or not finished
    return None if todo else results


def write_reports(inputs: list[Path], output_path: Path) -> list[Path]:
    """``report`` over the variants' folders: one report when they share a protocol, variant and dataset (the
    report refuses to mix them in one table), else one per group in ``output_path/<protocol>-<variant>[-k]``.
    Returns the ``index.html`` paths."""
    groups: dict[tuple, list] = {}
    for run in read_inputs(inputs) if inputs else []:
        groups.setdefault(comparable_key(run), []).append(run)
    # a sweep over A2A-MI's fields is one experiment: its method tables come one per instruction field
    if len(groups) == 1:
        return [write_report(next(iter(groups.values())), output_path, group_by="instruction_field")]
    names: dict[str, int] = {}
    out = []
    for (protocol, variant, _), runs in groups.items():
        name = f"{protocol}-{variant}"
        names[name] = names.get(name, 0) + 1
        folder = name if names[name] == 1 else f"{name}-{names[name]}"
        out.append(write_report(runs, output_path / folder, group_by="instruction_field"))
    return out


def _flag_value(value: Any) -> str:
    """A command-line value as it was typed: a switch as on/off."""
    return ("on" if value else "off") if isinstance(value, bool) else str(value)


def _error(line: str) -> None:
    print(f"error: {line}", file=sys.stderr, flush=True)


def _reused_line(results: RunResults) -> str | None:
    profile = results.profile
    stages = {s: profile.stage(s) if profile is not None else None for s in (TRANSLATE, STL)}
    reused = {s: st.cached_calls for s, st in stages.items() if st is not None and st.cached_calls}
    if not reused:
        return None
    return ("answers reused from earlier variants of this sweep (no model call, not in the latency figures): "
            + ", ".join(f"{s} {n}" for s, n in reused.items()))


def run_sweep(cfg: SweepConfig, overrides: dict[str, Any] | None = None) -> list[VariantOutcome]:
    """Run the experiment; raises :class:`UsageError` (exit 2) or :class:`IncompleteRun` (exit 3) at the end
    when some variant could not run or hit internal errors (see the module docstring)."""
    experiment = load_experiment(cfg.config, cfg.output_path, overrides, cfg.seed_list)
    variants = select_variants(experiment.variants, cfg.variant_list)
    if overrides:
        log.info("for every variant, from the command line: %s",
                 ", ".join(f"--{k} {_flag_value(v)}" for k, v in sorted(overrides.items())))
    log.info("sweep %s: %d variant%s into %s", experiment.path, len(variants), "" if len(variants) == 1 else "s",
             experiment.output_path)
    outcomes, todo = _keep_finished(variants)
    outcomes.update(_run_variants(todo))
    ordered = [outcomes[v.key] for v in variants]
    report_failed = cfg.report and not _report(ordered, experiment.output_path / REPORT_FOLDER)
    _summary(experiment, ordered)
    _raise_for(ordered, report_failed)
    return ordered


def _keep_finished(variants: list[Variant]) -> tuple[dict[str, VariantOutcome], list[Variant]]:
    """The variants whose folder already holds their finished run (kept, their table printed) or that cannot
    be planned (failed, one line each), by slug; and the variants left to run, in order."""
    outcomes: dict[str, VariantOutcome] = {}
    todo: list[Variant] = []
    for v in variants:
        try:
            kept = finished_results(v.config)
        except (UsageError, BackendError) as exc:
            outcomes[v.key] = VariantOutcome(v, "failed")
            _error(f"variant {v.name!r}: {exc}")
            continue
        if kept is None:
            todo.append(v)
            continue
        outcomes[v.key] = VariantOutcome(v, "kept")
        log.info("variant %r: already finished in %s (config %s): nothing to run, results.json kept",
                 v.name, v.config.output_path, kept.config.hash)
        print(f"== {v.name} ({v.config.output_path}, finished earlier)")
        print(format_table(kept))
    return outcomes, todo


def _run_variants(todo: list[Variant]) -> dict[str, VariantOutcome]:
    """Each variant through ``run_evaluation`` with the models of one pool; a failure is one line and the
    sweep goes on. Every backend is closed once its last variant has run, and all are at the end."""
    outcomes: dict[str, VariantOutcome] = {}
    pool = ModelPool([v.config for v in todo])
    try:
        for i, v in enumerate(todo):
            print(f"== {v.name} ({v.config.output_path}) [{i + 1}/{len(todo)}]", flush=True)
            try:
                outcomes[v.key] = _run_variant(v, pool)
            finally:
                pool.done_with(i)
    finally:
        pool.close()
    return outcomes


def _run_variant(v: Variant, pool: ModelPool) -> VariantOutcome:
    try:
        results = run_evaluation(v.config, backends=pool.backends_for, bertscorers=pool.bertscorer)
    except (UsageError, BackendError) as exc:
        _error(f"variant {v.name!r}: {exc}")
        return VariantOutcome(v, "failed")
    except IncompleteRun as exc:
        _error(f"variant {v.name!r}: {exc}")
        return VariantOutcome(v, "incomplete")
    line = _reused_line(results)
    if line:
        print(line)
    return VariantOutcome(v, "ran")


def _report(ordered: list[VariantOutcome], output_path: Path) -> bool:
    """``report`` over the variants that have results; False when it failed (said in one line)."""
    inputs = [Path(o.variant.config.output_path) for o in ordered if o.has_results]
    if not inputs:
        return True
    try:
        for index in write_reports(inputs, output_path):
            print(f"report: {index}")
    except UsageError as exc:
        _error(f"report: {exc}")
        return False
    return True


def _raise_for(ordered: list[VariantOutcome], report_failed: bool) -> None:
    """The sweep's exit: UsageError (2) when a variant could not run or the report failed, IncompleteRun (3)
    when every variant ran but some hit internal errors."""
    failed = [o for o in ordered if o.status == "failed"]
    if failed or report_failed:
        what = [f"{len(failed)} of {len(ordered)} variants could not run ({', '.join(o.variant.key for o in failed)})"
                ] if failed else []
        raise UsageError("; ".join(what + (["the report failed"] if report_failed else [])) +
                         "; the lines above say why; the same command runs what is missing")
    incomplete = [o for o in ordered if o.status == "incomplete"]
    if incomplete:
        raise IncompleteRun(f"{len(incomplete)} variants have episodes that hit an internal error "
                            f"({', '.join(o.variant.key for o in incomplete)}); the same command retries them")


def _summary(experiment: Any, outcomes: list[VariantOutcome]) -> None:
    words = {"ran": "done", "kept": "done earlier", "incomplete": "internal errors", "failed": "FAILED"}
    width = max((len(o.variant.key) for o in outcomes), default=0)
    print(f"sweep {experiment.path}: {sum(o.has_results for o in outcomes)} of {len(outcomes)} variants have "
          f"results under {experiment.output_path}")
    for o in outcomes:
        print(f"  {words[o.status]:<15} {o.variant.key:<{width}}  {o.variant.name}")
