"""Checks on one A2A episode folder, before any model is called.

Two audiences. The *faithful* run must drop exactly the episodes the authors' pipeline would lose --
the ones ``home.py`` skips as ``label error`` and the ones it crashes on (no ``[STOP]`` label,
broken JSON, a missing frame ...) -- and say which exception the authors' code would have raised
(docs/evaluator.md Q23, Q28). The *strict* (corrected) run additionally refuses labels the authors'
code would silently mis-score, such as zero-length or backwards segments.

Every finding is a :class:`Problem` whose ``reason`` is one line naming the episode and the file::

    >>> v = validate_episode_dir(Path("A2A/farm_3"), strict=False)
    >>> v.first_fatal.reason
    'farm_3: label.json: no [STOP] segment'
    >>> v.first_fatal.upstream_exception
    'TypeError'

Checks run in the order the authors' pipeline meets the data (scene, label check, instruction,
decision loop, evaluation), so the first fatal problem is the one that would have stopped it.
Frames are only checked for *existence* here (a directory listing, cheap on 1,560 episodes: it also tells
links and FIFOs apart without a system call per frame); the runner decodes each frame as it is used with
:func:`check_frame_readable`.

Every file is read through :mod:`.safe_files`: nothing under the root that leads outside it is read (unless
``--follow_links``), only regular files are opened, JSON files are size-capped, frames are bounded by
:mod:`.frame_image`. Each refusal is one more fatal :class:`Problem`, with ``upstream_exception`` what the
authors' plain ``open()`` would have raised (``None`` where it follows the link, hangs or reads on).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from taravln_local.actions import LABEL_ACTIONS, STOP
from taravln_local.data.episode import SCENES, Segment, first_stop_start, scene_of
from taravln_local.data.frame_image import MAX_FRAME_BYTES, BadFrame, decode_frame
from taravln_local.data.safe_files import MAX_JSON_BYTES, Confinement, Refused, require_regular
from taravln_local.errors import EpisodeAborted
from taravln_local.timecode import Timecode, horizon_tara

UPSTREAM_LABEL_ERROR = "label error (upstream check_label_format)"


@dataclass(frozen=True)
class Problem:
    """One finding. ``fatal`` problems abort the episode; the others travel as warnings."""

    episode_id: str
    file: str  # "label.json", "info.json", "frames/frame_3'4.jpg", "folder name"
    message: str
    fatal: bool
    kind: str  # stable short code for tests and reports, e.g. "no_stop", "gap", "frame_missing"
    upstream_exception: str | None = None  # what the authors' code raises here (None: it does not)

    @property
    def reason(self) -> str:
        return f"{self.episode_id}: {self.file}: {self.message}"

    def to_abort(self) -> EpisodeAborted:
        return EpisodeAborted(self.reason, self.upstream_exception)


@dataclass
class Validation:
    """Problems found in one folder, plus the parsed JSON (and the stop start time it gives) so the loader
    need not read it twice."""

    episode_id: str
    problems: list[Problem] = field(default_factory=list)
    info: dict[str, Any] | None = None
    labels_raw: list[Any] | None = None
    stop_start_time: float | None = None  # the first [STOP]'s start, once the labels' structure is valid

    @property
    def first_fatal(self) -> Problem | None:
        return next((p for p in self.problems if p.fatal), None)

    @property
    def warnings(self) -> list[str]:
        return [p.reason for p in self.problems if not p.fatal]


# --------------------------------------------------------------------------------------------
# The authors' label check, reproduced


def check_label_format_upstream(labels_raw: list) -> bool:
    """The authors' ``check_label_format`` on already-parsed labels (docs/evaluator.md §2, Q30).

    False if an action is not exactly one of the five label actions (case-sensitive) or if
    ``round(end_i, 3) != round(start_{i+1}, 3)`` anywhere. Nothing else is checked: ``[]``, a
    non-zero first start and descending-but-connected ranges all pass. Like the original it
    assumes list-of-dict structure; run :func:`check_label_structure` first.

        >>> check_label_format_upstream([])
        True
        >>> check_label_format_upstream([{"time_range": [0, 1], "action": "[forward]"}])
        False
    """
    for label in labels_raw:
        if label["action"] not in LABEL_ACTIONS:
            return False
    for i in range(len(labels_raw) - 1):
        if round(labels_raw[i]["time_range"][1], 3) != round(labels_raw[i + 1]["time_range"][0], 3):
            return False
    return True


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


# Numbers no episode can hold. JSON gives 1e308, NaN and Infinity (1e309) as floats, and the authors' code
# scores them (NE 5.6e307) or walks a horizon of 1e12 frames; here they are an episode problem in both modes.
MAX_LENGTH_M = 10_000.0  # a path length of 10 km; A2A walks are tens of metres, -1.0 (any value <= 0): unknown
MAX_STOP_START_S = 3_600.0  # an hour of recording: 18,000 decisions of 0.2 s before the STOP


def _absurd(x: float, bound: float) -> bool:
    """Not finite, or beyond ``bound`` either way (NaN compares false, so it is caught by the negation)."""
    return not -bound <= x <= bound


def check_label_structure(labels: Any) -> tuple[str, str] | None:
    """``(message, upstream_exception)`` for a label file the authors' code would crash on."""
    if not isinstance(labels, list):
        # iterating a dict yields its keys; ``key['action']`` then raises TypeError
        return f"not a list of segments (got {type(labels).__name__})", "TypeError"
    for i, entry in enumerate(labels):
        if not isinstance(entry, dict):
            return f"entry {i}: not an object (got {type(entry).__name__})", "TypeError"
        for key in ("time_range", "action"):
            if key not in entry:
                return f"entry {i}: missing key '{key}'", "KeyError"
        tr = entry["time_range"]
        if not (isinstance(tr, list) and len(tr) == 2 and all(_is_number(x) for x in tr)):
            return f"entry {i}: time_range must be [start, end] numbers, got {json.dumps(tr)}", "TypeError"
    return None


