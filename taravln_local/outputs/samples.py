"""``OUT/samples_a2a.jsonl``: one :class:`~taravln_local.record.EpisodeRecord` per line, flushed and fsync'd.

The file is the run's write-ahead log: resuming reads it back and skips every episode already in it
under the same config hash (not "the folder exists", which is how the authors' runner silently
loses crashed episodes). A line cut short by a crash is skipped by readers and cut by the run that holds
the folder lock, when it opens the file for writing, so appending stays valid.

    done = SamplesFile(FolderLayout(out).samples).latest_by_episode(config_hash)  # reads; never writes
    samples = SamplesFile.for_writing(FolderLayout(out).samples)  # under the lock: torn tail cut
    samples.append(record)
    SamplesFile.write_all(FolderLayout(other).samples, records)  # a whole file at once (score)

Inside a run the folder's :class:`~taravln_local.outputs.run_folder.RunFolder` opens this file.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import Iterable, Iterator

from taravln_local.outputs.atomic_file import write_atomically
from taravln_local.outputs.own_files import open_own
from taravln_local.record import EpisodeRecord
from taravln_local.text_safety import dumps

log = logging.getLogger(__name__)


def _line(record: EpisodeRecord) -> str:
    """One JSON line; never fails on text UTF-8 cannot hold (see ``text_safety.dumps``)."""
    return dumps(record.to_json()) + "\n"


def _after_last_newline(fd: int, size: int, chunk: int = 1 << 16) -> int:
    """The offset just past the last ``\\n`` of the open file (0 when it has none), read backwards in chunks."""
    end = size
    while end > 0:
        start = max(0, end - chunk)
        at = os.pread(fd, end - start, start).rfind(b"\n")
        if at >= 0:
            return start + at + 1
        end = start
    return 0


def _short(exc: BaseException) -> str:
    text = str(exc)
    return text if len(text) <= 200 else text[:200] + " ..."


class RecordQueries:
    """What a folder's records answer, for anything with ``records()`` (a samples file, a run's part files)."""

    path: Path

    def records(self) -> Iterator[EpisodeRecord]:
        raise NotImplementedError

    def snapshot(self) -> RecordSnapshot:
        """The records read once, to ask several questions of (the folder check, what is done) without
        reading a long run's file again for each."""
        return RecordSnapshot(list(self.records()), self.path)

    def latest_by_episode(self, config_hash: str | None = None) -> dict[str, EpisodeRecord]:
        """The last record of each episode (written under ``config_hash``, when given)."""
        return {r.episode_id: r for r in self.records() if config_hash is None or r.config_hash == config_hash}

    def config_hashes(self) -> dict[str, int]:
        """How many records were written under each config hash (records without one are not counted)."""
        counts: dict[str, int] = {}
        for r in self.records():
            if isinstance(r.config_hash, str):
                counts[r.config_hash] = counts.get(r.config_hash, 0) + 1
        return counts


class RecordSnapshot(RecordQueries):
    """Records already read (see :meth:`RecordQueries.snapshot`); ``path`` names where they came from."""

    def __init__(self, records: list[EpisodeRecord], path: Path):
        self._records, self.path = records, path

    def records(self) -> Iterator[EpisodeRecord]:
        return iter(self._records)


class SamplesFile(RecordQueries):
    """A samples (or part) file. ``SamplesFile(path)`` only reads: a torn last line (one without its
    newline: a crash mid-write, or a run appending right now) is skipped, never cut, so ``score``,
    ``report`` and a sweep's finished check leave the folder as they found it, read-only folders too.
    :meth:`for_writing` is for the one process that holds the folder lock: it cuts the torn line so the
    next append starts on a fresh line, and appends; both refuse a symbolic link (:mod:`.own_files`)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._reported: set[int] = set()  # line numbers already warned about
        self._writable = False

    @classmethod
    def for_writing(cls, path: Path) -> SamplesFile:
        """The file of a run that holds the lock: its torn last line cut now, appends allowed."""
        file = cls(path)
        file._writable = True
        file._repair_tail()
        return file

    def _repair_tail(self) -> None:
        """Cut a trailing partial line, reading back from the end only as far as the last newline."""
        try:
            fd = open_own(self.path, os.O_RDWR)
        except FileNotFoundError:
            return
        try:
            size = os.fstat(fd).st_size
            if size == 0 or os.pread(fd, 1, size - 1) == b"\n":
                return
            keep = _after_last_newline(fd, size)
            log.warning("%s: dropping a partial last line (%d bytes) left by an interrupted run",
                        self.path, size - keep)
            os.ftruncate(fd, keep)
            os.fsync(fd)
        finally:
            os.close(fd)

    def records(self) -> Iterator[EpisodeRecord]:
        """Every readable record in file order. A line that is not a record (``123``, no ``episode_id``,
        invalid UTF-8, a hand edit gone wrong) is skipped with one warning naming its line number -- once
        per line, however often the file is read -- so that episode is simply run again. A last line
        without its newline is not a record yet (see the class docstring)."""
        try:
            f = open(self.path, "rb")
        except FileNotFoundError:
            return
        with f:
            for lineno, raw in enumerate(f, 1):
                if not raw.endswith(b"\n"):
                    self._note_torn(lineno, len(raw))
                    break
                if not raw.strip():
                    continue
                try:
                    yield EpisodeRecord.from_json(json.loads(raw.decode("utf-8")))
                except (UnicodeDecodeError, json.JSONDecodeError, ValueError, TypeError, RecursionError) as exc:
                    self._warn_once(lineno, "%s:%d: unreadable line skipped, its episode will be run again (%s)",
                                    self.path, lineno, _short(exc))

    def _note_torn(self, lineno: int, size: int) -> None:
        self._warn_once(lineno, "%s:%d: a partial last line (%d bytes, a crash mid-write or a run still "
                        "writing) is not read", self.path, lineno, size)

    def _warn_once(self, lineno: int, message: str, *args: object) -> None:
        if lineno not in self._reported:
            self._reported.add(lineno)
            log.warning(message, *args)

    def append(self, record: EpisodeRecord) -> None:
        if not self._writable:
            raise RuntimeError(f"{self.path} was opened for reading; SamplesFile.for_writing appends")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = open_own(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(_line(record))
            f.flush()
            os.fsync(f.fileno())

    @staticmethod
    def write_all(path: Path, records: Iterable[EpisodeRecord]) -> None:
        """Replace ``path`` with exactly ``records`` (written beside it, then renamed into place)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_atomically(path, "".join(_line(record) for record in records))
