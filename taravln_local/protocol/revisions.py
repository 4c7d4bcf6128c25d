"""The published revisions of the authors' evaluator, by name: ``--protocol_variant``.

Each paper on A2A scored with the evaluator of its day, so their numbers only compare on one
revision (``docs/evaluator.md`` §5). A :class:`Revision` holds every rule in which the revisions
differ -- where the evaluation loop starts, the deviation window and its test, the SR threshold, how
the deviation stop time is rounded, what a missing ``<state>`` does, the decision horizon, and which
keys ``evaluate.json`` carries. Everything else (judging, the grid, NE, ISR) is common code in
:mod:`.judge`.

The four revisions (``tara``, ``agrivln``, ``imac``, ``agrivln-2025``), which code each reproduces and
which paper's numbers it gives, are tabled once, in ``docs/evaluator.md`` §5.

    >>> r = revision("agrivln-2025")
    >>> (r.start, r.window, r.rule, r.sr_threshold, r.round_stop_t, r.empty_window_deviates)
    (0.0, 2.0, 'all_wrong', 3.0, False, True)
    >>> [str(t) for t in revision("agrivln").horizon(6.8)][-1]
    "7'8"
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from taravln_local.timecode import Timecode, horizon_agrivln, horizon_imac, horizon_tara

ACCURACY = "accuracy"  # deviation when the window accuracy is strictly below 0.5 (Q7)
ALL_WRONG = "all_wrong"  # deviation when every judge in the window is False (June 2025)


@dataclass(frozen=True)
class Revision:
    name: str
    paper: str  # what its numbers reproduce (docs/evaluator.md §5, reports)
    start: float  # first t of the evaluation loop
    window: float  # the deviation window is [t - window, t]; stop_t is 2 s before t whatever the window
    rule: str  # ACCURACY | ALL_WRONG
    sr_threshold: float  # SR = 1 iff the unrounded NE is strictly below, metres
    round_stop_t: bool  # deviation stop_t = round(t - 2, 1) (Q5) or the unrounded t - 2.0
    empty_window_deviates: bool  # June 2025: all() of nothing is True
    state_none_keeps: bool  # a missing <state> tag keeps (AgriVLN 2025-10-23 on), else crashes (Q19)
    horizon: Callable[[float], list[Timecode]]  # the decide loop's frames for a stop start time
    evaluate_extra_keys: bool  # evaluate.json carries type, path_length, label_stop_time

    def describe(self) -> str:
        """One line for captions: ``evaluation from 0.0 s, 2 s window all wrong, SR under 3 m``."""
        test = "accuracy < 0.5" if self.rule == ACCURACY else "all wrong"
        return (f"evaluation from {self.start:.1f} s, {self.window:g} s window {test}, "
                f"SR under {self.sr_threshold:g} m")


_LATER = dict(start=2.0, window=4.0, rule=ACCURACY, sr_threshold=2.0, round_stop_t=True,
              empty_window_deviates=False, state_none_keeps=True, evaluate_extra_keys=True)

REVISIONS: dict[str, Revision] = {r.name: r for r in (
    Revision("tara", "T-araVLN (code of 2025-10-17)", start=4.0, window=4.0, rule=ACCURACY, sr_threshold=2.0,
             round_stop_t=True, empty_window_deviates=False, state_none_keeps=False, horizon=horizon_tara,
             evaluate_extra_keys=True),
    Revision("agrivln", "AgriVLN (code of 2026, later arXiv versions)", horizon=horizon_agrivln, **_LATER),
    Revision("imac", "IMAC-AgriVLN and MDE-AgriVLN (code of 2026)", horizon=horizon_imac, **_LATER),
    # docs/evaluator.md §5.1: AgriVLN evaluate.py of 2025-06-19
    Revision("agrivln-2025", "AgriVLN v1 (code of 2025-06-19)", start=0.0, window=2.0, rule=ALL_WRONG,
             sr_threshold=3.0, round_stop_t=False, empty_window_deviates=True, state_none_keeps=False,
             horizon=horizon_tara, evaluate_extra_keys=False),
)}
VARIANTS = tuple(REVISIONS)  # the --protocol_variant choices


def revision(name: str) -> Revision:
    if name not in REVISIONS:
        raise ValueError(f"unknown protocol variant {name!r}; expected one of {list(VARIANTS)}")
    return REVISIONS[name]
