"""``OUT/first_requests.json``: each stage's first request of a run, written once (by rank 0, through RunFolder).

Why once: the file answers "what did the model see" -- the chat template's rendering, the token ids, the image
budget -- which is the same for every request of a stage; the first one is enough, and a resumed run keeps the
file its first session wrote. It is written again only when missing or written under another config hash (a
``--no-resume`` run over an old folder). What an entry holds is :mod:`taravln_local.backends.first_requests`'.

    {"config_hash": "3f2a...", "stages": {"translate": {"form": "tokens", "token_ids": [...], "text": "...", ...},
                                          "decide": {"form": "tokens", ..., "min_pixels": 3136, "max_pixels": 57600,
                                                     "visual_tokens": [66]}}}

    write_first_requests(Path("out/demo"), run_hash, stages)   # True when written

The existing file is read like every other file of the folder (:func:`~taravln_local.outputs.json_file.read_json_file`:
regular files only, size-capped, nesting-safe), since it is read at the end of every run, with the folder locked:
a FIFO of that name hung the run there, a 6 GB file was read whole, 100,000 nested ``[`` were a traceback. One that
cannot be read is warned about in one line and written again (the rename replaces a FIFO or a device node); a
directory of that name is refused before the run starts (:meth:`~taravln_local.outputs.run_folder.RunFolder.run_log`).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from taravln_local.outputs.json_file import JsonFileError, read_json_file
from taravln_local.outputs.layout import FolderLayout
from taravln_local.outputs.results import write_json

log = logging.getLogger(__name__)

#: a stage's first request is its token ids and text (a few hundred KiB with a long prompt); a file far beyond
#: that is no file a run wrote, and is not read
MAX_FIRST_REQUESTS_BYTES = 16 << 20


def read_hash(path: Path) -> str | None:
    """The config hash an existing file was written under (None when there is none, or it is unreadable:
    warned about in one line)."""
    try:
        data = read_json_file(path, MAX_FIRST_REQUESTS_BYTES)
    except FileNotFoundError:
        return None
    except JsonFileError as exc:
        log.warning("%s: unreadable (%s); it is written again", path, exc)
        return None
    found = data.get("config_hash") if isinstance(data, dict) else None
    return found if isinstance(found, str) else None


def write_first_requests(out: Path, run_hash: str, stages: dict[str, dict[str, Any]]) -> bool:
    """Write the file unless it already holds this config's requests, or there are none (nothing ran)."""
    path = FolderLayout(out).first_requests
    if not stages or read_hash(path) == run_hash:
        return False
    write_json(path, {"config_hash": run_hash, "stages": stages})
    return True
