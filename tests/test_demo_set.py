"""The synthetic demo set: layout, determinism, caching, pictures that agree with labels, oracle."""

import hashlib
import json
import re
import shutil

import numpy as np
import pytest
from PIL import Image

from taravln_local.data import demo
from taravln_local.data.instructions import DEMO_EPISODES
from taravln_local.data.dataset_root import resolve_dataset_root
from taravln_local.data.load import discover_episodes, load_episode
from taravln_local.data.validate import validate_episode_dir
from taravln_local.timecode import horizon_tara

SPEC = {ep.episode_id: ep for ep in DEMO_EPISODES}


@pytest.fixture(scope="module")
def demo_root(tmp_path_factory):
    return demo.ensure_demo_dataset(tmp_path_factory.mktemp("cache"))


def frame(root, episode_id, seconds):
    return np.asarray(Image.open(root / episode_id / "frames" / f"frame_{round(seconds * 10) // 10}'{round(seconds * 10) % 10}.jpg").convert("RGB"))


def mask(img, colour, tol=50):
    return (np.abs(img.astype(int) - np.array(colour)).max(axis=2) <= tol)


def box(m):
    """(area of the bounding box, centre x) of a mask, or None when nothing is visible."""
    ys, xs = np.nonzero(m)
    if len(xs) < 30:
        return None
    return ((xs.max() - xs.min() + 1) * (ys.max() - ys.min() + 1), (xs.max() + xs.min()) / 2)


# --------------------------------------------------------------------------------------------
# Layout


def test_layout_is_the_authors(demo_root):
    ids = discover_episodes(demo_root)
    scenes = ("farm", "greenhouse", "forest", "mountain", "garden", "village")
    assert ids == [f"{s}_{n}" for s in scenes for n in (1, 2)]
    for eid in ids:
        folder = demo_root / eid
        info = json.loads((folder / "info.json").read_text())
        assert list(info) == ["episode_id", "instruction", "length", "subtask_count", "MIa", "MIn", "MIv"]
        assert info["episode_id"] == eid
        labels = json.loads((folder / "label.json").read_text())
        assert labels[0]["action"] == "[WAIT]" and labels[0]["time_range"][0] == 0.0
        assert labels[-1] == {"time_range": [labels[-1]["time_range"][0], 999], "action": "[STOP]"}
        assert validate_episode_dir(folder, strict=True).problems == []  # not even a warning
        ep = load_episode(demo_root, eid, strict=True)
        sst = ep.stop_start_time
        assert 6 <= sst <= 14 and round(sst * 10) % 2 == 0  # short, and on the 0.2 s grid
        names = sorted(p.name for p in (folder / "frames").iterdir())
        expected = [f"frame_{t}.jpg" for t in demo.longest_horizon(sst)]  # every variant's horizon
        assert set(map(str, horizon_tara(sst))) <= {n[6:-4] for n in expected}
        last = demo.longest_horizon(sst)[-1]
        expected += [f"frame_{last.next()}.jpg", f"frame_{last.next().next()}.jpg"]
        assert names == sorted(expected)
    with Image.open(demo_root / "farm_1" / "frames" / "frame_0'0.jpg") as im:
        assert im.size == (640, 360) and im.format == "JPEG"
    size = sum(p.stat().st_size for p in demo_root.rglob("*") if p.is_file())
    assert size < 6_000_000  # 4.2 MB before A2A-MI's three oracle files


def test_complexity_lengths_and_principles(demo_root):
    by_scene = {}
    for eid in discover_episodes(demo_root):
        ep = load_episode(demo_root, eid)
        by_scene.setdefault(ep.scene, []).append(ep.subtask_count)
    assert all(sorted(c)[0] == 2 and sorted(c)[1] >= 3 for c in by_scene.values()), by_scene
    lengths = [ep.length for ep in DEMO_EPISODES]
    assert -1.0 in lengths and any(x > 0 for x in lengths)
    assert {p for ep in DEMO_EPISODES for p in ep.principles} == {"IR", "ER", "HL", "RR", "RM"}
    text = " ".join(ep.instruction.lower() for ep in DEMO_EPISODES)
    for phrase in ("uh", "good morning", "left rotate... no, sorry, right rotate", "so that", "to face the",
                   "stop when you reach it"):
        assert phrase in text


