"""One writer per output folder: an exclusive lock held for the whole ``run`` (or ``score``).

Two shells started on one folder would both append every episode (21 lines for 12 episodes) and both
exit 0. The lock is ``fcntl.flock`` on ``OUT/.taravln.lock``; the kernel releases it when the holding
process ends, however it ends (``kill -9`` and power loss included), so the file a killed run leaves
behind never blocks the resume. The file says who holds it (pid, host, command, start time), so the
second command can say so and exit 2.

    with FolderLock(Path("out/demo"), "run"):
        ...  # nobody else writes out/demo until this block ends

Where ``fcntl`` does not exist (Windows) the lock is skipped with a warning.

Under a launcher (several ranks, ``outputs/part_files.py``) rank 0 holds this folder lock for the whole run
and every other rank r its own ``OUT/.taravln.rank<r>.lock`` (``RunFolder(out).lock("run", rank=r)``),
so a second command on a busy folder still exits 2, whatever its world size.
"""

from __future__ import annotations

import json
import logging
import os
import socket
import time
from pathlib import Path
from typing import IO, Any

from taravln_local.errors import UsageError
from taravln_local.outputs.layout import LOCK_NAME
from taravln_local.outputs.own_files import open_own

log = logging.getLogger(__name__)

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None  # type: ignore[assignment]


def prepare_output_folder(out: Path) -> None:
    """Create ``out`` (parents included); a path that exists and is not a folder is a usage error."""
    try:
        if out.exists() and not out.is_dir():
            raise UsageError(f"--output_path {out} is a file, not a folder; choose a folder path")
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:  # a name over 255 bytes (ENAMETOOLONG), a file on the way (ENOTDIR), no permission
        raise UsageError(f"--output_path {out}: cannot create the folder ({exc.strerror or exc})") from None


class FolderLock:
    def __init__(self, out: Path, command: str, name: str = LOCK_NAME):
        self.out = Path(out)
        self.command = command
        self.name = name
        self._file: IO[str] | None = None

    def __enter__(self) -> FolderLock:
        prepare_output_folder(self.out)
        if fcntl is None:  # pragma: no cover
            log.warning("no fcntl on this system: %s is not locked against a second run", self.out)
            return self
        path = self.out / self.name
        f = os.fdopen(open_own(path, os.O_RDWR | os.O_CREAT), "r+", encoding="utf-8")  # a link is refused
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.seek(0)
            holder = _describe(f.read())
            f.close()
            raise UsageError(f"{self.out} is in use by another {holder}; wait for it to finish, "
                             "or choose another --output_path") from None
        f.seek(0)
        f.truncate()
        f.write(json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "command": self.command,
                            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}) + "\n")
        f.flush()
        self._file = f
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._file is not None:
            self._file.close()  # closing the descriptor releases the lock
            self._file = None


def _describe(text: str) -> str:
    """``run (pid 123 on host, started 2026-12-15T06:00:00+0000)`` from the lock file's line."""
    try:
        info = json.loads(text)
        return f"{info['command']} (pid {info['pid']} on {info['host']}, started {info['started']})"
    except (ValueError, KeyError, TypeError):
        return "command (its lock file names no holder)"
