"""A one-line progress bar on stderr for ``prepare``: episodes done, the current one, frames written.

Same looks and switch as ``run``'s bar (:mod:`taravln_local.runner.progress`): ``auto`` shows it only on
a TTY outside CI, ``on``/``off`` force it. Lines printed while it runs (problems) first clear it::

    [###############...............] 3/6 farm_903 25 frames
"""

from __future__ import annotations

import os
import sys
from typing import TextIO

WIDTH = 30


class PrepareProgress:
    def __init__(self, total: int, mode: str = "auto", stream: TextIO | None = None):
        self.stream = stream or sys.stderr
        self.total, self.done = total, 0
        self.current, self.frames = "", 0
        if mode == "auto":
            self.enabled = self.stream.isatty() and not os.environ.get("CI")
        else:
            self.enabled = mode == "on"
        self._shown = False

    def start(self, episode_id: str) -> None:
        self.current, self.frames = episode_id, 0
        self._draw()

    def frame(self) -> None:
        self.frames += 1
        if self.frames % 10 == 0:
            self._draw()

    def finish(self) -> None:
        self.done += 1
        self.frames = 0
        self._draw()

    def clear(self) -> None:
        """Erase the bar so that a log line can be printed on a line of its own."""
        if self.enabled and self._shown:
            self.stream.write("\r\x1b[K")
            self.stream.flush()
            self._shown = False

    def close(self) -> None:
        if self.enabled and self._shown:
            self.stream.write("\n")
            self.stream.flush()
            self._shown = False

    def _draw(self) -> None:
        if not self.enabled:
            return
        filled = int(WIDTH * self.done / max(self.total, 1))
        extra = f" {self.current} {self.frames} frames" if self.current and self.done < self.total else ""
        self.stream.write(f"\r\x1b[K[{'#' * filled}{'.' * (WIDTH - filled)}] {self.done}/{self.total}{extra}")
        self.stream.flush()
        self._shown = True
