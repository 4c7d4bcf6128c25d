"""The labels file of ``prepare``: one object per episode, with exactly the keys scripts rely on.

JSONL (one object a line; blank lines are skipped)::

    {"episode_id": "farm_901", "video": "walk.mp4", "instruction": "Walk to the red barrel and stop.",
     "length": 5.2, "label": [{"time_range": [0.0, 4.6], "action": "[FORWARD]"},
                              {"time_range": [4.6, 999], "action": "[STOP]"}]}

``label`` is the authors' ``label.json`` content and ``length`` the path length in metres of their
``info.json`` (``-1.0``: unknown, the evaluator then uses the walking speed). ``subtask_count`` (the
labelled number of subtasks, used by the low/high split) may be added; any other key is a typo and a
problem. CSV is the same with one row per segment (``episode_id,video,instruction,length,start,end,action``;
the episode's columns may be left empty after its first row), for labels kept in a spreadsheet.

This module checks only what the data layer cannot: the keys, the episode id (it becomes a folder
name), repeated ids, and -- once the video is decoded -- labels past the video's end. The instruction,
the length and the segments are checked by :mod:`taravln_local.data.validate` on the files written from
them (:mod:`.checks`). Every problem is one line naming the file, the line and the episode::

    labels.jsonl:3: farm_903: missing key 'instruction'
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from taravln_local.data.load import EPISODE_DIR
from taravln_local.errors import UsageError

KEYS = ("episode_id", "video", "instruction", "length", "label")
OPTIONAL_KEYS = ("subtask_count",)
CSV_COLUMNS = ("episode_id", "video", "instruction", "length", "start", "end", "action")
_EPISODE_COLUMNS = ("video", "instruction", "length", "subtask_count")
MAX_LABELS_BYTES = 64 << 20
MAX_EPISODE_ID_CHARS = 100  # it names a folder: file systems stop at 255 bytes, and no A2A id comes near 100
MAX_NAME_BYTES = 255  # one path component of a video's path


@dataclass(frozen=True)
class LabelEntry:
    """One episode of the labels file, as read (its fingerprint covers ``data`` exactly)."""

    where: str  # "labels.jsonl:3"
    data: dict[str, Any]

    @property
    def episode_id(self) -> str:
        return self.data["episode_id"]

    @property
    def video(self) -> str:
        return self.data["video"]

    def info(self) -> dict[str, Any]:
        """The ``info.json`` of the episode: the authors' three keys (and ``subtask_count`` if given)."""
        info = {"episode_id": self.episode_id, "instruction": self.data["instruction"], "length": self.data["length"]}
        if "subtask_count" in self.data:
            info["subtask_count"] = self.data["subtask_count"]
        return info

    def problem(self, message: str) -> str:
        return f"{self.where}: {self.episode_id}: {message}"


