"""Which episodes a command covers -- ``--scenes``, ``--episodes``, ``--limit`` -- in one place for ``run``
(which episodes to run), ``score`` (which to rescore) and ``report`` (which records a finished run
aggregated, read back from its config block).

The selection never enters a run's identity (``identity.py``): the same run may be extended to more
episodes. ``limit`` keeps the first N of the wanted episodes in the order given -- the dataset's order
(``discover_episodes``, :func:`~taravln_local.data.load.episode_sort_key`).

    sel = EpisodeSelection.of(scenes="farm,forest", limit=2)
    sel.choose(["farm_1", "farm_2", "forest_1", "garden_1"])   # ['farm_1', 'farm_2']
    sel.wants("garden_1")                                        # False
    sel.select(["farm_1", "forest_1"])   # what ``run`` runs: unknown --episodes and an empty choice are one line
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Iterable

from taravln_local.config.fields import split_list
from taravln_local.data.episode import scene_of
from taravln_local.errors import UsageError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EpisodeSelection:
    scenes: frozenset[str] = frozenset()  # empty: every scene
    episodes: tuple[str, ...] = ()  # empty: every episode; in the order given
    limit: int | None = None

    @classmethod
    def of(cls, scenes: object = None, episodes: object = None, limit: object = None) -> EpisodeSelection:
        """From the written form (``"farm,forest"`` or a list, as in a config block); a ``limit`` that is
        not a count (a hand-edited results.json) selects without one."""
        count = limit if isinstance(limit, int) and not isinstance(limit, bool) and limit >= 0 else None
        return cls(frozenset(split_list(scenes)), tuple(split_list(episodes)), count)

    def wants(self, episode_id: str) -> bool:
        """Whether the scene and id filters keep ``episode_id`` (``limit`` needs the whole list: :meth:`choose`)."""
        return (not self.scenes or scene_of(episode_id) in self.scenes) and \
            (not self.episodes or episode_id in self.episodes)

    def choose(self, ids: Iterable[str]) -> list[str]:
        """The wanted ids, in the order of ``ids``, the first ``limit`` of them."""
        chosen = [e for e in ids if self.wants(e)]
        return chosen if self.limit is None else chosen[: self.limit]

    def missing(self, ids: Iterable[str]) -> list[str]:
        """Named ``--episodes`` that are not among ``ids`` (the dataset's)."""
        known = set(ids)
        return [e for e in self.episodes if e not in known]

    def select(self, ids: list[str]) -> list[str]:
        """The episodes a run covers among the dataset's ``ids``: a named ``--episodes`` the dataset lacks, or a
        selection that keeps nothing, is a :class:`UsageError`; a ``limit`` is warned about (not the paper's)."""
        missing = self.missing(ids)
        if missing:
            raise UsageError(f"--episodes: not in the dataset: {', '.join(missing)}")
        if self.limit is not None:
            log.warning("WARNING: --limit %d runs only the first %d episodes. "
                        "Use it for testing only; the results are NOT comparable to the paper.", self.limit, self.limit)
        chosen = self.choose(ids)
        if not chosen:
            raise UsageError("no episodes selected (check --scenes / --episodes)")
        return chosen
