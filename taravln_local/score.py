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

import json
import logging
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from taravln_local.config import _opt, check_fields
from taravln_local.data.episode import SCENES, scene_of
from taravln_local.errors import EpisodeAborted, UsageError
from taravln_local.identity import score_hash
from taravln_local.outputs.results import build_results, write_results
from taravln_local.outputs.folder_identity import CONFIG_NAME, read_run_config
from taravln_local.outputs.folder_lock import FolderLock
from taravln_local.outputs.samples import SAMPLES_NAME, SamplesFile
from taravln_local.outputs.table import format_table
from taravln_local.protocol.aggregate import COMPLEXITY_CHOICES
from taravln_local.protocol.scoring import PROTOCOLS, VARIANTS, score_record
from taravln_local.record import EpisodeRecord
from taravln_local.runner.language_stages import score_translations
from taravln_local.stages import LOAD

log = logging.getLogger(__name__)


@dataclass
class ScoreConfig:
    dataset: str = _opt(None, "A2A dataset folder with {place}_{id}/{info,label}.json ('demo' for the demo set)")
    runs: str = _opt(None, "the authors' runs/<exp> folder, or an output folder of ours (samples_a2a.jsonl)")
    output_path: str = _opt(None, "where results.json and samples_a2a.jsonl are written (not the --runs folder)")
    protocol: str = _opt("faithful", "evaluation protocol", PROTOCOLS)
    protocol_variant: str = _opt("tara", "evaluator revision: tara, agrivln, imac, agrivln-2025 (README, "
                                 "docs/evaluator.md §5)", VARIANTS)
    complexity: str = _opt("auto", "subtask count for low/high", COMPLEXITY_CHOICES)
    scenes: str | None = _opt(None, "comma-separated scenes", takes="list")
    episodes: str | None = _opt(None, "comma-separated episode ids", takes="list")
    bertscore: str = _opt("off", "BERTScore of before vs after instruction when the runs hold them", ("on", "off"))
    bertscore_model: str | None = _opt(None, "BERTScore encoder id or local path")
    bertscore_layers: int | None = _opt(None, "BERTScore encoder layer")
    follow_links: bool = _opt(False, "follow symlinks that leave the dataset root (default: the episode aborts)")
    config: str | None = _opt(None, "TOML/JSON file with these keys")

    def __post_init__(self) -> None:
        check_fields(self, ("dataset", "runs", "output_path"))
        for s in (self.scenes or "").split(","):
            if s.strip() and s.strip() not in SCENES:
                raise UsageError(f"--scenes: unknown scene {s.strip()!r}")

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def wants(self, episode_id: str) -> bool:
        scenes = {s.strip() for s in (self.scenes or "").split(",") if s.strip()}
        ids = {e.strip() for e in (self.episodes or "").split(",") if e.strip()}
        return (not scenes or scene_of(episode_id) in scenes) and (not ids or episode_id in ids)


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

    @property
    def authors(self) -> bool:
        return self.file_errors is not None


