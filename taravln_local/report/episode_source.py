"""The dataset side of an episode timeline: its labels and frames, or a note saying why not.

A report runs from output folders alone, often on another machine than the run; the dataset at
``config.dataset_path`` may be gone. Then the timeline is still drawn -- predictions, right/wrong
marks (the records' ``judge``), subtask states, the instruction -- without frames and labelled actions,
and says so. When the dataset is there it is read the way ``run`` reads it: the episode through
:func:`~taravln_local.data.load.load_episode` (labels validated), each frame through the dataset's
:class:`~taravln_local.data.safe_files.Confinement` (no link out of the root unless the run followed
links) and :func:`~taravln_local.data.frame_image.decode_frame`'s bounds before Pillow sees it.

    src = open_episode("/data/A2A", "farm_1", follow_links=False)
    src.note                       # None, or "dataset not found at /data/A2A: no frames, no labelled actions"
    src.label_at(2.4)              # '[FORWARD]'
    src.frame("2'4")               # a PIL image (thumbnail), or None
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from taravln_local.data.episode import Episode, Segment
from taravln_local.data.frame_image import MAX_FRAME_BYTES, BadFrame, decode_frame
from taravln_local.data.load import load_episode
from taravln_local.data.safe_files import Confinement
from taravln_local.errors import EpisodeAborted

THUMBNAIL = (320, 180)


@dataclass
class EpisodeSource:
    """The dataset's episode (None when it cannot be read, ``note`` says why) and how to read its frames."""

    episode: Episode | None
    confinement: Confinement | None
    note: str | None = None

    @property
    def labels(self) -> list[Segment] | None:
        return self.episode.labels if self.episode is not None else None

    def label_at(self, t: float) -> str | None:
        """The labelled action at ``t`` (the first segment with start <= t < end), None if unknown."""
        for seg in self.labels or []:
            if seg.start <= t < seg.end:
                return seg.action
        return None

    def frame(self, time: str) -> Any:
        """The frame at ``S'T`` as a small RGB image, or None when it is missing or refused."""
        if self.episode is None or self.confinement is None:
            return None
        from PIL import Image

        path = self.episode.frame_path(time)
        try:
            data = self.confinement.read(path, MAX_FRAME_BYTES)
            decode_frame(data)
            with Image.open(io.BytesIO(data)) as im:
                im = im.convert("RGB")
                im.thumbnail(THUMBNAIL)
                return im
        except (OSError, BadFrame, ValueError):
            return None


def open_episode(dataset_path: str | None, episode_id: str, follow_links: bool = False) -> EpisodeSource:
    if not dataset_path:
        return EpisodeSource(None, None, "the run does not say where its dataset is: "
                                         "no frames, no labelled actions")
    root = Path(dataset_path)
    if not root.is_dir():
        return EpisodeSource(None, None, f"dataset not found at {root}: no frames, no labelled actions")
    try:
        ep = load_episode(root, episode_id, strict=False, frames=False, follow_links=follow_links)
    except EpisodeAborted as exc:
        return EpisodeSource(None, None, f"{exc.reason}: no frames, no labelled actions")
    return EpisodeSource(ep, Confinement.of(root, follow_links))
