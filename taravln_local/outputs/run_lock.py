"""``OUT/run_config.json``: the config a folder belongs to, so a resume never mixes two configs.

The first run in a folder writes it; a later run with a different config hash is refused with a
message that shows what differs (:func:`taravln_local.identity.config_diff`) and how to proceed (new
folder, or ``--resume off`` to start over).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from taravln_local.errors import UsageError
from taravln_local.identity import config_diff
from taravln_local.outputs.samples import SAMPLES_NAME

LOCK_NAME = "run_config.json"


def read_lock(out: Path) -> dict[str, Any] | None:
    """The ``run_config.json`` of a folder ``run`` wrote into, or None."""
    try:
        data = json.loads((Path(out) / LOCK_NAME).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None
    return data if isinstance(data, dict) else None


def claim_output_folder(out: Path, config_hash: str, config: dict[str, Any], resume: bool) -> None:
    out.mkdir(parents=True, exist_ok=True)
    previous = read_lock(out) or {}
    if previous.get("config_hash") not in (None, config_hash) and resume:
        diff = config_diff(previous.get("config", {}), config)
        raise UsageError(
            f"{out} holds a run with a different config (hash {previous.get('config_hash')} != {config_hash}; "
            f"differs in: {', '.join(diff) or 'prompts or dataset'}). Use a new --output_path, "
            "or --resume off to discard that run."
        )
    if not resume:
        for name in (SAMPLES_NAME, "results.json", "profile.json"):
            (out / name).unlink(missing_ok=True)
    (out / LOCK_NAME).write_text(json.dumps({"config_hash": config_hash, "config": config}, indent=2),
                                 encoding="utf-8")