def _label_semantics(labels: list[dict]) -> list[tuple[str, str, bool]]:
    """Unknown actions, gaps/overlaps and backwards segments: ``(kind, message, upstream_rejects)``."""
    out = []
    for i, entry in enumerate(labels):
        if entry["action"] not in LABEL_ACTIONS:
            out.append(("action", f"entry {i}: unknown action {entry['action']!r}", True))
    for i in range(len(labels) - 1):
        end, nxt = labels[i]["time_range"][1], labels[i + 1]["time_range"][0]
        if round(end, 3) != round(nxt, 3):
            what = "gap" if nxt > end else "overlap"
            out.append(("gap", f"entry {i} ends at {end} but entry {i + 1} starts at {nxt} ({what})", True))
    for i, entry in enumerate(labels):
        start, end = entry["time_range"]
        if not end > start:
            out.append(("duration", f"entry {i}: end {end} is not after start {start}", False))
    return out


# --------------------------------------------------------------------------------------------
# The whole folder


def _read_json(path: Path, inside: Confinement) -> tuple[Any, tuple[str, str | None] | None]:
    """Parsed JSON, or ``(None, (message, upstream_exception))``."""
    try:
        text = inside.read(path, MAX_JSON_BYTES).decode("utf-8")
    except Refused as e:
        return None, (str(e), e.upstream)
    except FileNotFoundError:
        return None, ("missing file", "FileNotFoundError")
    except UnicodeDecodeError as e:
        return None, (f"not UTF-8 text ({e.reason} at byte {e.start})", "UnicodeDecodeError")
    except OSError as e:
        return None, (f"unreadable ({e.strerror or e})", type(e).__name__)
    try:
        return json.loads(text), None
    except json.JSONDecodeError as e:
        return None, (f"invalid JSON ({e.msg}: line {e.lineno} column {e.colno})", "JSONDecodeError")
    except ValueError as e:  # an integer of more digits than Python converts (its message names the limit)
        return None, (f"invalid JSON ({str(e).split(';')[0]})", "ValueError")
    except RecursionError:  # what the authors' json.load raises too
        return None, ("invalid JSON (nested deeper than Python's stack)", "RecursionError")


