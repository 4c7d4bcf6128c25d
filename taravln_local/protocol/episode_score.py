"""What scoring one episode yields, whichever protocol produced it.

Both :mod:`.faithful` and :mod:`.corrected` return an :class:`EpisodeScore`; the runner and ``score``
copy it into the episode's record (``EpisodeRecord.set_score``). ``protocol`` and ``variant`` travel
with the numbers so a record can never be mistaken for the other protocol's.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any


@dataclass
class EpisodeScore:
    type: str  # 'valid_stop' | 'deviation' | 'no_stop'
    stop_t: float  # faithful: no_stop -> sst
    SR: int
    NE: float | int  # faithful: round(NE, 3); no_stop -> int 0
    RNE: float  # unrounded (upstream only prints it)
    ISR: tuple[int, int]  # (done, total); faithful: after the 2025.6.15 overrides
    judges: list[str]  # "True"/"False" per prediction, in input order
    decided_at: float | None  # grid t where the loop broke; None for no_stop
    path_length: Any  # raw info.json "length" (may be None)
    label_stop_time: float | None
    ne_branch: str  # 'length' | 'speed' | 'none' (faithful no_stop)
    protocol: str  # 'faithful' | 'corrected'
    variant: str  # 'tara' | 'agrivln' | 'imac' | 'agrivln-2025'

    def to_dict(self) -> dict:
        """JSON-ready: ISR as ``[done, total]``, everything else as is."""
        d = asdict(self)
        d["ISR"] = [self.ISR[0], self.ISR[1]]
        d["judges"] = list(self.judges)
        return d
