"""Write small A2A episodes in the authors' layout for tests (labels and frames chosen per test)."""

from __future__ import annotations

import json
from pathlib import Path

from PIL import Image

from taravln_local.timecode import horizon_tara


def write_episode(root: Path, episode_id: str, labels: list[tuple[float, float, str]], *,
                  instruction: str = "uh walk forward to the red barrel and stop there",
                  length: float | None = -1.0, subtask_count: int | None = None,
                  frames: bool = True) -> Path:
    d = Path(root) / episode_id
    (d / "frames").mkdir(parents=True, exist_ok=True)
    info = {"episode_id": episode_id, "instruction": instruction}
    if length is not None:
        info["length"] = length
    if subtask_count is not None:
        info["subtask_count"] = subtask_count
    (d / "info.json").write_text(json.dumps(info), encoding="utf-8")
    (d / "label.json").write_text(json.dumps(
        [{"time_range": [s, e], "action": a} for s, e, a in labels]), encoding="utf-8")
    stop = next((s for s, _, a in labels if a == "[STOP]"), None)
    if frames and stop is not None:
        img = Image.new("RGB", (64, 36), (90, 140, 60))
        for t in horizon_tara(stop):
            img.save(d / "frames" / f"frame_{t}.jpg", quality=70)
    return d


#: A short episode: wait, walk 2.6 s, stop -- the STOP is labelled from 3.0 s.
SHORT_LABELS = [(0, 0.4, "[WAIT]"), (0.4, 3.0, "[FORWARD]"), (3.0, 999, "[STOP]")]


def write_farm_episodes(root: Path, n: int) -> Path:
    """``farm_1`` ... ``farm_n``, each :data:`SHORT_LABELS` with one labelled subtask; returns ``root``."""
    for k in range(n):
        write_episode(root, f"farm_{k + 1}", SHORT_LABELS, subtask_count=1)
    return Path(root)
