"""Open an output folder's own files for writing without ever writing outside the folder.

An output folder is ours, but what is in it may not be: a ``samples.rank0.jsonl`` that is a symbolic
link to ``~/notes.txt`` would have a resume truncate the target (cutting a "torn last line") and then
unlink the link, and a linked ``samples_a2a.jsonl`` would get records appended to whatever it points at.
So every file a run writes in place is opened here, with ``O_NOFOLLOW`` (a link is refused, never
followed) and checked to be a regular file on the open descriptor; a refusal is one
:class:`~taravln_local.errors.UsageError` line naming the link and where it points. Files replaced by a
rename (``results.json``, ``run_config.json``) replace the link itself, which never touches its target.

    fd = open_own(layout.samples, os.O_WRONLY | os.O_APPEND | os.O_CREAT)   # UsageError for a link
    refuse_links(layout.root, [layout.samples, *layout.parts()])            # before a run reads anything
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path
from typing import Iterable

from taravln_local.errors import UsageError

_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
_CLOEXEC = getattr(os, "O_CLOEXEC", 0)


def _link_line(path: Path) -> str:
    try:
        target = os.readlink(path)
    except OSError:
        target = "?"
    return (f"{path} is a symbolic link (to {target}); a run writes only files of its own folder -- "
            "remove the link or choose another --output_path")


def refuse_links(paths: Iterable[Path]) -> None:
    """:class:`UsageError` for the first of ``paths`` that is a symbolic link (missing ones are fine)."""
    for path in paths:
        try:
            st = os.lstat(path)
        except FileNotFoundError:
            continue
        except OSError as exc:
            raise UsageError(f"{path}: cannot be checked ({exc.strerror or exc})") from None
        if stat.S_ISLNK(st.st_mode):
            raise UsageError(_link_line(Path(path)))


def refuse_directories(paths: Iterable[Path]) -> None:
    """:class:`UsageError` for the first of ``paths`` that is a directory (missing ones and files are fine).

    Why before the run: a file replaced by a rename (``results.json``, ``first_requests.json``) cannot replace
    a directory, so the run would end in an ``IsADirectoryError`` traceback after every episode, leaving a
    stray ``NAME.tmp``. A FIFO or a device node is no such obstacle: it is never read, and the rename replaces
    it."""
    for path in paths:
        if os.path.isdir(path) and not os.path.islink(path):
            raise UsageError(f"{path} is a directory; a run writes only plain files of its own folder -- "
                             "remove it or choose another --output_path")


def open_own(path: Path, flags: int, mode: int = 0o644) -> int:
    """``os.open(path, flags)`` that refuses a symbolic link and anything but a regular file (one line)."""
    try:
        fd = os.open(path, flags | _NOFOLLOW | _CLOEXEC | os.O_NONBLOCK, mode)
    except OSError as exc:
        if exc.errno == errno.ELOOP or (exc.errno == errno.EMLINK and os.path.islink(path)):
            raise UsageError(_link_line(Path(path))) from None
        if exc.errno == errno.ENXIO:  # a FIFO opened for writing with no reader
            raise UsageError(f"{path} is not a regular file; a run writes only plain files of its own "
                             "folder") from None
        raise
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        raise UsageError(f"{path} is not a regular file; a run writes only plain files of its own folder")
    os.set_blocking(fd, True)
    return fd