def test_self_corrections_agree_with_labels(demo_root):
    labels = {eid: [e["action"] for e in json.loads((demo_root / eid / "label.json").read_text())]
              for eid in ("farm_2", "greenhouse_1", "mountain_2")}
    assert "[RIGHT ROTATE]" in labels["farm_2"] and "[LEFT ROTATE]" not in labels["farm_2"]  # "left... no, right"
    assert "[LEFT ROTATE]" in labels["greenhouse_1"] and "[RIGHT ROTATE]" not in labels["greenhouse_1"]
    assert "[RIGHT ROTATE]" in labels["mountain_2"] and "[LEFT ROTATE]" not in labels["mountain_2"]


# --------------------------------------------------------------------------------------------
# Determinism and caching


def _digest(root):
    out = {}
    for p in sorted(root.rglob("*")):
        if p.is_file() and p.name != demo.MARKER:
            out[str(p.relative_to(root))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def test_two_builds_are_identical(demo_root, tmp_path):
    other = demo.ensure_demo_dataset(tmp_path)
    assert other != demo_root
    a, b = _digest(demo_root), _digest(other)
    assert sorted(a) == sorted(b)  # same frame file lists
    json_files = [k for k in a if k.endswith(".json")]
    assert len(json_files) == 28 and all(a[k] == b[k] for k in json_files)  # info, label, 4 oracle files
    assert a == b  # and the same pixels (same Pillow build)


def test_cache_is_reused_and_rebuilt_only_when_stale(demo_root, tmp_path, monkeypatch):
    # a complete cache, as a build leaves it: a copy of the module's build (building again costs seconds)
    shutil.copytree(demo_root, tmp_path / demo_root.name)
    root = tmp_path / demo_root.name
    assert root == tmp_path / f"demo-v{demo.DEMO_VERSION}"
    marker = root / demo.MARKER
    before = marker.stat().st_mtime_ns

    def no_rebuild(dest):
        raise AssertionError("rebuilt a complete cache")

    monkeypatch.setattr(demo, "build_demo_dataset", no_rebuild)
    assert demo.ensure_demo_dataset(tmp_path) == root
    assert marker.stat().st_mtime_ns == before
    assert [p.name for p in tmp_path.iterdir()] == [root.name]  # no temporary folders left

    calls = []
    monkeypatch.setattr(demo, "build_demo_dataset", lambda dest: calls.append(dest) or (dest / "farm_1").mkdir())
    marker.write_text(json.dumps({"version": demo.DEMO_VERSION, "fingerprint": "old"}))
    assert demo.ensure_demo_dataset(tmp_path) == root
    assert len(calls) == 1 and sorted(p.name for p in root.iterdir()) == [demo.MARKER, "farm_1"]
    assert [p.name for p in tmp_path.iterdir()] == [root.name]


def test_failed_build_leaves_nothing(tmp_path, monkeypatch):
    def broken(dest):
        (dest / "farm_1").mkdir()
        raise RuntimeError("disk full")

    monkeypatch.setattr(demo, "build_demo_dataset", broken)
    with pytest.raises(RuntimeError):
        demo.ensure_demo_dataset(tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_dataset_argument_demo(demo_root):
    assert resolve_dataset_root("demo", demo_root.parent) == demo_root.resolve()
    assert resolve_dataset_root(demo_root) == demo_root.resolve()


def test_cache_location(monkeypatch, tmp_path):
    monkeypatch.setenv("TARAVLN_CACHE", str(tmp_path / "elsewhere"))
    assert demo.default_cache_root() == tmp_path / "elsewhere"
    monkeypatch.delenv("TARAVLN_CACHE")
    assert demo.default_cache_root().parts[-2:] == (".cache", "taravln_local")


# --------------------------------------------------------------------------------------------
# Pictures agree with labels


def test_landmark_grows_turns_and_fills_the_view(demo_root):
    red = SPEC["farm_1"].subtasks[0].target.colour  # farm_1: WAIT 0-0.8, RIGHT 0.8-2.4, FORWARD 2.4-7.6, STOP
    seen = [box(mask(frame(demo_root, "farm_1", t), red)) for t in (0.8, 1.6, 2.4, 4.0, 6.0)]
    assert seen[0][1] > seen[1][1] > seen[2][1]  # right rotate: the barrel slides left towards the centre
    assert abs(seen[2][1] - 320) < 15  # centred when the rotation ends
    assert seen[2][0] < seen[3][0] < seen[4][0]  # forward: it grows
    assert mask(frame(demo_root, "farm_1", 7.6), red).mean() > 0.9  # at STOP it fills the view


def test_every_segment_moves_its_target_the_right_way(demo_root):
    checked = 0
    for ep in DEMO_EPISODES:
        t = 0.0
        for st in ep.subtasks:
            for action, seconds in st.script:
                if seconds is None:
                    assert mask(frame(demo_root, ep.episode_id, t), st.target.colour).mean() > 0.6, ep.episode_id
                    continue
                end = round(t + seconds, 1)
                first, last = -(-round(t * 10) // 2) * 2 / 10, round(end * 10) // 2 * 2 / 10  # grid frames inside
                a = box(mask(frame(demo_root, ep.episode_id, first), st.target.colour))
                b = box(mask(frame(demo_root, ep.episode_id, last), st.target.colour))
                if action == "[FORWARD]":
                    assert a and b and b[0] > 1.5 * a[0], (ep.episode_id, t)
                elif action in ("[LEFT ROTATE]", "[RIGHT ROTATE]"):
                    assert a and b, (ep.episode_id, t)  # the target is in view when the turn starts
                    moved = b[1] - a[1]
                    assert (moved > 20) if action == "[LEFT ROTATE]" else (moved < -20), (ep.episode_id, t, moved)
                checked += 1
                t = end
    assert checked >= 40


# --------------------------------------------------------------------------------------------
# Oracle replay responses


def _judge(labels, t, action):
    """protocol §4.1, enough to check the oracle."""
    for i, seg in enumerate(labels):
        if seg.start <= t < seg.end:
            if seg.action == "[WAIT]":
                near = [labels[j].action for j in (i - 1, i + 1) if 0 <= j < len(labels)]
                return action in near
            return action == seg.action
    return False


def test_oracle_responses_parse_and_solve_every_episode(demo_root):
    responses = demo.demo_replay_responses(demo_root)
    assert responses == json.loads((demo_root / demo.RESPONSES_FILE).read_text())
    assert sorted(responses) == sorted(SPEC)
    for eid, r in responses.items():
        ep = load_episode(demo_root, eid)
        after = re.search(r"<after_instruction>(.*?)</after_instruction>", r["translator"], re.DOTALL | re.I)
        assert after and after.group(1).strip() == SPEC[eid].translation
        stl = json.loads(re.search(r"<subtask_list>\s*(\[.*?\])\s*</subtask_list>", r["stl"], re.DOTALL).group(1))
        assert [s["step"] for s in stl] == list(range(1, ep.subtask_count + 1))
        assert stl[0]["start_condition"] == "always"
        horizon = [str(t) for t in demo.longest_horizon(ep.stop_start_time)]
        assert list(r["decide"]) == horizon
        states = {s["step"]: "pending" for s in stl}
        first_stop = None
        for time_str, text in r["decide"].items():
            action = re.search(r"<action>\s*(.*?)\s*</action>", text, re.DOTALL).group(1).strip()
            state = re.search(r"<state>\s*(.*?)\s*</state>", text, re.DOTALL).group(1).strip()
            seconds = int(time_str.split("'")[0]) + int(time_str.split("'")[1]) / 10
            assert _judge(ep.labels, seconds, action), (eid, time_str, action)
            if action == "[STOP]" and first_stop is None and seconds >= 4.0:
                first_stop = seconds
            change = re.search(r"NO\.(\d+)\s+changes from (\w+)\s+to (\w+)", state)
            if change:
                n, old, new = int(change.group(1)), change.group(2), change.group(3)
                assert states[n] == old and (old, new) in {("pending", "doing"), ("doing", "done")}
                states[n] = new
            else:
                assert "keeps state of" in state
        assert first_stop == ep.stop_start_time  # valid stop at the labelled time: NE 0, SR 1
        assert set(states.values()) == {"done"}
