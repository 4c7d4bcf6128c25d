"""What an episode was prepared from, kept beside it, so ``prepare`` can be run again and again.

``{episode}/.prepared.json`` holds the episode's fingerprint -- the labels entry exactly as read, the
video's size and modification time (``stat``, not a hash: hashing gigabytes of footage on every run
would cost more than it saves; ``cp -p``, ``rsync -a`` and ``tar`` keep mtimes), and the settings
that shape the frames (fit, size, step, JPEG quality, the sampling rule's version) -- plus what was
decoded. Running ``prepare`` again skips an episode whose fingerprint is unchanged (and whose folder
still validates), and redoes one whose video, labels entry or settings changed.

The file is written inside the staged folder before it is renamed into place, so an episode folder
carries its fingerprint from the moment it exists; a folder without one was not made by ``prepare``
and is never overwritten.

    >>> fp = fingerprint(entry.data, Path("clips/walk.mp4"), settings)
    >>> read_sidecar(Path("my_a2a/farm_901"))["fingerprint"] == fp
    True
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

SIDECAR = ".prepared.json"
VERSION = 1  # bump when the frames made from the same inputs change (sampling rule, naming, resizing)


def fingerprint(entry: dict[str, Any], video: Path, settings: dict[str, Any]) -> dict[str, Any]:
    """JSON-ready: compare two with :func:`same`."""
    st = os.stat(video)
    return {"version": VERSION, "settings": settings, "labels_entry": entry,
            "video": {"size": st.st_size, "mtime_ns": st.st_mtime_ns}}


def same(a: Any, b: Any) -> bool:
    """Equal after a JSON round trip (tuples and lists alike, key order ignored)."""
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def read_sidecar(episode_dir: Path) -> dict[str, Any] | None:
    """The sidecar of ``episode_dir``, or ``None`` when it is missing, unreadable or not ours."""
    path = Path(episode_dir) / SIDECAR
    try:
        if not path.is_file() or path.stat().st_size > 1 << 20:
            return None
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and "fingerprint" in data else None


def write_sidecar(episode_dir: Path, fp: dict[str, Any], decoded: dict[str, Any]) -> None:
    text = json.dumps({"fingerprint": fp, "decoded": decoded}, indent=2, ensure_ascii=False)
    (Path(episode_dir) / SIDECAR).write_text(text + "\n", encoding="utf-8")
