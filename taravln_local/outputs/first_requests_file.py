"""``OUT/first_requests.json``: each stage's first request of a run, written once (by rank 0, through RunFolder).

Why once: the file answers "what did the model see" -- the chat template's rendering, the token ids, the image
budget -- which is the same for every request of a stage; the first one is enough, and a resumed run keeps the
file its first session wrote. It is written again only when missing or written under another config hash (a
``--no-resume`` run over an old folder). What an entry holds is :mod:`taravln_local.backends.first_requests`'.

    {"config_hash": "3f2a...", "stages": {"translate": {"form": "tokens", "token_ids": [...], "text": "...", ...},
                                          "decide": {"form": "tokens", ..., "min_pixels": 3136, "max_pixels": 57600,
                                                     "visual_tokens": [66]}}}

    write_first_requests(Path("out/demo"), run_hash, stages)   # True when written
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from taravln_local.outputs.layout import FolderLayout
from taravln_local.outputs.results import write_json


def read_hash(path: Path) -> str | None:
    """The config hash an existing file was written under (None when there is none, or it is unreadable)."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data.get("config_hash") if isinstance(data, dict) else None


def write_first_requests(out: Path, run_hash: str, stages: dict[str, dict[str, Any]]) -> bool:
    """Write the file unless it already holds this config's requests, or there are none (nothing ran)."""
    path = FolderLayout(out).first_requests
    if not stages or read_hash(path) == run_hash:
        return False
    write_json(path, {"config_hash": run_hash, "stages": stages})
    return True
