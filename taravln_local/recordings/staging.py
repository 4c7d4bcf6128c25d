"""An episode is written beside the dataset, validated there, and only then renamed into place.

``run`` may read the dataset while ``prepare`` works, and ``prepare`` may be killed at any moment, so
an episode folder is never half-written: its files go to ``DATASET/.prepare-staging/<n>/{episode_id}/``
(named like the episode, so the data layer's checks see the right id), and a folder that passes is
renamed to ``DATASET/{episode_id}`` -- one ``rename`` on the same file system. An episode prepared
before is first moved aside (``<n>/replaced``) and removed after the new one is in place; a crash between
the two renames leaves the episode absent, and the next ``prepare`` makes it again. The staging folder
is not an episode folder (its name does not look like ``{place}_{id}``), and it is emptied when
``prepare`` starts, under the dataset's lock.

    with Staging(Path("my_a2a")) as staging:
        ep = staging.episode("farm_901")
        ep.write_json(info, label)
        ep.write_frame(Timecode(0, 0), image)
        ep.commit()            # my_a2a/farm_901 now holds it all
"""

from __future__ import annotations

import itertools
import json
import os
import shutil
from pathlib import Path
from typing import Any

from PIL import Image

from taravln_local.timecode import Timecode

STAGING = ".prepare-staging"
JPEG_QUALITY = 95  # what the authors' cv2.imwrite writes by default


def _remove(path: Path) -> None:
    """Remove a folder tree (never following a link out of it), or a file or link."""
    if path.is_symlink() or path.is_file():
        path.unlink()
    elif path.exists():
        shutil.rmtree(path)


class Staging:
    def __init__(self, dataset: Path):
        self.dataset = Path(dataset)
        self.root = self.dataset / STAGING
        self._n = itertools.count(1)

    def __enter__(self) -> Staging:
        _remove(self.root)  # what a killed prepare left; we hold the dataset's lock
        self.root.mkdir()
        return self

    def __exit__(self, *exc: Any) -> None:
        _remove(self.root)

    def episode(self, episode_id: str) -> StagedEpisode:
        slot = self.root / str(next(self._n))
        slot.mkdir()
        return StagedEpisode(slot, episode_id, self.dataset / episode_id)


class StagedEpisode:
    def __init__(self, slot: Path, episode_id: str, target: Path):
        self.slot, self.target = slot, target
        self.dir = slot / episode_id
        self.frames = self.dir / "frames"
        self.frames.mkdir(parents=True)

    def write_json(self, info: dict[str, Any], label: list[Any]) -> None:
        """``info.json`` as an object, ``label.json`` one segment a line, as the authors lay them out."""
        (self.dir / "info.json").write_text(json.dumps(info, indent=4, ensure_ascii=False) + "\n", encoding="utf-8")
        if isinstance(label, list) and label:
            body = ",\n".join("    " + json.dumps(seg, ensure_ascii=False) for seg in label)
            text = f"[\n{body}\n]\n"
        else:
            text = json.dumps(label, ensure_ascii=False) + "\n"
        (self.dir / "label.json").write_text(text, encoding="utf-8")

    def write_frame(self, t: Timecode, image: Image.Image, quality: int = JPEG_QUALITY) -> None:
        image.save(self.frames / f"frame_{t}.jpg", "JPEG", quality=quality)

    def commit(self) -> None:
        """Rename the staged folder to the episode's place, replacing a folder prepared before."""
        replaced = self.slot / "replaced"
        if self.target.exists() or self.target.is_symlink():
            os.rename(self.target, replaced)
        os.rename(self.dir, self.target)
        _remove(replaced)

    def discard(self) -> None:
        _remove(self.slot)
