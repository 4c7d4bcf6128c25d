"""An A2A episode as the evaluator and the runner see it, and the facts every module reads from its id.

The authors' layout is ``{place}_{id}/info.json``, ``label.json`` and ``frames/frame_{S}'{T}.jpg``.
``Episode`` keeps the raw values that matter to the protocol (``length`` may be ``None`` when the
key is missing -- the faithful evaluator must reproduce what the authors' code does with it).

    >>> scene_of("greenhouse_12")
    'greenhouse'
    >>> first_stop_start([Segment(0.0, 3.3, "[FORWARD]"), Segment(3.3, 999, "[STOP]")])
    3.3
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from taravln_local.actions import STOP

# the authors' scene order (statistic.py): tables list scenes in this order
SCENES = ("farm", "greenhouse", "forest", "mountain", "garden", "village")


def scene_of(episode_id: str) -> str:
    """The scene part of ``{place}_{id}`` (everything before the last underscore)."""
    return episode_id.rsplit("_", 1)[0]


@dataclass(frozen=True)
class Segment:
    """One ``label.json`` entry: ``action`` holds on the half-open interval ``[start, end)``."""

    start: float
    end: float
    action: str


def first_stop_start(labels: Sequence[Segment]) -> float | None:
    """Start of the **first** ``[STOP]`` segment (the authors' ``get_stop_start_time``, Q12); None if none."""
    for seg in labels:
        if seg.action == STOP:
            return seg.start
    return None


@dataclass
class Episode:
    episode_id: str
    scene: str
    root: Path
    instruction: str  # the text the model reads: info.json's --instruction_field (default "instruction")
    labels: list[Segment]
    length: Any = -1.0  # raw info.json "length": float, or None when the key is missing
    subtask_count: int | None = None  # labelled count (info.json "subtask_count") when present
    info: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)  # non-fatal validation findings, one line each
    clean_instruction: str | None = None  # info.json "instruction" when a mistake-injected field is read (A2A-MI)

    @property
    def stop_start_time(self) -> float | None:
        return first_stop_start(self.labels)

    def frame_path(self, time_str: str) -> Path:
        return self.root / "frames" / f"frame_{time_str}.jpg"
