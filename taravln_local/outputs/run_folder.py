"""``RunFolder``: the one owner of a ``run``'s output folder -- what is done with each file under ``OUT``.

:class:`~taravln_local.outputs.layout.FolderLayout` says where the files are; this says what a run does with
them, in the order it does it, so ``commands/run_command.py`` never names a file or a helper module of ``outputs/``:

    folder = RunFolder("out/demo")
    with folder.lock("run", rank=0):            # rank 0: .taravln.lock; rank r > 0: .taravln.rank<r>.lock
        found = folder.run_log()                # samples_a2a.jsonl + part files, opened under the lock
        folder.check(run_hash, config, resume=True, found=found.snapshot())  # before any model loads
        ...build the backends...
        folder.claim(run_hash, config, resume=True)  # run_config.json; a killed run's parts folded in
        writer = folder.writer(rank, world, run_hash)  # where this process appends its records
        writer.append(record)                   # stamped with run_hash, flushed and fsync'd
        ...
        folder.fold()                           # rank 0, after the last collective: this run's parts
        done = folder.done(run_hash)            # {episode_id: latest record}
        folder.write_results(results)           # results.json + profile.json
        folder.write_first_requests(run_hash, stages)  # first_requests.json, once per run
        folder.export_upstream(records)         # --export_upstream: runs/taravln_local/

The samples file is opened once, on first use, and kept: opening it for writing cuts a partial last line
(which only the lock holder may do; readers such as ``score`` and ``report`` skip it), and the open file warns about an unreadable line only once however often it is read.

The same class is the one door for the commands that only read a folder, or write a whole one at once
(``score``, ``report``, a sweep's finished check): nothing outside ``outputs/`` names a file of a folder.

    folder = RunFolder("out/demo")
    folder.has_records()                        # is there a samples_a2a.jsonl (a regular file)
    folder.records(run_hash)                    # {episode_id: latest record}, read only: a torn line skipped
    folder.read_log()                           # samples file + part files, read only (RecordQueries)
    folder.read_results()                       # results.json (ResultsFileError: one line)
    folder.holds_run()                          # a run_config.json: a folder some run owns
    folder.write_records(records)               # a whole samples file at once (score's output)
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from taravln_local.outputs.first_requests_file import write_first_requests
from taravln_local.outputs.folder_identity import check_output_folder, claim_output_folder, read_run_config
from taravln_local.outputs.folder_lock import FolderLock
from taravln_local.outputs.layout import LOCK_NAME, FolderLayout, rank_lock_name
from taravln_local.outputs.own_files import refuse_directories, refuse_links
from taravln_local.outputs.part_files import RunLog, fold_part_files
from taravln_local.outputs.results import RunResults, write_results
from taravln_local.outputs.samples import RecordQueries, SamplesFile
from taravln_local.outputs.upstream import export_run
from taravln_local.record import EpisodeRecord


class RecordWriter:
    """Appends one run's records to one file, each stamped with the run's config hash first (the hash is
    what a resume reads back to know the episode is done)."""

    def __init__(self, file: SamplesFile, run_hash: str):
        self.file, self.run_hash = file, run_hash

    def append(self, record: EpisodeRecord) -> None:
        record.config_hash = self.run_hash
        self.file.append(record)


class RunFolder:
    """The output folder of one run (``--output_path``); nothing is touched until a method is called."""

    def __init__(self, root: Path | str):
        self.layout = FolderLayout(Path(root))
        self._samples: SamplesFile | None = None

    @property
    def root(self) -> Path:
        return self.layout.root

    def lock(self, command: str, rank: int = 0) -> FolderLock:
        """The folder lock for rank 0 (or a plain process); a launched run's other ranks each hold their own
        file beside it, so a second command on a busy folder is refused whatever its world size."""
        return FolderLock(self.root, command, name=LOCK_NAME if rank == 0 else rank_lock_name(rank))

    @property
    def samples(self) -> SamplesFile:
        """``samples_a2a.jsonl``, opened on first use (see the module docstring)."""
        if self._samples is None:
            self._samples = SamplesFile.for_writing(self.layout.samples)
        return self._samples

    def run_log(self) -> RunLog:
        """Every record the folder holds: the samples file, then the part files a killed launched run left.
        A symbolic link or a directory among the files a run writes is refused first (one line), before
        anything is read."""
        layout = self.layout
        refuse_links([*layout.run_files(), *layout.parts()])
        refuse_directories(layout.run_files())
        return RunLog(self.samples, layout)

    # ----------------------------------------------------------------- readers: no lock, nothing written
    def has_records(self) -> bool:
        """Whether the folder holds a samples file (a regular file; a folder or FIFO of that name is not one)."""
        return self.layout.samples.is_file()

    def records(self, run_hash: str | None = None) -> dict[str, EpisodeRecord]:
        """The latest record of each episode (written under ``run_hash`` when given), read without the lock:
        a torn last line (a run appending right now) is skipped, never cut."""
        return SamplesFile(self.layout.samples).latest_by_episode(run_hash)

    def read_log(self) -> RunLog:
        """The samples file and the part files a killed launched run left, read only (see :meth:`records`)."""
        return RunLog(SamplesFile(self.layout.samples), self.layout)

    def read_results(self) -> RunResults:
        """``results.json`` (:class:`~taravln_local.outputs.results.ResultsFileError`: one line)."""
        return RunResults.read(self.root)

    def holds_run(self) -> bool:
        """Whether a ``run`` claimed this folder (its ``run_config.json`` is there)."""
        return self.layout.run_config.exists()

    def write_records(self, records: list[EpisodeRecord]) -> None:
        """A whole samples file at once (``score``'s output folder, which no run shares)."""
        SamplesFile.write_all(self.layout.samples, records)

    def read_run_config(self) -> dict[str, Any] | None:
        """``run_config.json`` (the config that claimed the folder, and its hash), or None."""
        return read_run_config(self.root)

    def check(self, run_hash: str, config: dict[str, Any], resume: bool, found: RecordQueries) -> None:
        """Refuse (UsageError) a folder another config owns; ``found`` is what :meth:`run_log` read."""
        check_output_folder(self.root, run_hash, config, resume, found)

    def claim(self, run_hash: str, config: dict[str, Any], resume: bool) -> None:
        """Write ``run_config.json`` (without ``resume``, first discard the earlier run), then fold in the
        part files a killed launched run left, so they join the samples file before this run's records."""
        claim_output_folder(self.root, run_hash, config, resume)
        fold_part_files(self.root)

    def writer(self, rank: int, world: int, run_hash: str) -> RecordWriter:
        """Where rank ``rank`` of ``world`` appends: a plain process straight to ``samples_a2a.jsonl``, the
        ranks of a launched run each to their own part file (one writer per file), folded in at the end."""
        return RecordWriter(self.samples if world == 1 else SamplesFile.for_writing(self.layout.part(rank)),
                            run_hash)

    def fold(self) -> int:
        """Fold the part files into the samples file (none in a plain run); the number of records added."""
        return fold_part_files(self.root)

    def done(self, run_hash: str) -> dict[str, EpisodeRecord]:
        """The latest record of each episode written under ``run_hash`` (read afresh: it sees a fold)."""
        return self.samples.latest_by_episode(run_hash)

    def write_results(self, results: RunResults) -> None:
        """``results.json``, and ``profile.json`` beside it when the results carry a profile."""
        write_results(self.root, results)

    def write_first_requests(self, run_hash: str, stages: dict[str, dict[str, Any]]) -> bool:
        """``first_requests.json`` (each stage's first request), unless it holds this run's already."""
        return write_first_requests(self.root, run_hash, stages)

    def export_upstream(self, records: list[EpisodeRecord]) -> None:
        """The authors' per-episode layout, under ``runs/taravln_local/`` (``--export_upstream``)."""
        export_run(records, self.layout.upstream_runs)
