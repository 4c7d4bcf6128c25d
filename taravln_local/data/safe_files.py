"""Read dataset files without leaving the dataset and without blocking: regular files only, size-capped.

A dataset folder is input we did not write, and a half-copied or hostile one holds things that
``Path.read_bytes`` handles badly: a FIFO where a frame should be (the open blocks forever and the whole
run hangs), a link to ``/dev/zero`` (the read never ends), a link to ``~/.ssh/id_rsa`` named ``info.json``
(silently read, and later written into the results as "the instruction"), a 10 GB file. So every read of
a dataset file goes through here:

- :meth:`Confinement.check` refuses a path whose real location leaves the dataset root, unless the user
  asked to follow such links (``--follow_links``). Links that stay inside the root are fine, and so is a
  root that is itself a link (``A2A -> /mnt/disk2/A2A``): the root is resolved once, and only what lies
  *under* it is held to it.
- :func:`read_regular` opens only regular files: ``os.stat`` first (a FIFO or device is never opened),
  then ``O_NONBLOCK`` and ``fstat`` on the open descriptor, so a file swapped for a FIFO in between cannot
  block either; and it reads at most ``limit`` bytes.

Refusals are :class:`Refused` -- an ``OSError``, so code that already handles unreadable files handles
these too -- whose text is one line::

    >>> inside = Confinement.of(Path("A2A"))
    >>> inside.read(Path("A2A/farm_1/info.json"), MAX_JSON_BYTES)
    b'{"episode_id": "farm_1", ...}'
    >>> inside.check(Path("A2A/farm_2/info.json"))       # a link to /home/u/.netrc
    Refused: a link to /home/u/.netrc, outside the dataset root /data/A2A (--follow_links follows it)
    >>> read_regular(Path("A2A/farm_3/frames/frame_0'4.jpg"), 1 << 20)   # a FIFO
    Refused: not a regular file (a FIFO)
"""

from __future__ import annotations

import os
import stat
from dataclasses import dataclass
from pathlib import Path

# info.json and label.json of A2A are a few hundred bytes; 4 MiB is far beyond any real one
MAX_JSON_BYTES = 4 << 20

_KINDS = ((stat.S_ISDIR, "a directory", "IsADirectoryError"), (stat.S_ISFIFO, "a FIFO", None),
          (stat.S_ISCHR, "a character device", None), (stat.S_ISBLK, "a block device", None),
          (stat.S_ISSOCK, "a socket", "OSError"))


class Refused(OSError):
    """A dataset file we will not read. ``str()`` is the one-line reason; ``upstream`` is the exception
    the authors' plain ``open()`` would have raised (``None`` where it would hang, read forever, or
    silently succeed)."""

    def __init__(self, message: str, upstream: str | None = None):
        super().__init__(message)
        self.upstream = upstream

    def __str__(self) -> str:
        return str(self.args[0])


def _refuse_irregular(mode: int) -> None:
    if stat.S_ISREG(mode):
        return
    for test, kind, upstream in _KINDS:
        if test(mode):
            raise Refused(f"not a regular file ({kind})", upstream)
    raise Refused("not a regular file")


def require_regular(path: Path | str) -> os.stat_result:
    """``os.stat`` of ``path`` (links followed) if it is a regular file; else :class:`Refused` naming the kind."""
    st = os.stat(path)
    _refuse_irregular(st.st_mode)
    return st


def read_regular(path: Path, limit: int) -> bytes:
    """The bytes of ``path`` if it is a regular file of at most ``limit`` bytes; else :class:`Refused`.

    ``FileNotFoundError`` and other ``OSError`` of the open pass through unchanged.
    """
    require_regular(path)  # a FIFO or a device is never opened
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    try:
        st = os.fstat(fd)  # what we opened, not what the name pointed to a moment ago
        _refuse_irregular(st.st_mode)
        if st.st_size > limit:
            raise Refused(f"{st.st_size:,} bytes, over the bound of {limit:,}")
        chunks, total = [], 0
        while total <= limit:
            chunk = os.read(fd, min(1 << 20, limit + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
        if total > limit:  # grew while we read it
            raise Refused(f"more than {limit:,} bytes")
        return b"".join(chunks)
    finally:
        os.close(fd)


@dataclass(frozen=True)
class Confinement:
    """The resolved dataset root, and whether links leaving it are followed."""

    root: str  # os.path.realpath of the dataset root
    follow_links: bool = False

    @classmethod
    def of(cls, root: Path | str, follow_links: bool = False) -> Confinement:
        return cls(os.path.realpath(root), follow_links)

    def check(self, path: Path | str) -> None:
        """:class:`Refused` when ``path`` (under the root) really lies outside it, naming where it points.

        Costs one ``lstat`` per path component; a dangling or looping link inside the root passes here and
        fails where it is opened.
        """
        if self.follow_links:
            return
        real = os.path.realpath(path)
        if real != self.root and not real.startswith(self.root.rstrip(os.sep) + os.sep):
            raise Refused(f"a link to {real}, outside the dataset root {self.root} (--follow_links follows it)")

    def read(self, path: Path | str, limit: int) -> bytes:
        """:meth:`check`, then :func:`read_regular`."""
        self.check(path)
        return read_regular(Path(path), limit)