def read_labels(path: Path) -> tuple[list[LabelEntry], list[str]]:
    """The usable entries of ``path`` and one line per problem; :class:`UsageError` if it cannot be read."""
    path = Path(path)
    try:
        if path.stat().st_size > MAX_LABELS_BYTES:
            raise UsageError(f"--labels {path}: over {MAX_LABELS_BYTES >> 20} MiB; is this a labels file?")
        text = path.read_bytes().decode("utf-8-sig")
    except FileNotFoundError:
        raise UsageError(f"--labels {path}: file not found") from None
    except UnicodeDecodeError as e:
        raise UsageError(f"--labels {path}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    except OSError as e:
        raise UsageError(f"--labels {path}: cannot read ({e.strerror or e})") from None
    rows = _csv_rows(path, text) if path.suffix.lower() == ".csv" else _jsonl_rows(path, text)
    entries, problems = [], []
    for where, data in rows:
        if isinstance(data, str):  # already a problem
            problems.append(f"{where}: {data}")
            continue
        message = _key_problem(data)
        if message:
            eid = data.get("episode_id") if isinstance(data.get("episode_id"), str) else None
            if eid is not None and (len(eid) > MAX_EPISODE_ID_CHARS or _unencodable(eid)):
                eid = None  # the line number says which entry; the id itself is the problem
            problems.append(f"{where}: {eid}: {message}" if eid else f"{where}: {message}")
        else:
            entries.append(LabelEntry(where, data))
    return _unique(entries, problems)


def _unique(entries: list[LabelEntry], problems: list[str]) -> tuple[list[LabelEntry], list[str]]:
    """An id given twice is a problem for both: which one is right cannot be guessed."""
    first: dict[str, LabelEntry] = {}
    repeated: set[str] = set()
    for e in entries:
        if e.episode_id in first:
            repeated.add(e.episode_id)
            problems.append(e.problem(f"episode_id already used at {first[e.episode_id].where}; "
                                      "neither is prepared"))
        else:
            first[e.episode_id] = e
    return [e for e in entries if e.episode_id not in repeated], problems


def _reject_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a JSON number")


def _jsonl_rows(path: Path, text: str) -> list[tuple[str, Any]]:
    rows: list[tuple[str, Any]] = []
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        where = f"{path.name}:{n}"
        try:
            data = json.loads(line, parse_constant=_reject_constant)
        except json.JSONDecodeError as e:
            rows.append((where, f"not JSON ({e.msg} at column {e.colno}); one object per line"))
            continue
        except ValueError as e:  # NaN, or an integer of more digits than Python converts
            rows.append((where, f"not JSON ({str(e).split(';')[0]})"))
            continue
        except RecursionError:
            rows.append((where, "not JSON (nested deeper than Python's stack); one object per line"))
            continue
        rows.append((where, data if isinstance(data, dict) else f"not an object (got {type(data).__name__})"))
    return rows


def _key_problem(data: dict[str, Any]) -> str | None:
    missing = [k for k in KEYS if k not in data]
    instruction = data.get("instruction")
    if "instruction" not in missing and isinstance(instruction, str) and not instruction.strip():
        missing.append("instruction")  # blank: as good as missing for an episode of ours
    if missing:
        what = "key" if len(missing) == 1 else "keys"
        return f"missing {what} {', '.join(repr(k) for k in missing)} (each line needs {', '.join(KEYS)})"
    unknown = sorted(k for k in data if k not in KEYS + OPTIONAL_KEYS)
    if unknown:
        return (f"unknown key{'s' if len(unknown) > 1 else ''} {', '.join(repr(k) for k in unknown)} "
                f"(allowed: {', '.join(KEYS + OPTIONAL_KEYS)})")
    eid = data["episode_id"]
    if isinstance(eid, str) and len(eid) > MAX_EPISODE_ID_CHARS:
        return f"episode_id is {len(eid):,} characters long, over {MAX_EPISODE_ID_CHARS} (it names a folder)"
    if not isinstance(eid, str) or not EPISODE_DIR.match(eid):
        return f"episode_id must look like {{place}}_{{number}} (e.g. farm_901); got {json.dumps(eid)[:120]}"
    key = _unencodable(data)
    if key is not None:
        return f"{key} holds a lone surrogate (e.g. \\ud800), which no UTF-8 file can store: not text"
    if data["length"] is None:  # the authors' evaluator crashes on it (Q13); the data layer lets it through
        return "length must be a number of metres (-1.0 when unknown); got null"
    return _video_problem(data["video"])


def _video_problem(video: Any) -> str | None:
    """What makes ``video`` no path this system can look up (the lookup would raise, not answer)."""
    if not isinstance(video, str) or not video.strip():
        return f"video must be a file name or path; got {json.dumps(video)[:120]}"
    if "\0" in video:
        return "video holds a NUL character; not a path"
    if any(len(part.encode("utf-8")) > MAX_NAME_BYTES for part in Path(video).parts):
        return f"video has a path component over {MAX_NAME_BYTES} bytes; no file system holds it"
    try:
        Path(video).expanduser()
    except RuntimeError as e:  # "~nobody/walk.mp4": no such user's home
        return f"video {video[:80]!r}: {e}"
    return None


def _unencodable(data: Any) -> str | None:
    """The top-level key of the first string in ``data`` that UTF-8 cannot encode (a lone surrogate from a
    JSON escape), or None. Iterative: a label nested hundreds deep is walked like any other."""
    stack: list[tuple[str, Any]] = [(str(k), v) for k, v in data.items()] if isinstance(data, dict) else [("", data)]
    while stack:
        key, value = stack.pop()
        if isinstance(value, dict):
            stack.extend((key, v) for v in list(value) + list(value.values()))
        elif isinstance(value, list):
            stack.extend((key, v) for v in value)
        elif isinstance(value, str):
            try:
                value.encode("utf-8")
            except UnicodeEncodeError:
                return key or "the text"
    return None


# ------------------------------------------------------------------------------------------------ CSV
def _number(text: str) -> Any:
    """``"5"`` -> 5, ``"5.2"`` -> 5.2; anything else stays text, for the data layer to name."""
    text = text.strip()
    if re.fullmatch(r"[-+]?\d+", text):
        return int(text)
    try:
        value = float(text)
    except ValueError:
        return text
    return value if math.isfinite(value) else text


def _csv_rows(path: Path, text: str) -> list[tuple[str, Any]]:
    reader = csv.DictReader(io.StringIO(text, newline=""))
    header = [h.strip() for h in reader.fieldnames or []]
    missing = [c for c in CSV_COLUMNS if c not in header]
    unknown = [c for c in header if c not in CSV_COLUMNS + OPTIONAL_KEYS]
    if missing or unknown:
        raise UsageError(f"--labels {path}: CSV columns must be {','.join(CSV_COLUMNS)} (optionally "
                         f"{','.join(OPTIONAL_KEYS)}); missing {missing}, unknown {unknown}")
    reader.fieldnames = header
    episodes: dict[str, tuple[str, dict[str, Any]]] = {}
    bad: dict[str, str] = {}
    out: list[tuple[str, Any]] = []
    for row in reader:
        n = reader.line_num
        where = f"{path.name}:{n}"
        cells = {k: (v or "").strip() for k, v in row.items() if k is not None}
        eid = cells.get("episode_id", "")
        if not eid:
            out.append((where, "empty episode_id"))
            continue
        if eid in bad:
            continue
        if eid not in episodes:
            data: dict[str, Any] = {"episode_id": eid, "label": []}
            for col in _EPISODE_COLUMNS:
                if cells.get(col, ""):
                    data[col] = _number(cells[col]) if col in ("length", "subtask_count") else cells[col]
            episodes[eid] = (where, data)
        first_where, data = episodes[eid]
        for col in _EPISODE_COLUMNS:
            given = cells.get(col, "")
            if given and where != first_where:
                value = _number(given) if col in ("length", "subtask_count") else given
                if data.get(col) != value:
                    bad[eid] = f"{eid}: {col} differs from {first_where} (leave it empty on later rows)"
                    out.append((where, bad[eid]))
                    break
        else:
            data["label"].append({"time_range": [_number(cells["start"]), _number(cells["end"])],
                                  "action": cells["action"]})
    out.extend((where, data) for eid, (where, data) in episodes.items() if eid not in bad)
    return out


# ------------------------------------------------------------------------------------ labels vs video
def past_video_end(label: list[dict[str, Any]], end_s: float) -> str | None:
    """The first segment boundary at or past the video's end, as one line; ``None`` when all lie inside.

    Every segment must start before the end and end by it -- except the last one's end, which may stay
    open (the authors' template ends the final ``[STOP]`` at 999). Boundaries are compared at 3 decimals,
    as the authors' label check does. Call it on labels the data layer has accepted.
    """
    end = round(end_s, 3)
    for i, seg in enumerate(label):
        start, stop = seg["time_range"]
        if round(start, 3) >= end:
            return f"label.json: entry {i} starts at {start} s, not before the end of the video ({end_s:.2f} s)"
        if i < len(label) - 1 and round(stop, 3) > end:
            return f"label.json: entry {i} ends at {stop} s, past the end of the video ({end_s:.2f} s)"
    return None
