"""The one progress line (``taravln_local.progress``): shown only on a terminal outside CI unless forced,
redrawn in place, erased before a log line, and ``run``'s and ``prepare``'s details on the same bar."""

from __future__ import annotations

import io

from taravln_local.progress import PrepareProgress, ProgressBar, shown
from taravln_local.record import EpisodeRecord


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_auto_shows_on_a_terminal_outside_ci_only(monkeypatch):
    monkeypatch.delenv("CI", raising=False)
    assert shown("auto", Terminal()) and not shown("auto", io.StringIO())
    monkeypatch.setenv("CI", "true")
    assert not shown("auto", Terminal())
    assert shown("on", io.StringIO()) and not shown("off", Terminal())


def test_run_bar_counts_sr_and_aborts_even_when_hidden():
    out = io.StringIO()
    ok = EpisodeRecord("farm_1", "farm", SR=1)
    aborted = EpisodeRecord("farm_2", "farm", status="aborted", abort_reason="x", abort_stage="decide")
    hidden = ProgressBar(total=3, already=1, mode="off", stream=out)
    for record in (ok, aborted):
        hidden.update(record)
    hidden.close()
    assert (hidden.done, hidden.scored, hidden.aborted, out.getvalue()) == (3, 1, 1, "")
    bar = ProgressBar(total=2, mode="on", stream=out)
    bar.update(ok)
    bar.close()
    assert out.getvalue() == "\r\x1b[K[" + "#" * 15 + "." * 15 + "] 1/2 SR 1.000 aborted 0\n"


def test_prepare_line_names_the_episode_and_clears_before_a_log_line():
    out = io.StringIO()
    bar = PrepareProgress(2, mode="on", stream=out)
    bar.start("farm_9")
    for _ in range(10):
        bar.frame()
    bar.clear()
    bar.finish()
    bar.finish()
    bar.close()
    draws = out.getvalue().split("\r\x1b[K")
    assert draws == ["", "[" + "." * 30 + "] 0/2 farm_9 0 frames", "[" + "." * 30 + "] 0/2 farm_9 10 frames",
                     "", "[" + "#" * 15 + "." * 15 + "] 1/2 farm_9 0 frames", "[" + "#" * 30 + "] 2/2\n"]
