"""Replace a file all at once: readers see the old content or the new, never half of it.

A run killed while writing ``results.json`` or while folding part files into ``samples_a2a.jsonl`` must
leave the previous file whole (a resumed run reads it back). So the new content goes to ``NAME.tmp``
beside the target, is flushed to disk, and is renamed over the target (atomic on POSIX and Windows). The
temporary file is created afresh (``O_EXCL``, no links followed), and a rename over a symbolic link
replaces the link, so nothing outside the folder is ever written.

    write_atomically(out / "results.json", text)
    write_atomically(samples_path, kept_bytes + new_lines)
"""

from __future__ import annotations

import os
from pathlib import Path


def write_atomically(path: Path, data: str | bytes) -> None:
    """``data`` (text is written as UTF-8) at ``path``, via ``path.tmp`` and one rename."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.unlink(missing_ok=True)  # a stale one (a killed write), or a link planted there: removed, never followed
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        with os.fdopen(os.open(tmp, flags, 0o644), "wb") as f:
            f.write(data.encode("utf-8") if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())  # the rename must not land before the bytes do
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)  # a failed write (a full disk, a directory at ``path``) leaves no stray .tmp
        raise
