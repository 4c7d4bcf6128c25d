"""Which config an output folder belongs to, so a resume never mixes two configs in one folder.

Two witnesses say it: ``OUT/run_config.json`` (the config and its hash, written by the run that claimed
the folder) and the ``config_hash`` of every record in ``samples_a2a.jsonl``. A run whose hash differs
from either is refused with what differs (:func:`taravln_local.config.identity.config_diff`) and how to go on
(a new folder, or ``--resume off`` to start over) -- so a deleted or corrupt ``run_config.json`` cannot let a
second config write into the folder.

Claiming happens in two steps, both under the folder lock (:mod:`.folder_lock`):

    check_output_folder(out, run_hash, config, resume=True, samples=samples)  # before any model loads
    ...build the backends (their model_args are validated here)...
    claim_output_folder(out, run_hash, config, resume=True)                   # only now is anything written

so a command that fails to start (a bad ``--model_args``, weights that do not load) leaves the folder as it
was, and a folder whose earlier run wrote no episode at all may be claimed by any config.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from taravln_local.errors import UsageError
from taravln_local.config.identity import config_diff
from taravln_local.outputs.json_file import JsonFileError, read_json_file
from taravln_local.outputs.layout import CONFIG_NAME, SAMPLES_NAME, FolderLayout
from taravln_local.outputs.results import write_json
from taravln_local.outputs.samples import RecordQueries

log = logging.getLogger(__name__)


def read_run_config(out: Path) -> dict[str, Any] | None:
    """The ``run_config.json`` of a folder ``run`` wrote into, or None (missing or unreadable)."""
    try:
        data = read_json_file(FolderLayout(out).run_config)  # a FIFO, /dev/zero or 100,000 `[` is unreadable
    except (FileNotFoundError, JsonFileError):
        return None
    if not isinstance(data, dict) or not isinstance(data.get("config_hash"), str):
        return None
    return data if isinstance(data.get("config", {}), dict) else {**data, "config": {}}  # a list is no config


def check_output_folder(out: Path, config_hash: str, config: dict[str, Any], resume: bool,
                        samples: RecordQueries) -> None:
    """Refuse to resume into a folder that belongs to another config (by its run_config.json or its records)."""
    if not resume:
        return  # the old run is discarded at claim time
    config_file = FolderLayout(out).run_config
    previous = read_run_config(out)
    counts = samples.config_hashes()
    foreign = {h: n for h, n in counts.items() if h != config_hash}
    if not foreign and (previous is None or previous["config_hash"] == config_hash):
        if previous is None and config_file.exists():
            log.warning("%s: unreadable; its records all match this config, so it is written again", config_file)
        return
    if previous is not None and previous["config_hash"] != config_hash and not counts:
        log.info("%s: the earlier run (config %s) wrote no episode; this run takes the folder over",
                 out, previous["config_hash"])
        return
    other = previous["config_hash"] if previous is not None and previous["config_hash"] != config_hash \
        else max(foreign, key=foreign.get)
    if previous is None:
        witness = f"{CONFIG_NAME} is {'unreadable' if config_file.exists() else 'missing'}"
        differs = "unknown (no readable config to compare)"
    elif previous["config_hash"] == other:
        witness = f"its {CONFIG_NAME} says {other}"
        differs = _differs(previous.get("config", {}), config)
    else:  # run_config.json is this config's, but records of another config are in the samples file
        witness = f"its {CONFIG_NAME} matches this config"
        differs = f"unknown (records carry only the hash; {CONFIG_NAME} names no other config)"
    records = f"; {sum(foreign.values())} records in {SAMPLES_NAME} were written under other configs" if foreign else ""
    raise UsageError(
        f"{out} holds a run with a different config (hash {other} != {config_hash}: {witness}{records}; "
        f"differs in: {differs}). "
        "Use a new --output_path, or --resume off to discard that run."
    )


def _differs(old: dict[str, Any], new: dict[str, Any]) -> str:
    """The keys two configs differ in, for the refusal; a hand-edited old config of odd values says "unknown"."""
    try:
        return ", ".join(config_diff(old, new)) or "unknown (no readable config to compare)"
    except (UsageError, ValueError, TypeError, AttributeError):
        return f"unknown ({CONFIG_NAME} holds values no run writes)"


def claim_output_folder(out: Path, config_hash: str, config: dict[str, Any], resume: bool) -> None:
    """Write ``run_config.json`` (atomically); with ``resume`` off, first discard the folder's earlier run."""
    layout = FolderLayout(out)
    if not resume:
        for path in layout.run_files():  # run_config.json is written anew below
            path.unlink(missing_ok=True)
        for part in layout.parts():  # a launched run's part files
            part.unlink()
    write_json(layout.run_config, {"config_hash": config_hash, "config": config})
