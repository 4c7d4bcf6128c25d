"""The data layer's validation, faithful and strict, as one list of problems for an episode folder.

``prepare`` must only produce episodes that both evaluation modes accept, and ``--check`` must say
everything ``run`` would refuse, in either mode. Both call :func:`taravln_local.data.validate.validate_episode_dir`
twice and merge the findings: a problem fatal in either mode is a problem (the faithful "label error" line
is dropped when the strict run already names the same defect, so one defect stays one line); the
rest are warnings. Nothing here is a new check.

    >>> problems, warnings = episode_problems(Path("my_a2a/farm_903"), Confinement.of("my_a2a"))
    >>> problems
    ["farm_903: label.json: entry 0 ends at 3.0 but entry 1 starts at 2.5 (overlap)"]
"""

from __future__ import annotations

from pathlib import Path

from taravln_local.data.safe_files import Confinement
from taravln_local.data.validate import check_frame_readable, validate_episode_dir
from taravln_local.errors import EpisodeAborted
from taravln_local.timecode import longest_horizon

UPSTREAM_CHECK = "upstream_label_check"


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
