"""``score``: recompute every metric on a CPU from finished runs, ours or the authors'.

``--runs`` is either one of our output folders (its ``samples_a2a.jsonl``) or the authors' ``runs/<exp>``
folder (``{place}_{id}/{predict,log,STL}.json``). Both become :class:`~taravln_local.record.EpisodeRecord`
objects and go through the same :func:`~taravln_local.protocol.scoring.score_record` the runner uses, so
scoring our folder with the run's settings gives back the run's records field for field:

- an episode the run aborted while loading or running stays aborted with its reason (its steps are
  not a finished episode); one aborted by the evaluator is scored again;
- the authors' layout needs ``info.json`` and ``label.json`` only -- no frames, since the authors'
  evaluator never reads them; a missing or corrupt file aborts that episode with a reason, and an
  empty run folder (``home.py`` leaves one after a label error) is aborted with the label problem;
  an episode our ``--export_upstream`` marked aborted stays aborted (``upstream.SIDECAR``);
- the output folder is never the folder being read, nor a folder ``run`` owns;
- ``results.json`` says what was scored: the run's config hash and prompt hashes, or the authors' folder.

    python -m taravln_local.eval score --dataset DIR --runs runs/qualitative_experiment --output_path OUT
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from taravln_local.bertscore import BertScorer, score_translations, scorer_for_run
from taravln_local.config.run_config import config_block
from taravln_local.config.fields import check_fields, option, split_list, written_config
from taravln_local.config.sections import DatasetOptions, OutputOptions, ScoringOptions, SelectionOptions
from taravln_local.data.dataset_root import resolve_dataset_root
from taravln_local.data.episode import SCENES, scene_of
from taravln_local.data.load import discover_episodes, load_episode
from taravln_local.data.selection import EpisodeSelection
from taravln_local.errors import EpisodeAborted, UsageError
from taravln_local.config.identity import score_hash
from taravln_local.outputs.folder_lock import FolderLock
from taravln_local.outputs.json_block import ShapeError
from taravln_local.outputs.layout import CONFIG_NAME
from taravln_local.outputs.results import ResultsConfig, ResultsFileError, RunResults, build_results
from taravln_local.outputs.run_folder import RunFolder
from taravln_local.outputs.table import format_table
from taravln_local.outputs.upstream import read_upstream_episode
from taravln_local.protocol.scoring import score_record
from taravln_local.record import EpisodeRecord
from taravln_local.stages import LOAD

log = logging.getLogger(__name__)


@dataclass
class ScoreConfig:
    dataset: str = DatasetOptions.dataset.field()
    runs: str = option(None, "the authors' runs/<exp> folder, or an output folder of ours (samples_a2a.jsonl)")
    output_path: str = OutputOptions.output_path.field()
    protocol: str = ScoringOptions.protocol.field()
    protocol_variant: str = ScoringOptions.protocol_variant.field()
    complexity: str = ScoringOptions.complexity.field()
    # None: what the run read -- its config's for our folders, the export's sidecar or "instruction" for the
    # authors' layout; a value the run's config contradicts is refused
    instruction_field: str | None = DatasetOptions.instruction_field.field(
        default=None, help="info.json field the run's model read (A2A-MI: MIa, MIn, MIv; the clean instruction is "
                           "then kept beside it); default: the run's own, or instruction for the authors' layout")
    scenes: str | None = SelectionOptions.scenes.field()
    episodes: str | None = SelectionOptions.episodes.field()
    # off unless asked: scoring runs on a CPU from the files alone, and an encoder is a download
    bertscore: bool = ScoringOptions.bertscore.field(default=False)
    bertscore_model: str | None = ScoringOptions.bertscore_model.field()
    bertscore_layers: int | None = ScoringOptions.bertscore_layers.field()
    follow_links: bool = DatasetOptions.follow_links.field()
    config: str | None = option(None, "TOML/JSON file with these keys")

    def __post_init__(self) -> None:
        check_fields(self, ("dataset", "runs", "output_path"))
        for s in split_list(self.scenes):
            if s not in SCENES:
                raise UsageError(f"--scenes: unknown scene {s!r}")

    @property
    def selection(self) -> EpisodeSelection:
        return EpisodeSelection.of(self.scenes, self.episodes)

    def to_dict(self) -> dict[str, Any]:
        return written_config(self)

    def wants(self, episode_id: str) -> bool:
        return self.selection.wants(episode_id)


# ------------------------------------------------------------------------------------------ sources
@dataclass
class Source:
    """What ``--runs`` holds: records to (re)score, and what they came from."""

    records: dict[str, EpisodeRecord]
    description: dict[str, Any]  # goes into results.json config.source
    run_hash: str | None = None  # the run's config hash (our folders)
    run_settings: dict[str, Any] | None = None  # protocol / protocol_variant / complexity of the run
    prompt_hashes: dict[str, str] | None = None
    file_errors: dict[str, EpisodeAborted] | None = None  # authors' layout: run files that could not be read
    instruction_field: str | None = None  # what the run's config says its model read (our folders)

    @property
    def authors(self) -> bool:
        return self.file_errors is not None


#: what decides a record's score besides the run: scoring with the run's own values keeps its hash
SETTINGS = ("protocol", "protocol_variant", "complexity")


def _results_or_none(runs: Path) -> RunResults | None:
    """The folder's results.json, or None (missing or unusable: the records are what is scored)."""
    try:
        return RunFolder(runs).read_results()
    except ResultsFileError:
        return None


