"""The one progress line on stderr, for ``run`` (episodes and running SR) and ``prepare`` (episodes, frames).

Both commands take ``--progress auto|on|off``: ``auto`` shows the line only on a terminal outside CI (a
CI log or a redirected stream would collect every redraw), ``on``/``off`` force it. The line is redrawn in
place; :meth:`ProgressLine.clear` erases it so a log line can be printed on a line of its own::

    [###############...............] 3/6 SR 0.667 aborted 1        (run)
    [###############...............] 3/6 farm_903 25 frames         (prepare)

    bar = ProgressBar(total=6, already=2, mode="auto")   # run: bar.update(record) per finished episode
    bar.close()
"""

from __future__ import annotations

import os
import sys
from typing import Protocol, TextIO


class Outcome(Protocol):
    """What the bar reads of a finished episode (an :class:`~taravln_local.record.EpisodeRecord` has it): typed
    here so the progress line, which ``prepare`` uses too, does not depend on the record."""

    @property
    def ok(self) -> bool: ...

    SR: float | None

WIDTH = 30  # characters of the bar between the brackets


def shown(mode: str, stream: TextIO) -> bool:
    """Whether ``--progress mode`` draws on ``stream``: ``auto`` means a terminal, and not in CI."""
    if mode == "auto":
        return stream.isatty() and not os.environ.get("CI")
    return mode == "on"


class ProgressLine:
    """``[###...] done/total`` plus a command's own detail, redrawn in place when :func:`shown`."""

    def __init__(self, total: int, done: int = 0, mode: str = "auto", stream: TextIO | None = None):
        self.stream = stream or sys.stderr
        self.total, self.done = total, done
        self.enabled = shown(mode, self.stream)
        self._shown = False

    def draw(self, detail: str = "") -> None:
        if not self.enabled:
            return
        filled = int(WIDTH * self.done / max(self.total, 1))
        self.stream.write(f"\r\x1b[K[{'#' * filled}{'.' * (WIDTH - filled)}] {self.done}/{self.total}{detail}")
        self.stream.flush()
        self._shown = True

    def clear(self) -> None:
        """Erase the line so that a log line can be printed on a line of its own."""
        if self.enabled and self._shown:
            self.stream.write("\r\x1b[K")
            self.stream.flush()
            self._shown = False

    def close(self) -> None:
        if self.enabled and self._shown:
            self.stream.write("\n")
            self.stream.flush()
            self._shown = False


class ProgressBar(ProgressLine):
    """``run``'s line: episodes done (``already`` = those resumed from the samples file), SR so far, aborted."""

    def __init__(self, total: int, already: int = 0, mode: str = "auto", stream: TextIO | None = None):
        super().__init__(total, already, mode, stream)
        self.sr_sum, self.scored, self.aborted = 0.0, 0, 0

    def update(self, record: Outcome) -> None:
        self.done += 1
        if record.ok:
            self.scored += 1
            self.sr_sum += record.SR or 0
        else:
            self.aborted += 1
        sr = f"{self.sr_sum / self.scored:.3f}" if self.scored else "-"
        self.draw(f" SR {sr} aborted {self.aborted}")


class PrepareProgress(ProgressLine):
    """``prepare``'s line: episodes done, the one being written and its frames so far (redrawn every 10)."""

    def __init__(self, total: int, mode: str = "auto", stream: TextIO | None = None):
        super().__init__(total, 0, mode, stream)
        self.current, self.frames = "", 0

    def start(self, episode_id: str) -> None:
        self.current, self.frames = episode_id, 0
        self._redraw()

    def frame(self) -> None:
        self.frames += 1
        if self.frames % 10 == 0:
            self._redraw()

    def finish(self) -> None:
        self.done += 1
        self.frames = 0
        self._redraw()

    def _redraw(self) -> None:
        running = self.current and self.done < self.total
        self.draw(f" {self.current} {self.frames} frames" if running else "")
