"""Per-rank part files of a launched run (``OUT/samples.rank<r>.jsonl``) and their merge into the samples file.

Under ``torchrun`` / ``accelerate launch`` every rank appends its finished episodes to its own part file
(one writer per file, each fsync'd like ``samples_a2a.jsonl``); rank 0 folds the parts into
``samples_a2a.jsonl`` when all ranks are done. A run killed part-way leaves part files behind, so what
is done is always read from *all* of them plus the samples file (:class:`RunLog`), by episode id and
config hash -- never by rank: the resume may have another world size, or be one plain process.

The parts are folded in at two points, both by the one process that holds the folder lock:

    log = RunLog(SamplesFile(layout.samples), layout)  # check the folder, find what is done (samples + parts)
    ...build the backends, claim the folder...
    fold_part_files(out)                  # what a killed run left goes into samples_a2a.jsonl first
    ...every rank appends to SamplesFile(layout.part(rank))...
    fold_part_files(out)                  # rank 0, after the barrier: this run's records

(:class:`~taravln_local.outputs.run_folder.RunFolder` does these steps for ``run``.)

Folding at the claim keeps the order right: the parts then only ever hold the current attempt's records,
each episode on one rank, all newer than the samples file. A fold appends every part line the samples
file does not already hold verbatim (so a fold cut short between its rename and its unlinks does not
duplicate anything), replaces the samples file atomically, and then deletes the parts.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Iterator

from taravln_local.outputs.atomic_file import write_atomically
from taravln_local.outputs.layout import FolderLayout
from taravln_local.outputs.samples import RecordQueries, SamplesFile, _line
from taravln_local.record import EpisodeRecord

log = logging.getLogger(__name__)


class RunLog(RecordQueries):
    """``samples_a2a.jsonl`` followed by the part files: the records of a folder, oldest first.

    Reads like :class:`SamplesFile` (``records``, ``latest_by_episode``, ``config_hashes``); with no part
    file it *is* the samples file. ``samples`` is the folder's open samples file (opening one cuts a
    partial last line for writing, so the caller opens it once, under the folder lock); the parts are
    only read here (a torn last line skipped), as the fold removes them."""

    def __init__(self, samples: SamplesFile, layout: FolderLayout):
        self.samples = samples
        self.path = samples.path
        self.parts = [SamplesFile(p) for p in layout.parts()]

    def records(self) -> Iterator[EpisodeRecord]:
        for f in (self.samples, *self.parts):
            yield from f.records()


def _note_conflict(owners: dict[tuple[str, str | None], tuple[str, Path]], record: EpisodeRecord, line: str,
                   path: Path) -> None:
    """Warn (once per episode) when two part files hold different records of one episode under one config
    hash: each episode runs on one rank, so that is a mix-up to look at, never resolved silently."""
    key = (record.episode_id, record.config_hash)
    first = owners.setdefault(key, (line, path))
    if first[0] != line and first[1] != path:
        owners[key] = (line, path)  # the later part's record is the one a reader takes (the last wins)
        log.warning("%s: %s and %s hold different records of this episode under config %s; the one in %s is "
                    "kept -- each episode runs on one rank, so check how these part files were made",
                    record.episode_id, first[1].name, path.name, record.config_hash, path.name)


def fold_part_files(out: Path) -> int:
    """Append the part files' records to ``samples_a2a.jsonl`` (see the module docstring); the number added."""
    layout = FolderLayout(Path(out))
    parts = layout.parts()
    if not parts:
        return 0
    samples = SamplesFile.for_writing(layout.samples)  # the lock holder: a partial last line is cut
    kept = samples.path.read_bytes() if samples.path.exists() else b""  # kept byte for byte
    seen = {_line(r) for r in samples.records()}
    added = []
    owners: dict[tuple[str, str | None], tuple[str, Path]] = {}  # (episode, hash) -> its line, its part
    for path in parts:
        for record in SamplesFile(path).records():
            line = _line(record)
            _note_conflict(owners, record, line, path)
            if line not in seen:
                seen.add(line)
                added.append(line)
    if added:
        write_atomically(samples.path, kept + "".join(added).encode("utf-8"))
    for path in parts:
        path.unlink(missing_ok=True)
    log.info("merged %d records from %d part files into %s", len(added), len(parts), samples.path)
    return len(added)

