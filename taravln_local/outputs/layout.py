"""Every file name an output folder holds, in one place: :class:`FolderLayout` answers "where is X" for
one ``OUT``; what is done with those files (claim, append, fold, read) is :mod:`.run_folder`'s business.

    layout = FolderLayout(Path("out/demo"))
    layout.samples        # out/demo/samples_a2a.jsonl
    layout.part(2)        # out/demo/samples.rank2.jsonl
    layout.results        # out/demo/results.json
    layout.first_requests # out/demo/first_requests.json
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

SAMPLES_NAME = "samples_a2a.jsonl"
RESULTS_NAME = "results.json"
PROFILE_NAME = "profile.json"
CONFIG_NAME = "run_config.json"
#: each stage's first request as the model got it (token ids and text, image sizes): written once per run
FIRST_REQUESTS_NAME = "first_requests.json"
LOCK_NAME = ".taravln.lock"
PART_RE = re.compile(r"^samples\.rank(\d+)\.jsonl$")
#: what a run writes at its top level (the authors' layout export goes under ``runs/``)
RUN_FILES = (SAMPLES_NAME, RESULTS_NAME, PROFILE_NAME, CONFIG_NAME, FIRST_REQUESTS_NAME)


def part_name(rank: int) -> str:
    return f"samples.rank{rank}.jsonl"


def rank_lock_name(rank: int) -> str:
    """The lock file rank ``rank`` (> 0) of a launched run holds beside rank 0's folder lock."""
    return f".taravln.rank{rank}.lock"


@dataclass(frozen=True)
class FolderLayout:
    """The paths of one output folder (nothing is read or written here)."""

    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    @property
    def samples(self) -> Path:
        return self.root / SAMPLES_NAME

    @property
    def results(self) -> Path:
        return self.root / RESULTS_NAME

    @property
    def profile(self) -> Path:
        return self.root / PROFILE_NAME

    @property
    def run_config(self) -> Path:
        return self.root / CONFIG_NAME

    @property
    def first_requests(self) -> Path:
        return self.root / FIRST_REQUESTS_NAME

    @property
    def upstream_runs(self) -> Path:
        """Where ``--export_upstream`` writes the authors' layout."""
        return self.root / "runs" / "taravln_local"

    def run_files(self) -> list[Path]:
        """The top-level files a run writes (:data:`RUN_FILES`), present or not."""
        return [self.root / name for name in RUN_FILES]

    def part(self, rank: int) -> Path:
        return self.root / part_name(rank)

    def parts(self) -> list[Path]:
        """The part files in the folder, in rank order."""
        if not self.root.is_dir():
            return []
        found = [(int(m.group(1)), p) for p in self.root.iterdir() if (m := PART_RE.match(p.name)) and p.is_file()]
        return [p for _, p in sorted(found)]
