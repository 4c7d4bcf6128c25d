"""What ``prepare`` (and ``prepare --check``) did, counted, and its one-line summary.

Problems are printed as they are found (one line each, on stderr, ``[taravln] problem: ...``); the
summary goes to stdout at the end::

    prepare: 6 episodes: 4 prepared, 1 unchanged (skipped), 1 with problems; 104 frames, 20.7 s of video; 1 problem, 0 warnings
    check: 5 episodes: 4 ok, 1 with problems; 104 frames, 20.8 s of video; 1 problem, 0 warnings

"Frames" and "seconds" count the episodes that are in the dataset and good (prepared now or unchanged);
``--check`` counts the ``frame_S'T.jpg`` files and gives them 0.2 s each.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass
class PrepareSummary:
    command: str  # "prepare" or "check"
    episodes: int = 0  # entries of the labels file, or episode folders checked
    prepared: int = 0
    unchanged: int = 0
    ok: int = 0  # check: episodes without problems
    failed: int = 0  # episodes with at least one problem (not prepared, or refused by the check)
    frames: int = 0
    seconds: float = 0.0
    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def summary(self) -> str:
        if self.command == "check":
            parts = f"{self.ok} ok, {self.failed} with problems"
        else:
            parts = f"{self.prepared} prepared, {self.unchanged} unchanged (skipped), {self.failed} with problems"
        return (f"{self.command}: {self.episodes} episode{'s' * (self.episodes != 1)}: {parts}; "
                f"{self.frames} frames, {self.seconds:.1f} s of video; "
                f"{len(self.problems)} problem{'s' * (len(self.problems) != 1)}, "
                f"{len(self.warnings)} warning{'s' * (len(self.warnings) != 1)}")

    def to_dict(self) -> dict[str, Any]:
        return {**self.__dict__, "seconds": round(self.seconds, 3)}
