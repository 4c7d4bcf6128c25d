"""A one-line progress bar on stderr: episodes done and running SR. Off when not a TTY or in CI."""

from __future__ import annotations

import os
import sys
from typing import TextIO

from taravln_local.record import EpisodeRecord


class ProgressBar:
    def __init__(self, total: int, already: int = 0, mode: str = "auto", stream: TextIO | None = None):
        self.stream = stream or sys.stderr
        self.total, self.done = total, already
        self.sr_sum, self.scored, self.aborted = 0, 0, 0
        if mode == "auto":
            self.enabled = self.stream.isatty() and not os.environ.get("CI")
        else:
            self.enabled = mode == "on"

    def update(self, record: EpisodeRecord) -> None:
        self.done += 1
        if record.ok:
            self.scored += 1
            self.sr_sum += record.SR or 0
        else:
            self.aborted += 1
        if not self.enabled:
            return
        width = 30
        filled = int(width * self.done / max(self.total, 1))
        sr = f"{self.sr_sum / self.scored:.3f}" if self.scored else "-"
        self.stream.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total} "
                          f"SR {sr} aborted {self.aborted}")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()
