"""One entry point for scoring an episode, whichever protocol: ``score_episode`` and ``outcome_decided``.

The runner and the ``score`` command call only these two functions; the protocols themselves live
in :mod:`.faithful` (the authors' T-araVLN ``evaluate.py``, bit-exact) and :mod:`.corrected` (the
same measurements with the known quirks fixed, clearly labelled). Both return an
:class:`~.episode_score.EpisodeScore`, so a record never mixes the two.

    >>> from taravln_local.data.episode import Segment
    >>> labels = [Segment(0.0, 6.0, "[FORWARD]"), Segment(6.0, 999, "[STOP]")]
    >>> preds = [(f"{k // 5}'{k % 5 * 2}", "[FORWARD]") for k in range(30)] + [("6'0", "[STOP]")]
    >>> s = score_episode(labels, preds, state_log=[], stl_total=1, path_length=-1.0)
    >>> (s.type, s.stop_t, s.SR, s.NE, s.ISR)
    ('valid_stop', 6.0, 1, 0.0, (1, 1))
"""

from __future__ import annotations

from types import ModuleType

from taravln_local.data.episode import Episode
from taravln_local.errors import EpisodeAborted
from taravln_local.protocol import corrected, faithful
from taravln_local.protocol.episode_score import EpisodeScore
from taravln_local.protocol.revisions import VARIANTS
from taravln_local.record import EpisodeRecord
from taravln_local.stages import SCORE

_MODULES: dict[str, ModuleType] = {faithful.PROTOCOL: faithful, corrected.PROTOCOL: corrected}
PROTOCOLS = tuple(_MODULES)  # ('faithful', 'corrected'): the --protocol choices
__all__ = ["PROTOCOLS", "VARIANTS", "outcome_decided", "score_episode", "score_record"]  # VARIANTS: revisions.py


def _module(protocol: str) -> ModuleType:
    if protocol not in _MODULES:
        raise ValueError(f"unknown protocol {protocol!r}; expected one of {PROTOCOLS}")
    return _MODULES[protocol]


def score_episode(labels, predictions, state_log, stl_total, path_length,
                  protocol: str = "faithful", variant: str = "tara") -> EpisodeScore:
    """Score one episode.

    ``labels``: list of ``Segment``; ``predictions``: ``(time "S'T", action or None)`` in
    ``predict.json`` order; ``state_log``: the ``log.json`` entries; ``stl_total``: ``len(STL.json)``;
    ``path_length``: the raw ``info.get("length")``. Raises ``EpisodeAborted`` where the protocol
    cannot score the episode (faithful: exactly where the authors' code would crash).
    """
    return _module(protocol).score(labels, predictions, state_log, stl_total, path_length, variant)


def outcome_decided(labels, predictions, state_log, stl_total, path_length,
                    protocol: str, variant: str, upto: float) -> bool:
    """True when the predictions with time <= ``upto`` already fix the episode's score.

    For early termination: once True, scoring the predictions made so far gives the same
    type/stop_t/SR/NE/ISR as scoring any longer run (the log must hold its entries up to
    ``upto + 0.2``, which the step at ``upto`` writes anyway).
    """
    return _module(protocol).decided(labels, predictions, variant, upto)


def score_record(record: EpisodeRecord, episode: Episode, protocol: str, variant: str, complexity: str) -> None:
    """Score a record that finished its stages, in place: the metrics and judges, or an abort at
    ``score`` where the protocol cannot score it. The runner and the ``score`` command both call this,
    so a re-scored record is the run's record field for field."""
    record.set_subtask_counts(episode.subtask_count, complexity)
    try:
        result = score_episode(episode.labels, record.predictions(), record.state_log or [],
                               len(record.subtask_list or []), episode.length, protocol=protocol, variant=variant)
    except EpisodeAborted as exc:
        record.abort(exc, SCORE)
        return
    record.set_score(result)
