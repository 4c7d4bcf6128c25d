"""Time strings of the A2A layout (``S'T``) and the 0.2 s step grid.

The authors name frames ``frame_{S}'{T}.jpg`` with ``S`` whole seconds (no padding) and ``T`` tenths,
always even because the decision loop advances by 0.2 s. The conversion is the authors' exactly:
``int(S) + int(T) / 10`` -- so ``"1'10"`` is 2.0 and a decimal point is an error.

    >>> to_seconds("4'2")
    4.2
    >>> [str(t) for t in horizon_tara(0.8)]
    ["0'0", "0'2", "0'4", "0'6", "0'8"]
    >>> [str(t) for t in horizon_imac(0.8)]   # t_a + t_b/10 < 0.8 + 0.4 == 1.2000000000000002
    ["0'0", "0'2", "0'4", "0'6", "0'8", "1'0", "1'2"]

Each evaluator revision has its own decision horizon (``docs/evaluator.md`` §5, Q22); the variant
picks one through :mod:`taravln_local.protocol.revisions`.
"""

from __future__ import annotations

from dataclasses import dataclass

STEP_TENTHS = 2  # one decision every 0.2 s


@dataclass(frozen=True, order=True)
class Timecode:
    """A point of the decision grid, kept as (seconds, tenths) so no float ever names a frame."""

    seconds: int
    tenths: int

    def __str__(self) -> str:
        return f"{self.seconds}'{self.tenths}"

    @property
    def value(self) -> float:
        """Seconds as the authors compute them: ``int(S) + int(T) / 10``."""
        return self.seconds + self.tenths / 10

    def next(self) -> "Timecode":
        """The authors' advance: ``t_b += 2; if t_b == 10: t_b = 0; t_a += 1``."""
        tenths = self.tenths + STEP_TENTHS
        if tenths == 10:
            return Timecode(self.seconds + 1, 0)
        return Timecode(self.seconds, tenths)


def to_seconds(text: str) -> float:
    """``"S'T"`` -> ``int(S) + int(T)/10``; raises ``ValueError`` on anything else (e.g. ``"3.2"``)."""
    if not isinstance(text, str) or text.count("'") != 1:
        raise ValueError(f"not an S'T time string: {text!r}")
    s, t = text.split("'")
    return int(s) + int(t) / 10


def _walk(keep_going) -> list[Timecode]:
    out, t = [], Timecode(0, 0)
    while keep_going(t):
        out.append(t)
        t = t.next()
    return out


def horizon_tara(stop_start_time: float) -> list[Timecode]:
    """Frames the T-araVLN decision loop visits: ``0'0 .. int(sst)'8`` (``t_a < int(sst) + 1``).

    The AgriVLN code of June 2025 has the same loop."""
    max_seconds = int(stop_start_time) + 1
    return _walk(lambda t: t.seconds < max_seconds)


def horizon_agrivln(stop_start_time: float) -> list[Timecode]:
    """AgriVLN HEAD (2026): ``max_time = float(sst) + 0.4; while t_a < max_time`` -- whole seconds against a
    float, so it reaches ``int(sst)+1'8`` when the fraction of ``sst`` is above .6 (Q22)."""
    max_time = float(stop_start_time) + 0.4
    return _walk(lambda t: t.seconds < max_time)


def horizon_imac(stop_start_time: float) -> list[Timecode]:
    """IMAC-AgriVLN / MDE-AgriVLN (2026): ``while t_a + t_b / 10 < sst + 0.4`` -- the frames up to two grid
    steps past ``sst`` (the float sum decides at the boundary, e.g. 6.2 + 0.4 = 6.6000000000000005)."""
    max_time = stop_start_time + 0.4
    return _walk(lambda t: t.seconds + t.tenths / 10 < max_time)


#: every revision's horizon (``protocol/revisions.py`` picks one per variant; a test keeps the two equal)
HORIZONS = (horizon_tara, horizon_agrivln, horizon_imac)


def longest_horizon(stop_start_time: float) -> list[Timecode]:
    """The longest decision horizon of any ``--protocol_variant``: the frames that every variant's ``run``
    finds, so the demo set and ``prepare`` write them all. AgriVLN HEAD's reaches ``int(sst)+1'8`` when the
    fraction of sst is above .6, else ``int(sst)'8`` like T-araVLN's; IMAC's never goes further."""
    return max((horizon(stop_start_time) for horizon in HORIZONS), key=len)
