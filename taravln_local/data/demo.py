"""The synthetic demo set behind ``--dataset demo``, and an oracle that solves it.

A2A itself is not public, so the demo set is what every command can run on: twelve short
episodes (two per scene, one low- and one high-complexity each) written in the authors' exact
layout, generated deterministically on first use and cached::

    >>> root = ensure_demo_dataset()            # ~/.cache/taravln_local/demo-v2 (or $TARAVLN_CACHE/demo-v2)
    >>> sorted(p.name for p in root.iterdir())[:3]
    ['farm_1', 'farm_2', 'forest_1']
    >>> responses = demo_replay_responses(root)  # also saved as root / "oracle_responses.json"
    >>> responses["farm_1"]["decide"]["7'6"].splitlines()[1]
    '<action> [STOP] </action>'

The build happens in a temporary folder that is renamed into place, so an interrupted or
concurrent build never leaves a half-written set behind; a marker file holds the version and a
fingerprint of the scripts, and a set is reused only when both match.

The oracle responses (``--model replay --model_args responses=.../oracle_responses.json``) are
what perfect models would answer: the reference translation, the reference subtask list, and at
every frame of the decision horizon the labelled action (during ``[WAIT]`` the next action) with
the subtask states advanced one change per step. A replay of them scores SR 1 on every demo
episode, which makes end-to-end tests meaningful.

Each ``info.json`` also holds A2A-MI's ``MIa``, ``MIn`` and ``MIv`` (:mod:`.mistakes`: one mistake each that
frame 0'0 contradicts), after the keys above, and the set has one oracle file per field
(``oracle_responses_MIa.json`` ...) for ``--instruction_field``: the text-only translator keeps the mistake,
the one that sees frame 0'0 (``translator_vision``) and IMAC's ``repair`` correct it, ``check`` answers at every
frame (``None.``: the list built from the corrected text has nothing left to fix), ``stl`` and ``decide`` as
the clean oracle's (SR 1)::

    >>> mi = json.loads((root / "oracle_responses_MIa.json").read_text())
    >>> mi["farm_1"]["repair"].splitlines()[0]
    '<mistake> blue barrel </mistake>'
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path

from taravln_local.actions import FORWARD, LEFT_ROTATE, RIGHT_ROTATE, STOP, WAIT
from taravln_local.data import render
from taravln_local.data.episode import Segment, first_stop_start
from taravln_local.data.instructions import DEMO_EPISODES, DemoEpisode, Landmark
from taravln_local.data.load import discover_episodes, load_episode
from taravln_local.data.mistakes import DEMO_MISTAKES, MISTAKE_CLASSES, MISTAKE_FIELDS, DemoMistake
from taravln_local.timecode import Timecode, longest_horizon

DEMO_VERSION = 2  # 2: frames and oracle answers cover every variant's decision horizon
MARKER = ".demo-complete.json"
RESPONSES_FILE = "oracle_responses.json"
MI_RESPONSES_FILE = "oracle_responses_{}.json"  # one per A2A-MI field: oracle_responses_MIa.json ...
EXTRA_FRAMES = 2  # frames exist past the decision horizon, as in the authors' recordings
JPEG_QUALITY = 85
INTERMEDIATE_APPROACH = 1.0  # metres left to a landmark that is passed on the way
FINAL_APPROACH = 0.25  # x landmark width: close enough to fill the view at [STOP]

_BY_ID = {ep.episode_id: ep for ep in DEMO_EPISODES}


# --------------------------------------------------------------------------------------------
# Labels and spans from the scripts


def _tenths(seconds: float) -> int:
    return int(round(seconds * 10))


def subtask_spans(ep: DemoEpisode) -> list[tuple[float, float]]:
    """``[start, end)`` of each subtask in seconds; the last one ends at 999 (with its [STOP])."""
    spans, t = [], 0
    for st in ep.subtasks:
        start = t
        for _, seconds in st.script:
            t = t + _tenths(seconds) if seconds is not None else 9990
        spans.append((start / 10, t / 10 if t < 9990 else 999))
    return spans


def demo_labels(ep: DemoEpisode) -> list[dict]:
    """The ``label.json`` content: contiguous segments, boundaries exact to a tenth, STOP to 999."""
    out, t = [], 0
    for st in ep.subtasks:
        for action, seconds in st.script:
            if seconds is None:
                out.append({"time_range": [t / 10, 999], "action": action})
            else:
                out.append({"time_range": [t / 10, (t + _tenths(seconds)) / 10], "action": action})
                t += _tenths(seconds)
    return out


def _segments(labels: list[dict]) -> list[Segment]:
    return [Segment(float(e["time_range"][0]), float(e["time_range"][1]), e["action"]) for e in labels]


def demo_world(ep: DemoEpisode) -> render.World:
    """Landmarks go where the script leaves the robot: just ahead of the end of its approach."""
    segs = _segments(demo_labels(ep))
    spans = subtask_spans(ep)
    final_target = ep.subtasks[-1].target
    placed: dict[str, tuple[Landmark, tuple[float, float]]] = {}
    for (start, end), st in zip(spans, ep.subtasks):
        forwards = [s for s in segs if s.action == FORWARD and start <= s.start < end]
        if forwards:
            gap = FINAL_APPROACH * st.target.width if st.target == final_target else INTERMEDIATE_APPROACH
            placed[st.target.name] = (st.target, render.ahead(render.integrate(segs, forwards[-1].end), gap))
        elif st.target.name not in placed:  # only turned to: put it well ahead of the turn's end
            placed[st.target.name] = (st.target, render.ahead(render.integrate(segs, min(end, 900)), 8.0))
    return render.World(ep.scene, segs, list(placed.values()), seed=ep.episode_id)


def frame_times(stop_start_time: float) -> list[Timecode]:
    """The longest decision horizon (every variant runs on the demo set) plus :data:`EXTRA_FRAMES` more."""
    times = longest_horizon(stop_start_time)
    for _ in range(EXTRA_FRAMES):
        times.append(times[-1].next())
    return times


# --------------------------------------------------------------------------------------------
# Building and caching


def fingerprint() -> str:
    """Changes whenever the scripts or the drawing parameters change: a cached set is then rebuilt."""
    parts = [DEMO_VERSION, repr(DEMO_EPISODES), repr(DEMO_MISTAKES), render.PALETTES, render.WIDTH, render.HEIGHT, render.FOV,
             render.FORWARD_SPEED, render.ROTATE_SPEED, JPEG_QUALITY, EXTRA_FRAMES]
    return hashlib.sha256(repr(parts).encode()).hexdigest()[:16]


def build_demo_dataset(dest: Path) -> None:
    """Write all demo episodes and the oracle responses into ``dest`` (no caching, no marker)."""
    dest = Path(dest)
    for ep in DEMO_EPISODES:
        folder = dest / ep.episode_id
        (folder / "frames").mkdir(parents=True, exist_ok=True)
        labels = demo_labels(ep)
        info = {"episode_id": ep.episode_id, "instruction": ep.instruction, "length": ep.length,
                "subtask_count": len(ep.subtasks)}
        info.update({f: m.instruction for f, m in DEMO_MISTAKES[ep.episode_id].items()})  # A2A-MI, after the rest
        (folder / "info.json").write_text(json.dumps(info, indent=4, ensure_ascii=False) + "\n", encoding="utf-8")
        # one segment per line, like the authors' label template
        lines = ",\n".join("    " + json.dumps(e) for e in labels)
        (folder / "label.json").write_text(f"[\n{lines}\n]\n", encoding="utf-8")
        world = demo_world(ep)
        sst = first_stop_start([Segment(e["time_range"][0], e["time_range"][1], e["action"]) for e in labels])
        for t in frame_times(sst):
            im = render.draw_frame(world, world.pose_at(t.value), t.value)
            im.save(folder / "frames" / f"frame_{t}.jpg", quality=JPEG_QUALITY, optimize=True)
    responses = demo_replay_responses(dest)
    (dest / RESPONSES_FILE).write_text(json.dumps(responses, indent=1, ensure_ascii=False) + "\n", encoding="utf-8")
    for name in MISTAKE_FIELDS:
        mi = demo_mi_replay_responses(dest, name)
        (dest / MI_RESPONSES_FILE.format(name)).write_text(json.dumps(mi, indent=1, ensure_ascii=False) + "\n",
                                                          encoding="utf-8")


def default_cache_root() -> Path:
    """``$TARAVLN_CACHE`` if set, else ``~/.cache/taravln_local``."""
    env = os.environ.get("TARAVLN_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "taravln_local"


def _is_complete(folder: Path) -> bool:
    try:
        marker = json.loads((folder / MARKER).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return marker.get("version") == DEMO_VERSION and marker.get("fingerprint") == fingerprint()


def ensure_demo_dataset(cache_dir: Path | None = None) -> Path:
    """The demo set's folder ``<cache_dir>/demo-v{DEMO_VERSION}``, building it first if needed.

    ``cache_dir`` defaults to :func:`default_cache_root`. The build is atomic (temporary folder,
    then rename); a concurrent builder that wins the rename is simply reused.
    """
    cache_root = Path(cache_dir).expanduser() if cache_dir is not None else default_cache_root()
    final = cache_root / f"demo-v{DEMO_VERSION}"
    if _is_complete(final):
        return final
    cache_root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.building-", dir=cache_root))
    try:
        build_demo_dataset(tmp)
        marker = {"version": DEMO_VERSION, "fingerprint": fingerprint(), "episodes": len(DEMO_EPISODES)}
        (tmp / MARKER).write_text(json.dumps(marker) + "\n", encoding="utf-8")
        if final.exists() and not _is_complete(final):  # an older version or a foreign folder
            stale = Path(tempfile.mkdtemp(prefix=f".{final.name}.stale-", dir=cache_root))
            final.rename(stale / "old")
            shutil.rmtree(stale, ignore_errors=True)
        try:
            tmp.rename(final)
        except OSError:
            if not _is_complete(final):
                raise
            shutil.rmtree(tmp, ignore_errors=True)  # another process finished first
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


# --------------------------------------------------------------------------------------------
# The oracle


def _action_at(labels: list[Segment], t: float) -> str:
    """The labelled action at ``t``; inside ``[WAIT]`` the next action (else the previous one)."""
    for i, seg in enumerate(labels):
        if seg.start <= t < seg.end:
            if seg.action != WAIT:
                return seg.action
            for other in labels[i + 1:] + labels[:i][::-1]:
                if other.action != WAIT:
                    return other.action
    return STOP


_WHERE = {FORWARD: "ahead of me, still some way off", LEFT_ROTATE: "to my left, not yet centred",
          RIGHT_ROTATE: "to my right, not yet centred", STOP: "right in front of me, filling the view"}


def _decide_text(action: str, state_line: str, subtask: str, target: str) -> str:
    thought = f"Current subtask: {subtask} The {target} is {_WHERE[action]}."
    return f"<thought> {thought} </thought>\n<action> {action} </action>\n<state> {state_line} </state>"


def oracle_decide_texts(ep: DemoEpisode, labels: list[Segment]) -> dict[str, str]:
    """Raw decision answers for every frame of the longest horizon, acting on the labels at that time.

    States move one change per step toward "subtasks before the current one done, the current one
    doing" (all done from the stop time on), so the log never skips ``doing``.
    """
    spans = subtask_spans(ep)
    sst = first_stop_start(labels)
    n = len(spans)
    states = ["pending"] * n
    out = {}
    for t in longest_horizon(sst):
        now = t.value
        k = next((i for i, (a, b) in enumerate(spans) if a <= now < b), n - 1)
        desired = ["done"] * n if now >= sst else ["done"] * k + ["doing"] + ["pending"] * (n - k - 1)
        line = None
        for j in range(n):
            if states[j] != desired[j]:
                new = "doing" if states[j] == "pending" else "done"
                line = f"Subtask NO.{j + 1} changes from {states[j]} to {new}"
                states[j] = new
                break
        if line is None:
            line = f"Subtask NO.{k + 1} keeps state of {states[k]}"
        st = ep.subtasks[k]
        out[str(t)] = _decide_text(_action_at(labels, now), line, st.subtask, st.target.name)
    return out


def oracle_responses(ep: DemoEpisode, labels: list[Segment]) -> dict:
    """One episode's replay responses: translator, subtask list, and :func:`oracle_decide_texts`."""
    stl = [{"step": i + 1, "subtask": s.subtask, "start_condition": s.start_condition,
            "end_condition": s.end_condition} for i, s in enumerate(ep.subtasks)]
    return {
        "translator": f"<thought> {ep.translator_thought} </thought>\n"
                      f"<after_instruction> {ep.translation} </after_instruction>",
        "stl": f"<thought> The instruction has {len(stl)} steps; only the last one stops. </thought>\n"
               f"<subtask_list>\n{json.dumps(stl, indent=2, ensure_ascii=False)}\n</subtask_list>",
        "decide": oracle_decide_texts(ep, labels),
    }


