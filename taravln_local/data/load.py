"""Find and load A2A episodes from a dataset root in the authors' layout.

A dataset root holds one folder per episode, ``{place}_{id}/`` with ``info.json``, ``label.json``
and ``frames/``. Discovery is tolerant (anything named ``word_number`` that holds one of the two
JSON files counts, so a misnamed scene shows up as an aborted episode instead of vanishing); loading
is where problems become :class:`~taravln_local.errors.EpisodeAborted`::

    >>> ids = discover_episodes(Path("A2A"))            # ['farm_1', 'farm_2', ..., 'village_9']
    >>> ep = load_episode(Path("A2A"), "farm_1", strict=False)
    >>> ep.stop_start_time, ep.length, ep.warnings
    (12.0, -1.0, [])

``strict=False`` is the faithful mode (only what stops the authors' pipeline aborts); ``strict=True``
is the corrected mode. See :mod:`taravln_local.data.validate` for the list of checks.

Nothing under the root that leads outside it is read: an episode folder, ``frames/``, a frame or a JSON
file that is a link out of the root aborts its episode, unless ``follow_links=True`` (``--follow_links``).
The root itself may be a link (a dataset on another disk); it is resolved once (:mod:`.safe_files`).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Callable

from taravln_local.data.episode import SCENES, Episode, Segment, scene_of
from taravln_local.data.safe_files import Confinement
from taravln_local.data.validate import validate_episode_dir
from taravln_local.errors import EpisodeAborted, UsageError
from taravln_local.timecode import Timecode, horizon_tara

# --instruction_field: the original, or one of A2A-MI's mistake-injected copies (IMAC-AgriVLN's benchmark
# argument: a -> MIa, n -> MIn, v -> MIv, f -> instruction; docs/evaluator.md §5.1)
INSTRUCTION_FIELDS = ("instruction", "MIa", "MIn", "MIv")

EPISODE_DIR = re.compile(r"^([A-Za-z]+)_([0-9]+)$")


def episode_sort_key(episode_id: str) -> tuple[int, str, int]:
    """The authors' order: scene order of ``statistic.py``, then numeric id (unknown scenes last)."""
    m = EPISODE_DIR.match(episode_id)
    if not m:
        return (len(SCENES) + 1, episode_id, 0)
    place, num = m.group(1), int(m.group(2))
    rank = SCENES.index(place) if place in SCENES else len(SCENES)
    return (rank, place, num)


def discover_episodes(root: Path) -> list[str]:
    """Episode ids under ``root``, sorted by scene order then numeric id.

    Raises :class:`UsageError` (one line) when ``root`` is missing, not a folder, or holds no
    episode folder at all -- the CLI turns that into exit code 2.
    """
    root = Path(root)
    if not root.exists():
        raise UsageError(f"dataset root {root} does not exist")
    if not root.is_dir():
        raise UsageError(f"dataset root {root} is not a directory")
    try:
        entries = list(root.iterdir())
    except OSError as e:
        raise UsageError(f"dataset root {root} cannot be listed ({e.strerror or e})") from None
    ids = [
        p.name
        for p in entries
        if EPISODE_DIR.match(p.name) and p.is_dir()
        and ((p / "info.json").exists() or (p / "label.json").exists())
    ]
    if not ids:
        raise UsageError(
            f"dataset root {root} holds no episode folders ({{place}}_{{id}}/ with info.json or label.json)"
        )
    return sorted(ids, key=episode_sort_key)


def load_episode(root: Path, episode_id: str, strict: bool = False, frames: bool = True,
                 follow_links: bool = False, horizon: Callable[[float], list[Timecode]] = horizon_tara,
                 instruction_field: str = "instruction") -> Episode:
    """Read and validate one episode; raises :class:`EpisodeAborted` on the first fatal problem.

    ``frames=False`` skips the frame checks: ``score`` needs labels and info only. ``follow_links``
    follows links that leave the dataset root (refused by default).

    ``Episode.length`` keeps the raw ``info.json`` value (``None`` when the key is missing: the
    faithful evaluator reproduces what the authors' code does with that, Q13). Non-fatal findings
    are in ``Episode.warnings``.

    ``horizon`` names the frames the decision loop will read (the variant's, ``revisions.py``).
    ``instruction_field`` picks the text the model reads (A2A-MI: ``MIa`` / ``MIn`` / ``MIv``); the
    ``instruction`` field is then kept as ``Episode.clean_instruction``, and an episode without the field
    is aborted.
    """
    episode_dir = Path(root) / episode_id
    if not episode_dir.is_dir():
        raise EpisodeAborted(f"{episode_id}: episode folder: not found under {root}", "FileNotFoundError")
    inside = Confinement.of(root, follow_links)
    v = validate_episode_dir(episode_dir, strict=strict, horizon=horizon if frames else None, inside=inside)
    fatal = v.first_fatal
    if fatal is not None:
        raise fatal.to_abort()
    assert v.info is not None and v.labels_raw is not None  # no fatal problem means both parsed
    info = v.info
    labels = [
        Segment(float(e["time_range"][0]), float(e["time_range"][1]), e["action"]) for e in v.labels_raw
    ]
    instruction, clean = info["instruction"], None
    if instruction_field != "instruction":
        instruction, clean = _mistake_injected(info, episode_id, instruction_field), info["instruction"]
    count = info.get("subtask_count")
    valid_count = isinstance(count, int) and not isinstance(count, bool) and count >= 1
    return Episode(
        episode_id=episode_id,
        scene=scene_of(episode_id),
        root=episode_dir,
        instruction=instruction,
        clean_instruction=clean,
        labels=labels,
        length=info.get("length"),
        subtask_count=count if valid_count else None,
        info=info,
        warnings=v.warnings,
    )


def _mistake_injected(info: dict, episode_id: str, name: str) -> str:
    """The A2A-MI field ``name`` of ``info.json``, or the episode's one-line abort."""
    if name not in INSTRUCTION_FIELDS:
        raise ValueError(f"unknown instruction field {name!r}; expected one of {INSTRUCTION_FIELDS}")
    text = info.get(name)
    if text is None:
        raise EpisodeAborted(f"{episode_id}: info.json: no {name!r} field (--instruction_field {name} reads the "
                             "A2A-MI instruction)")
    if not isinstance(text, str) or not text.strip():
        raise EpisodeAborted(f"{episode_id}: info.json: {name} is not a non-empty string "
                             f"(got {type(text).__name__})")
    return text