def _run_config(runs: Path, lock: dict[str, Any] | None, results: RunResults | None) -> ResultsConfig | None:
    """The config of the run behind the records: its run_config.json's, else its results.json's (a folder
    that score wrote has no run_config.json); None when neither holds one."""
    lock_config = lock["config"] if lock is not None and "config" in lock else None
    if lock_config:
        try:
            return ResultsConfig.from_json(lock_config, "config")
        except ShapeError as exc:
            raise UsageError(f"--runs {runs}: {CONFIG_NAME}: {exc}") from None
    if results is not None and results.config.to_json():
        return results.config
    return None


def read_our_folder(runs: Path) -> Source:
    lock = RunFolder(runs).read_run_config()
    run_hash = lock["config_hash"] if lock is not None else None
    records = RunFolder(runs).records(run_hash)
    if run_hash is None and records:  # a folder without its run_config.json: trust the records
        hashes = {r.config_hash for r in records.values()}
        run_hash = hashes.pop() if len(hashes) == 1 else None
    results = _results_or_none(runs)
    run_config = _run_config(runs, lock, results)
    settings, field = None, None
    if run_config is not None:  # as the file says: a key it lacks is None, not run's default
        settings = {k: getattr(run_config, k) if run_config.has(k) else None for k in SETTINGS}
        # a run from before --instruction_field read the instruction
        field = run_config.instruction_field if run_config.has("instruction_field") else "instruction"
    prompt_hashes = (run_config.prompt_hashes if run_config is not None else None) \
        or (results.prompt_hashes if results is not None else None)
    return Source(records, {"layout": "samples", "runs_path": str(runs.resolve()), "config_hash": run_hash,
                           "run_config": run_config.to_json() if run_config is not None else None},
                  run_hash, settings, prompt_hashes, instruction_field=field)


def read_authors_folder(runs: Path) -> Source:
    records, errors = {}, {}
    for d in sorted(p for p in runs.iterdir() if p.is_dir() and "_" in p.name):
        records[d.name] = record = EpisodeRecord(d.name, scene_of(d.name))
        try:
            read_upstream_episode(d, record)
        except EpisodeAborted as exc:
            errors[d.name] = exc
    return Source(records, {"layout": "upstream", "runs_path": str(runs.resolve()), "exp": runs.name},
                  file_errors=errors)


# ------------------------------------------------------------------------------------------- checks
def _check_output(out: Path, runs: Path) -> None:
    """``score`` never rewrites what it reads, nor a folder a ``run`` writes into."""
    out_r, runs_r = out.resolve(), runs.resolve()
    if out_r == runs_r or runs_r in out_r.parents:
        raise UsageError(f"--output_path {out} is inside --runs {runs}: score never writes into the folder it "
                         "reads; choose another --output_path")
    if RunFolder(out).holds_run():
        raise UsageError(f"--output_path {out} holds a run (its {CONFIG_NAME}); scoring into it would replace "
                         "that run's records; choose another --output_path")


# ---------------------------------------------------------------------------------------------- score
def score_runs(cfg: ScoreConfig) -> RunResults:
    started = time.time()
    root = resolve_dataset_root(cfg.dataset)
    runs, out = Path(cfg.runs), Path(cfg.output_path)
    if not runs.is_dir():
        raise UsageError(f"--runs {cfg.runs}: not a folder")
    _check_output(out, runs)
    with FolderLock(out, "score"):
        return _score_into(cfg, root, runs, out, started)