def demo_replay_responses(root: Path) -> dict[str, dict]:
    """Replay responses (the ``replay`` backend's file format) for the demo episodes found under ``root``."""
    out: dict[str, dict] = {}
    for episode_id in discover_episodes(root):
        ep = _BY_ID.get(episode_id)
        if ep is None:
            continue
        out[episode_id] = oracle_responses(ep, load_episode(root, episode_id, strict=True).labels)
    return out


# --------------------------------------------------------------------------------------------
# The oracle of the A2A-MI copies (MIa / MIn / MIv)
#
# What each stage answers when it reads a mistake-injected instruction: the text-only translator keeps the
# mistake (it cannot see it); the translator that sees frame 0'0, and IMAC's repair call, correct it to the
# clean instruction; the subtask list is then the clean one (as in oracle_responses.json), so every check
# call on a decided frame finds nothing left to correct ("None.") and the list is never rewritten; the
# decisions are the clean oracle's, so SR stays 1 whichever stage repaired the mistake.

NONE = "None."


def _saw(m: DemoMistake) -> str:
    """What frame 0'0 shows against the mistaken words, in one clause."""
    if m.field == "MIv":
        return f"frame 0'0 shows the {m.landmark} on the {m.side}, so the turn is {m.clean}, not {m.wrong}"
    if m.field == "MIa":
        return f"frame 0'0 shows the {m.landmark.split(' ', 1)[1]} in {m.landmark.split(' ', 1)[0]}, not as the {m.wrong}"
    return f"frame 0'0 shows the {m.landmark} and no {m.wrong}"


