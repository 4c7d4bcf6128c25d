"""``OUT/samples_a2a.jsonl``: one :class:`~taravln_local.record.EpisodeRecord` per line, flushed and fsync'd.

The file is the run's write-ahead log: resuming reads it back and skips every episode already in it
under the same config hash (not "the folder exists", which is how the authors' runner silently
loses crashed episodes). A line cut short by a crash is dropped on open, so appending stays valid.

    samples = SamplesFile(FolderLayout(out).samples)
    done = samples.latest_by_episode(config_hash)       # {episode_id: EpisodeRecord}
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

from taravln_local.outputs.layout import SAMPLES_NAME  # noqa: F401  (re-exported: score, report, sweep read it)
from taravln_local.outputs.atomic_file import write_atomically
from taravln_local.record import EpisodeRecord
from taravln_local.text_safety import dumps

log = logging.getLogger(__name__)


def _line(record: EpisodeRecord) -> str:
    """One JSON line; never fails on text UTF-8 cannot hold (see ``text_safety.dumps``)."""
    return dumps(record.to_json()) + "\n"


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
    def __init__(self, path: Path):
        self.path = Path(path)
        self._reported: set[int] = set()  # line numbers already warned about
        self._repair_tail()

    def _repair_tail(self) -> None:
        """Cut a trailing partial line (a crash mid-write) so the next append starts on a fresh line."""
        if not self.path.exists():
            return
        data = self.path.read_bytes()
        if not data or data.endswith(b"\n"):
            return
        keep = data.rfind(b"\n") + 1
        log.warning("%s: dropping a partial last line (%d bytes) left by an interrupted run",
                    self.path, len(data) - keep)
        with open(self.path, "r+b") as f:
            f.truncate(keep)
            f.flush()
            os.fsync(f.fileno())

    def records(self) -> Iterator[EpisodeRecord]:
        """Every readable record in file order. A line that is not a record (``123``, no ``episode_id``,
        invalid UTF-8, a hand edit gone wrong) is skipped with one warning naming its line number -- once
        per line, however often the file is read -- so that episode is simply run again."""
        if not self.path.exists():
            return
        with open(self.path, "rb") as f:
            for lineno, raw in enumerate(f, 1):
                if not raw.strip():
                    continue
                try:
                    yield EpisodeRecord.from_json(json.loads(raw.decode("utf-8")))
                except (UnicodeDecodeError, json.JSONDecodeError, ValueError, TypeError, RecursionError) as exc:
                    if lineno not in self._reported:
                        self._reported.add(lineno)
                        log.warning("%s:%d: unreadable line skipped, its episode will be run again (%s)",
                                    self.path, lineno, _short(exc))

    def append(self, record: EpisodeRecord) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(_line(record))
            f.flush()
            os.fsync(f.fileno())

    @staticmethod
    def write_all(path: Path, records: Iterable[EpisodeRecord]) -> None:
        """Replace ``path`` with exactly ``records`` (written beside it, then renamed into place)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_atomically(path, "".join(_line(record) for record in records))