def validate_episode_dir(
    episode_dir: Path,
    strict: bool,
    horizon: Callable[[float], list[Timecode]] | None = horizon_tara,
    inside: Confinement | None = None,
) -> Validation:
    """All problems of ``episode_dir`` (named ``{place}_{id}``), in pipeline order.

    ``strict=False`` is the faithful mode: only what stops the authors' pipeline is fatal.
    ``horizon`` maps the stop start time to the frames the decision loop will read; ``None`` checks
    no frames (scoring reads labels, info and run files only, as the authors' evaluator does).
    ``inside`` is the dataset root files must stay in (default: the folder holding ``episode_dir``); an
    episode folder that leads outside it is the one problem, nothing in it is read.
    """
    episode_id = episode_dir.name
    v = Validation(episode_id)
    inside = inside or Confinement.of(episode_dir.parent)

    def add(file: str, message: str, fatal: bool, kind: str, upstream: str | None = None) -> None:
        v.problems.append(Problem(episode_id, file, message, fatal, kind, upstream))

    # 0. the folder itself -- a link out of the dataset root is not followed (unless --follow_links)
    try:
        inside.check(episode_dir)
    except Refused as e:
        add("episode folder", str(e), True, "folder_outside", e.upstream)
        return v

    # 1. scene -- home.get_api_key raises ValueError for an unknown place
    place = scene_of(episode_id)
    if place not in SCENES:
        add("folder name", f"unknown scene {place!r} (expected one of {', '.join(SCENES)})",
            True, "scene", "ValueError")

    _check_label_file(v, episode_dir, strict, inside, add)  # 2. label.json
    _check_info_file(v, episode_dir, strict, inside, add)  # 3. info.json
    sst = v.stop_start_time

    # 4. frames the decision loop will read
    if horizon is not None and sst is not None and v.first_fatal is None:
        _check_frames(episode_dir, horizon(sst), add, inside)
    return v


def _check_label_file(v: Validation, episode_dir: Path, strict: bool, inside: Confinement,
                      add: Callable[..., None]) -> None:
    """label.json: the authors' check_label_format, then what decide / evaluate do with it. Fills
    ``v.labels_raw`` and ``v.stop_start_time`` once the structure is valid."""
    labels, err = _read_json(episode_dir / "label.json", inside)
    if err:
        add("label.json", err[0], True, "label_json", err[1])
        return
    structural = check_label_structure(labels)
    if structural:
        add("label.json", structural[0], True, "label_structure", structural[1])
        return
    v.labels_raw = labels
    semantics = _label_semantics(labels)
    if not strict and not check_label_format_upstream(labels):
        first = next(msg for _, msg, rejects in semantics if rejects)
        # home.py prints "label error" and skips the episode: no exception is raised
        add("label.json", f"{UPSTREAM_LABEL_ERROR}: {first}", True, "upstream_label_check")
    for kind, msg, _ in semantics:
        add("label.json", msg, strict, kind)
    segments = [Segment(e["time_range"][0], e["time_range"][1], e["action"]) for e in labels]
    sst = v.stop_start_time = first_stop_start(segments)
    n_stops = sum(1 for seg in segments if seg.action == STOP)
    if sst is None:
        add("label.json", "no [STOP] segment", True, "no_stop", "TypeError")  # Q23
    elif _absurd(sst, MAX_STOP_START_S) or sst < 0:
        add("label.json", f"the [STOP] starts at {sst} s, not a time in 0 .. {MAX_STOP_START_S:g} s",
            True, "stop_range")
    elif n_stops > 1:
        add("label.json", f"{n_stops} [STOP] segments; the first (start {sst}) "
            "defines the stop time", False, "several_stops")
    if labels and labels[0]["time_range"][0] != 0:
        add("label.json", f"first segment starts at {labels[0]['time_range'][0]}, not 0; "
            "earlier predictions match no label", False, "late_start")


def _check_info_file(v: Validation, episode_dir: Path, strict: bool, inside: Confinement,
                     add: Callable[..., None]) -> None:
    """info.json: the instruction for the translator, the length for the evaluator. Fills ``v.info``."""
    info, err = _read_json(episode_dir / "info.json", inside)
    if err:
        add("info.json", err[0], True, "info_json", err[1])
    elif not isinstance(info, dict):
        add("info.json", f"not an object (got {type(info).__name__})", True, "info_json", "AttributeError")
    else:
        v.info = info
        _check_info(info, episode_id=v.episode_id, strict=strict, add=add)


