"""Errors that end one episode (never the run).

``EpisodeAborted.reason`` is one line that names the episode, the file and the problem, e.g.
``farm_3: label.json: no [STOP] segment``. ``upstream_exception`` names the exception the authors'
code would have raised at the same point (``TypeError``, ``FileNotFoundError``, ...), so a faithful
run can say exactly why the authors' pipeline would have dropped the episode (docs/evaluator.md Q28).
``transient`` marks aborts caused by a backend giving up on a request; resuming retries those.
``internal`` marks the other kind the runner keeps apart: not the model or the data doing something bad,
but our code (or a library) failing -- a bug. Those are counted, make the command exit 3 at the end
(:class:`IncompleteRun`), and are retried on resume once the bug is fixed.
"""

from __future__ import annotations


class EpisodeAborted(Exception):
    def __init__(self, reason: str, upstream_exception: str | None = None, transient: bool = False,
                 internal: bool = False):
        super().__init__(reason)
        self.reason = reason
        self.upstream_exception = upstream_exception
        #: True when a backend gave up (server down, timeouts): a resumed run tries the episode again
        self.transient = transient
        #: True when our code failed (an unexpected exception): counted as a bug, retried on resume
        self.internal = internal

    def for_episode(self, episode_id: str) -> "EpisodeAborted":
        """The same abort with the reason prefixed by the episode id (unless it already is)."""
        if self.reason.startswith(f"{episode_id}:"):
            return self
        return EpisodeAborted(f"{episode_id}: {self.reason}", self.upstream_exception, self.transient, self.internal)


class UsageError(Exception):
    """Unusable arguments or an unreadable dataset root: the CLI prints one line and exits 2."""


class IncompleteRun(Exception):
    """The command finished every episode it could, but some hit an internal error (a bug): the CLI prints
    this one line after the results and exits 3, so a script or a scheduler sees the run is not complete."""


class BackendError(RuntimeError):
    """A backend cannot be built or used at all (bad model_args, missing dependency, ...).

    Declared here, not in ``backends/``, so that code which only reads ``--model_args`` (``report``,
    :mod:`taravln_local.config.model_args`) can catch it without importing a backend;
    ``taravln_local.backends.base.BackendError`` is this same class."""
