"""Time strings of the A2A layout (``S'T``) and the 0.2 s step grid.

The authors name frames ``frame_{S}'{T}.jpg`` with ``S`` whole seconds (no padding) and ``T`` tenths,
always even because the decision loop advances by 0.2 s. The conversion is the authors' exactly:
``int(S) + int(T) / 10`` -- so ``"1'10"`` is 2.0 and a decimal point is an error.

    >>> to_seconds("4'2")
    4.2
    >>> [str(t) for t in horizon_tara(0.8)]
    ["0'0", "0'2", "0'4", "0'6", "0'8"]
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


def horizon_tara(stop_start_time: float) -> list[Timecode]:
    """Frames the T-araVLN decision loop visits: ``0'0 .. int(sst)'8`` (``t_a < int(sst) + 1``)."""
    max_seconds = int(stop_start_time) + 1
    out, t = [], Timecode(0, 0)
    while t.seconds < max_seconds:
        out.append(t)
        t = t.next()
    return out