def oracle_repair_text(ep: DemoEpisode, m: DemoMistake) -> str:
    """IMAC's repair answer on frame 0'0: the mistaken span, the clean instruction, why."""
    return (f"<mistake> {m.span} </mistake>\n<corrected_instruction> {ep.instruction} </corrected_instruction>\n"
            f"<decision_summary> One evident {MISTAKE_CLASSES[m.field]} mistake: {_saw(m)}. Corrected that "
            f"alone; everything else is kept as said. </decision_summary>")


def oracle_check_texts(ep: DemoEpisode, labels: list[Segment]) -> dict[str, str]:
    """A check answer for every frame of the longest horizon: the current subtask (the clean list's) agrees
    with the frame, so no mistake and no rewrite."""
    spans = subtask_spans(ep)
    out = {}
    for t in longest_horizon(first_stop_start(labels)):
        k = next((i for i, (a, b) in enumerate(spans) if a <= t.value < b), len(spans) - 1)
        out[str(t)] = (f"<mistake> {NONE} </mistake>\n<corrected_instruction> {NONE} </corrected_instruction>\n"
                       f"<decision_summary> Subtask NO.{k + 1} agrees with the frame. </decision_summary>")
    return out


def oracle_mi_responses(ep: DemoEpisode, labels: list[Segment], field: str) -> dict:
    """One episode's replay responses for ``--instruction_field field``: every stage, IMAC's included."""
    m = DEMO_MISTAKES[ep.episode_id][field]
    clean = oracle_responses(ep, labels)
    return {
        "translator": f"<thought> {ep.translator_thought} </thought>\n"
                      f"<after_instruction> {m.translation} </after_instruction>",
        "translator_vision": f"<thought> {_saw(m).capitalize()}: corrected. {ep.translator_thought} </thought>\n"
                             f"<after_instruction> {ep.translation} </after_instruction>",
        "repair": oracle_repair_text(ep, m),
        "stl": clean["stl"],
        "check": oracle_check_texts(ep, labels),
        "decide": clean["decide"],
    }


def demo_mi_replay_responses(root: Path, field: str) -> dict[str, dict]:
    """:func:`demo_replay_responses` for the A2A-MI field ``field`` (``MIa``, ``MIn`` or ``MIv``)."""
    if field not in MISTAKE_FIELDS:
        raise ValueError(f"unknown A2A-MI field {field!r}; expected one of {MISTAKE_FIELDS}")
    out: dict[str, dict] = {}
    for episode_id in discover_episodes(root):
        ep = _BY_ID.get(episode_id)
        if ep is None:
            continue
        out[episode_id] = oracle_mi_responses(ep, load_episode(root, episode_id, strict=True).labels, field)
    return out
