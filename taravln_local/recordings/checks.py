"""The data layer's validation, faithful and strict, as one list of problems for an episode folder.

``prepare`` must only produce episodes that both evaluation modes accept, and ``--check`` must say
everything ``run`` would refuse, in either mode. Both call :func:`taravln_local.data.validate.validate_episode_dir`
twice and merge the findings: a problem fatal in either mode is a problem (the faithful "label error" line
is dropped when the strict run already names the same defect, so one defect stays one line); the
rest are warnings. Nothing here is a new check.

    >>> problems, warnings = episode_problems(Path("my_a2a/farm_903"), Confinement.of("my_a2a"))
    >>> problems
    ["farm_903: label.json: entry 0 ends at 3.0 but entry 1 starts at 2.5 (overlap)"]
    >>> sampling_bound([{"time_range": [0, 2.0], "action": "[FORWARD]"},
    ...                 {"time_range": [2.0, 999], "action": "[STOP]"}])     # 2'8 + 1 s
    Fraction(19, 5)

:func:`sampling_bound` is how far ``prepare`` samples a video for its labels: a 17 KB clip whose last frame
has pts 3600 s must not become 18,000 frames when the decision loop reads 15.
"""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path
from typing import Any

from taravln_local.data.episode import Segment, first_stop_start
from taravln_local.data.safe_files import Confinement
from taravln_local.data.validate import MAX_STOP_START_S, check_frame_readable, validate_episode_dir
from taravln_local.errors import EpisodeAborted
from taravln_local.timecode import longest_horizon

UPSTREAM_CHECK = "upstream_label_check"
#: Video sampled past the last frame any variant's decision loop reads (the STOP itself stays in view).
MARGIN_S = Fraction(1)


def episode_problems(episode_dir: Path, inside: Confinement, frames: bool = True,
                     decode: bool = False) -> tuple[list[str], list[str]]:
    """``(problems, warnings)`` of ``episode_dir``, one line each; ``frames`` checks the decision loop's frames
    are there (listed, regular files, inside the root) for every ``--protocol_variant``'s horizon; ``decode``
    then, when nothing else is wrong, decodes them as ``run`` does, the first one that does not decode being
    the one problem."""
    horizon = longest_horizon if frames else None
    strict = validate_episode_dir(episode_dir, strict=True, horizon=horizon, inside=inside)
    faithful = validate_episode_dir(episode_dir, strict=False, horizon=horizon, inside=inside)
    fatal = [p for p in strict.problems if p.fatal]
    problems = [p.reason for p in fatal]
    for p in faithful.problems:
        same_defect = p.kind == UPSTREAM_CHECK and any(p.message.endswith(q.message) for q in fatal)
        if p.fatal and p.reason not in problems and not same_defect:
            problems.append(p.reason)
    warnings = []
    for w in strict.warnings + faithful.warnings:
        if w not in problems and w not in warnings:
            warnings.append(w)
    if frames and decode and not problems:
        assert strict.stop_start_time is not None  # validated: a [STOP] label exists
        try:
            for t in longest_horizon(strict.stop_start_time):
                check_frame_readable(episode_dir / "frames" / f"frame_{t}.jpg", strict.episode_id,
                                     root=Path(inside.root), follow_links=inside.follow_links)
        except EpisodeAborted as e:
            problems = [e.reason]
    return problems, warnings


def sampling_bound(label: list[dict[str, Any]]) -> Fraction:
    """The last grid time ``prepare`` writes for ``label`` (accepted by the data layer: a [STOP] exists).

    The longest decision horizon's last frame plus :data:`MARGIN_S`; later if a label boundary lies later
    (a segment after the first STOP), so that :func:`.labels.past_video_end` sees the video reach it -- but
    never past the latest STOP start the data layer accepts plus the margin."""
    segments = [Segment(s["time_range"][0], s["time_range"][1], s["action"]) for s in label]
    sst = first_stop_start(segments)
    assert sst is not None, "sampling_bound needs labels the data layer accepted"
    last = longest_horizon(sst)[-1]
    bound = last.seconds + Fraction(last.tenths, 10) + MARGIN_S
    boundaries = [seg.start for seg in segments] + [seg.end for seg in segments[:-1]]
    later = min(Fraction(max(boundaries)), Fraction(MAX_STOP_START_S) + MARGIN_S)
    return max(bound, later)
