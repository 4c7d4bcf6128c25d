"""Evaluation of A2A episodes: pure functions, no torch, no I/O.

- :mod:`.scoring` -- ``score_episode`` / ``outcome_decided``, the entry points (protocol dispatch);
- :mod:`.faithful` -- the authors' T-araVLN ``evaluate.py``, bit-exact (``variant``: one of the four
  revisions tara, agrivln, imac, agrivln-2025, docs/evaluator.md §5);
- :mod:`.corrected` -- the same measurements with the known quirks fixed, labelled as such;
- :mod:`.judge` -- hyper-parameters and the rules both protocols share;
- :mod:`.aggregate` -- SR/NE means, ISR micro ratio, per scene and low/high complexity.

    from taravln_local.protocol import score_episode
    from taravln_local.protocol.aggregate import aggregate
    s = score_episode(episode.labels, [("0'0", "[FORWARD]"), ...], log, len(stl), episode.length)
    table = aggregate([record, ...])["results"]["all"]

(``aggregate`` is deliberately not re-exported here: the function would shadow its own module.)
"""

from taravln_local.protocol.scoring import PROTOCOLS, EpisodeScore, outcome_decided, score_episode

__all__ = ["PROTOCOLS", "EpisodeScore", "outcome_decided", "score_episode"]
