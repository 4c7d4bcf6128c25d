"""The one part of a report that is copied, not recomputed: each run's ``profile`` (timings, token counts).

Scores are recomputed from the records (:mod:`.inputs`); timings cannot be, so the latency table and chart
show the profile as ``results.json`` holds it -- and say so in their caption. What no run writes is not
shown as if it were measured: a time or rate that is NaN, infinite, negative or over
:data:`MAX_SECONDS_OR_RATE` (a p50 of ``-1.0``, ``1e308`` s) becomes unknown (``-`` in the table, no bar
in the chart), with one warning naming the fields; a count that is negative or over :data:`MAX_COUNT` makes
the folder unusable (one line), as a count cannot be unknown.

    dropped = plausible_profile(results.profile)    # fixed in place; ['decide.latency_s.p50']
"""

from __future__ import annotations

import math
from dataclasses import fields

from taravln_local.errors import UsageError
from taravln_local.outputs.json_block import JsonBlock
from taravln_local.outputs.results import Profile

#: over 31 years, or a billion tokens a second: no run measures that
MAX_SECONDS_OR_RATE = 1e9
MAX_COUNT = 10**12
_BOOKKEEPING = ("unknown", "read_keys")


def _implausible(value: float) -> bool:
    return not math.isfinite(value) or value < 0 or value > MAX_SECONDS_OR_RATE


def _check_block(block: JsonBlock, where: str, dropped: list[str], todo: list[tuple[JsonBlock, str]]) -> None:
    """One block's own numbers: floats made unknown, counts refused; nested blocks queued on ``todo``."""
    for f in fields(block):
        if f.name in _BOOKKEEPING:
            continue
        value, name = getattr(block, f.name), f"{where}{f.name}"
        if isinstance(value, JsonBlock):
            todo.append((value, f"{name}."))
        elif isinstance(value, list):
            todo.extend((v, f"{name}[{i}].") for i, v in enumerate(value) if isinstance(v, JsonBlock))
        elif isinstance(value, float) and _implausible(value):
            dropped.append(name)
            setattr(block, f.name, None if f.default is None else 0.0)
        elif isinstance(value, int) and not isinstance(value, bool) and not 0 <= value <= MAX_COUNT:
            raise UsageError(f"profile.{name} is {value}; a count is between 0 and {MAX_COUNT:,}")


def plausible_profile(profile: Profile | None) -> list[str]:
    """Make ``profile``'s implausible times and rates unknown, in place (it is the report's own copy of the
    file); the names of those fields. :class:`UsageError` (the caller names the folder) for an impossible count."""
    dropped: list[str] = []
    todo: list[tuple[JsonBlock, str]] = [(profile, "")] if profile is not None else []
    while todo:  # iterative: a hand-made file can nest ``ranks`` as deep as the JSON reader allows
        block, where = todo.pop()
        _check_block(block, where, dropped, todo)
    return sorted(dropped)