def _json_or_none(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None
    return data if isinstance(data, dict) else None


def read_our_folder(runs: Path) -> Source:
    lock = read_run_config(runs) or {}
    run_hash = lock.get("config_hash")
    records = SamplesFile(runs / SAMPLES_NAME).latest_by_episode(run_hash)
    if run_hash is None and records:  # a folder without its run_config.json: trust the records
        hashes = {r.config_hash for r in records.values()}
        run_hash = hashes.pop() if len(hashes) == 1 else None
    results = _json_or_none(runs / "results.json") or {}  # a folder that score wrote has no run_config.json
    run_config = lock.get("config") or results.get("config") or {}
    settings = {k: run_config.get(k) for k in ("protocol", "protocol_variant", "complexity")} if run_config else None
    prompt_hashes = run_config.get("prompt_hashes") or results.get("prompt_hashes")
    return Source(records, {"layout": "samples", "runs_path": str(runs.resolve()), "config_hash": run_hash,
                           "run_config": run_config or None},
                  run_hash, settings, prompt_hashes)


def read_authors_folder(runs: Path) -> Source:
    from taravln_local.outputs.upstream import read_upstream_episode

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
    if (out / CONFIG_NAME).exists():
        raise UsageError(f"--output_path {out} holds a run (its {CONFIG_NAME}); scoring into it would replace "
                         "that run's records; choose another --output_path")


# ---------------------------------------------------------------------------------------------- score
def score_runs(cfg: ScoreConfig) -> dict[str, Any]:
    from taravln_local.data.dataset_root import resolve_dataset_root

    started = time.time()
    root = resolve_dataset_root(cfg.dataset)
    runs, out = Path(cfg.runs), Path(cfg.output_path)
    if not runs.is_dir():
        raise UsageError(f"--runs {cfg.runs}: not a folder")
    _check_output(out, runs)
    with FolderLock(out, "score"):
        return _score_into(cfg, root, runs, out, started)


def _score_into(cfg: ScoreConfig, root: Path, runs: Path, out: Path, started: float) -> dict[str, Any]:
    from taravln_local.data.load import discover_episodes, load_episode

    dataset_ids = discover_episodes(root)
    ours = (runs / SAMPLES_NAME).exists()
    source = read_our_folder(runs) if ours else read_authors_folder(runs)

    not_in_dataset = sorted(set(source.records) - set(dataset_ids))
    if not_in_dataset:
        log.warning("%d run folders have no episode in the dataset: %s", len(not_in_dataset),
                    ", ".join(not_in_dataset[:5]))
    ids = [e for e in dataset_ids if e in source.records and cfg.wants(e)]
    if not ids:
        raise UsageError(f"no run folder in {runs} matches an episode of {root}")

    settings = {"protocol": cfg.protocol, "protocol_variant": cfg.protocol_variant, "complexity": cfg.complexity}
    if source.run_hash is not None and source.run_settings == settings:
        out_hash = source.run_hash  # the run's own settings: its records come back as they were
    else:
        out_hash = score_hash(source.run_hash or f"upstream:{runs.resolve()}", cfg.protocol,
                              cfg.protocol_variant, cfg.complexity)
    bertscorer = _bertscorer(cfg)

    records = []
    for eid in ids:
        record = source.records[eid]
        ep = None
        if record.rescorable or source.authors:
            try:  # the label problem first: that is why the authors leave an empty folder
                ep = load_episode(root, eid, strict=cfg.protocol == "corrected", frames=False,
                                  follow_links=cfg.follow_links)
            except EpisodeAborted as exc:
                if record.rescorable:
                    record.abort(exc, LOAD)
        if ep is not None and source.authors:  # what the authors' run files do not repeat
            record.before_instruction, record.warnings = ep.instruction, list(ep.warnings)
            if eid in source.file_errors:
                record.abort(source.file_errors[eid], LOAD)
            if not record.rescorable:  # lost after loading: grouped into low / high by its count, as in the run
                record.set_subtask_counts(ep.subtask_count, cfg.complexity)
        if ep is not None and record.rescorable:
            score_record(record, ep, cfg.protocol, cfg.protocol_variant, cfg.complexity)
            if bertscorer is not None:  # against what the model read, and the clean text of an A2A-MI run
                if record.before_instruction is None:
                    record.before_instruction = ep.instruction
                score_translations(bertscorer, [record])
        if not record.ok:
            log.warning("aborted %s", record.abort_reason)
        record.config_hash = out_hash
        records.append(record)

    SamplesFile.write_all(out / SAMPLES_NAME, records)
    config = {**cfg.to_dict(), "dataset_path": str(root), "hash": out_hash, "command": "score",
              "source": source.description}
    results = build_results(records, config=config, prompt_hashes=source.prompt_hashes or {}, profile=None,
                            started=started, complexity=cfg.complexity, n_selected=len(ids),
                            n_in_dataset=len(dataset_ids))
    results["runs_path"] = str(runs.resolve())
    write_results(out, results)
    print(format_table(results))
    return results


def _bertscorer(cfg: ScoreConfig) -> Any:
    if cfg.bertscore != "on":
        return None
    from taravln_local.bertscore import load_bertscorer

    scorer, reason = load_bertscorer(cfg.bertscore_model, cfg.bertscore_layers)
    if scorer is None:
        log.warning("BERTScore disabled: %s", reason)
    return scorer