def _check_info(info: dict, episode_id: str, strict: bool, add: Callable[..., None]) -> None:
    if "instruction" not in info:
        add("info.json", "no 'instruction' key", True, "instruction", "KeyError")
    elif not isinstance(info["instruction"], str):
        add("info.json", f"instruction is not a string (got {type(info['instruction']).__name__})",
            True, "instruction")
    elif not info["instruction"].strip():
        add("info.json", "instruction is empty", False, "instruction_empty")
    if "length" not in info:
        # Q13: faithful evaluation crashes only on a valid stop or deviation; corrected uses -1
        add("info.json", "no 'length' key (faithful: evaluator decides, Q13; corrected: -1.0, speed branch)",
            False, "length_missing")
    elif not _is_number(info["length"]) and info["length"] is not None:
        add("info.json", f"length is not a number (got {json.dumps(info['length'])})", strict, "length_type")
    elif info["length"] is not None and _absurd(info["length"], MAX_LENGTH_M):
        add("info.json", f"length {info['length']!r} is not a path length in metres (finite, at most "
            f"{MAX_LENGTH_M:g}; -1.0 when unknown)", True, "length_range")
    if "subtask_count" in info:
        n = info["subtask_count"]
        if not (isinstance(n, int) and not isinstance(n, bool) and n >= 1):
            add("info.json", f"subtask_count must be an integer >= 1 (got {json.dumps(n)})", strict,
                "subtask_count")
    if "episode_id" in info and info["episode_id"] != episode_id:
        add("info.json", f"episode_id {info['episode_id']!r} differs from the folder name", False,
            "episode_id")


def _check_frames(episode_dir: Path, needed: list[Timecode], add: Callable[..., None],
                  inside: Confinement) -> None:
    """Each needed frame is listed, a regular file, and inside the root: from the listing's file types,
    so only links cost a ``stat`` (the decode is :func:`check_frame_readable`'s, one frame at a time)."""
    frames_dir = episode_dir / "frames"
    try:
        inside.check(frames_dir)
        with os.scandir(frames_dir) as it:
            present = {e.name: e for e in it}
    except Refused as e:
        add("frames/", str(e), True, "frame_outside", e.upstream)
        return
    except OSError:
        add("frames/", "missing folder", True, "frame_missing", "FileNotFoundError")
        return
    for t in needed:
        name = f"frame_{t}.jpg"
        entry = present.get(name)
        try:
            if entry is None:
                add(f"frames/{name}", f"missing (the decision loop reads 0'0..{needed[-1]})", True,
                    "frame_missing", "FileNotFoundError")
                return
            if entry.is_symlink():
                inside.check(entry.path)
            if not entry.is_file():
                require_regular(entry.path)  # Refused naming the kind, or the OSError of a dangling link
        except Refused as e:
            add(f"frames/{name}", str(e), True, "frame_unsafe", e.upstream)
            return
        except OSError as e:
            add(f"frames/{name}", f"unreadable ({e.strerror or e})", True, "frame_missing", type(e).__name__)
            return


def check_frame_readable(path: Path, episode_id: str | None = None, *, root: Path | None = None,
                         follow_links: bool = False) -> None:
    """Check one frame just before it is sent to a model; raises :class:`EpisodeAborted`.

    The frame must lie inside ``root`` (default: the dataset root of the layout,
    ``root/{episode}/frames/frame_*.jpg``) unless ``follow_links``, be a regular file, and decode
    completely within :mod:`.frame_image`'s bounds -- one read, one decode. The reason names the frame
    relative to the episode folder, e.g. ``farm_3: frames/frame_2'4.jpg: unreadable image (image file is
    truncated)``.
    """
    path = Path(path)
    episode_id = episode_id or path.parent.parent.name
    where = f"{episode_id}: {path.parent.name}/{path.name}"
    inside = Confinement.of(root if root is not None else path.parent.parent.parent, follow_links)
    try:
        decode_frame(inside.read(path, MAX_FRAME_BYTES))
    except FileNotFoundError:
        raise EpisodeAborted(f"{where}: missing", "FileNotFoundError") from None
    except Refused as e:
        raise EpisodeAborted(f"{where}: {e}", e.upstream) from None
    except BadFrame as e:
        raise EpisodeAborted(f"{where}: {e}", None) from None
    except OSError as e:
        raise EpisodeAborted(f"{where}: unreadable ({e.strerror or e})", type(e).__name__) from None