def _score_into(cfg: ScoreConfig, root: Path, runs: Path, out: Path, started: float) -> RunResults:
    """Read ``--runs``, score the selected episodes, write the records and results into ``out``."""
    dataset_ids = discover_episodes(root)
    source = read_our_folder(runs) if RunFolder(runs).layout.samples.exists() else read_authors_folder(runs)
    field = _instruction_field(cfg, source, runs)
    ids = _selected_ids(cfg, root, runs, source, dataset_ids)
    out_hash = _output_hash(cfg, source, runs)
    bertscorer, _ = scorer_for_run(True, cfg.bertscore, cfg.bertscore_model, cfg.bertscore_layers)
    records = [_rescored(cfg, root, source, eid, bertscorer, field) for eid in ids]
    for record in records:
        record.config_hash = out_hash

    RunFolder(out).write_records(records)
    config = config_block(cfg, root, hash=out_hash, command="score", source=source.description)
    results = build_results(records, config=config, prompt_hashes=source.prompt_hashes or {}, profile=None,
                            started=started, complexity=cfg.complexity, n_selected=len(ids),
                            n_in_dataset=len(dataset_ids), runs_path=str(runs.resolve()))
    RunFolder(out).write_results(results)
    print(format_table(results))
    return results


def _selected_ids(cfg: ScoreConfig, root: Path, runs: Path, source: Source, dataset_ids: list[str]) -> list[str]:
    """The dataset's episodes that ``--runs`` holds and the selection wants, in the dataset's order."""
    not_in_dataset = sorted(set(source.records) - set(dataset_ids))
    if not_in_dataset:
        log.warning("%d run folders have no episode in the dataset: %s", len(not_in_dataset),
                    ", ".join(not_in_dataset[:5]))
    ids = [e for e in dataset_ids if e in source.records and cfg.wants(e)]
    if not ids:
        raise UsageError(f"no run folder in {runs} matches an episode of {root}")
    return ids


def _instruction_field(cfg: ScoreConfig, source: Source, runs: Path) -> str | None:
    """The field the run's model read: ``--instruction_field``, else the run's config's; None for the
    authors' layout without the flag (each episode's texts are then the export's sidecar's, or the dataset's
    instruction). A flag that the run's config contradicts would pair the records with another text: refused."""
    ran = source.instruction_field
    if cfg.instruction_field is not None and ran is not None and cfg.instruction_field != ran:
        raise UsageError(f"--instruction_field {cfg.instruction_field}: the run in {runs} read {ran!r} "
                         f"(its config); leave the flag out or pass {ran}")
    return cfg.instruction_field or ran


def _output_hash(cfg: ScoreConfig, source: Source, runs: Path) -> str:
    """The run's own hash when scored with the run's own settings (its records come back as they were),
    else a hash of what was scored and how."""
    settings = {"protocol": cfg.protocol, "protocol_variant": cfg.protocol_variant, "complexity": cfg.complexity}
    if source.run_hash is not None and source.run_settings == settings:
        return source.run_hash
    upstream = f"upstream:{runs.resolve()}"
    if source.run_hash is None and cfg.instruction_field not in (None, "instruction"):  # other texts, other records
        upstream += f":{cfg.instruction_field}"
    return score_hash(source.run_hash or upstream, cfg.protocol, cfg.protocol_variant, cfg.complexity)


def _rescored(cfg: ScoreConfig, root: Path, source: Source, eid: str,
              bertscorer: BertScorer | None, field: str | None) -> EpisodeRecord:
    """One episode's record scored again (or kept aborted, with the reason it has or gets here)."""
    record = source.records[eid]
    ep = None
    if record.rescorable or source.authors:
        try:  # the label problem first: that is why the authors leave an empty folder
            ep = load_episode(root, eid, strict=cfg.protocol == "corrected", frames=False,
                              follow_links=cfg.follow_links, instruction_field=field or "instruction")
        except EpisodeAborted as exc:
            if record.rescorable:
                record.abort(exc, LOAD)
    if ep is not None and source.authors:  # what the authors' run files do not repeat
        if field is not None or record.before_instruction is None:  # else the texts our export's sidecar kept
            record.before_instruction, record.clean_instruction = ep.instruction, ep.clean_instruction
        record.warnings = list(ep.warnings)
        if eid in source.file_errors:
            record.abort(source.file_errors[eid], LOAD)
        if not record.rescorable:  # lost after loading: grouped into low / high by its count, as in the run
            record.set_subtask_counts(ep.subtask_count, cfg.complexity)
    if ep is not None and record.rescorable:
        score_record(record, ep, cfg.protocol, cfg.protocol_variant, cfg.complexity)
        if bertscorer is not None:  # against what the model read, and the clean text of an A2A-MI run
            if record.before_instruction is None:
                record.before_instruction = ep.instruction
            if record.clean_instruction is None:
                record.clean_instruction = ep.clean_instruction
            score_translations(bertscorer, [record])
    if not record.ok:
        log.warning("aborted %s", record.abort_reason)
    return record
