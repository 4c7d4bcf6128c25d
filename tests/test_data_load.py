"""Discovery order, usage errors, and what an Episode keeps from the files."""

import json

import pytest

from taravln_local.data.dataset_root import resolve_dataset_root
from taravln_local.data.load import discover_episodes, episode_sort_key, load_episode
from taravln_local.errors import EpisodeAborted, UsageError
from taravln_local.timecode import horizon_tara, to_seconds

LABELS = [
    {"time_range": [0.0, 1.1], "action": "[WAIT]"},
    {"time_range": [1.1, 2.2], "action": "[FORWARD]"},
    {"time_range": [2.2, 3.3], "action": "[LEFT ROTATE]"},
    {"time_range": [3.3, 999], "action": "[STOP]"},
]


def write_episode(root, episode_id, labels=LABELS, info=None, frames=True):
    folder = root / episode_id
    (folder / "frames").mkdir(parents=True)
    info = {"episode_id": episode_id, "instruction": "Walk.", "length": 4.5} if info is None else info
    (folder / "info.json").write_text(json.dumps(info))
    (folder / "label.json").write_text(json.dumps(labels))
    if frames:
        for t in horizon_tara(3.3):
            (folder / "frames" / f"frame_{t}.jpg").write_bytes(b"")
    return folder


def test_discovery_sorts_by_scene_then_numeric_id(tmp_path):
    for eid in ["village_1", "farm_10", "farm_2", "greenhouse_1", "farm_1", "orchard_1", "forest_3"]:
        write_episode(tmp_path, eid)
    (tmp_path / "farm_99").mkdir()  # neither JSON file: not an episode
    (tmp_path / "runs").mkdir()
    (tmp_path / "notes_1.txt").write_text("a file, not a folder")
    (tmp_path / "mountain_x").mkdir()
    assert discover_episodes(tmp_path) == [
        "farm_1", "farm_2", "farm_10", "greenhouse_1", "forest_3", "village_1", "orchard_1",
    ]  # the unknown scene is kept (it will be reported as aborted), after the known ones


def test_a_folder_with_only_label_json_counts(tmp_path):
    folder = write_episode(tmp_path, "garden_4")
    (folder / "info.json").unlink()
    assert discover_episodes(tmp_path) == ["garden_4"]
    with pytest.raises(EpisodeAborted, match=r"^garden_4: info.json: missing file$"):
        load_episode(tmp_path, "garden_4")


def test_usage_errors_are_one_line(tmp_path):
    cases = [tmp_path / "nope", tmp_path / "file.txt", tmp_path / "empty"]
    (tmp_path / "file.txt").write_text("x")
    (tmp_path / "empty").mkdir()
    messages = []
    for root in cases:
        with pytest.raises(UsageError) as exc:
            discover_episodes(root)
        messages.append(str(exc.value))
        with pytest.raises(UsageError):
            resolve_dataset_root(root)
    assert "does not exist" in messages[0] and "is not a directory" in messages[1]
    assert "holds no episode folders" in messages[2]
    assert all("\n" not in m for m in messages)


def test_episode_keeps_raw_values(tmp_path):
    write_episode(tmp_path, "farm_3", info={"episode_id": "farm_3", "instruction": "Walk.", "length": 4.5,
                                            "subtask_count": 2, "MIa": "extra keys survive"})
    ep = load_episode(tmp_path, "farm_3", strict=True)
    assert ep.episode_id == "farm_3" and ep.scene == "farm" and ep.root == tmp_path / "farm_3"
    assert ep.instruction == "Walk." and ep.length == 4.5 and ep.subtask_count == 2
    assert ep.info["MIa"] == "extra keys survive"
    assert [s.action for s in ep.labels] == [e["action"] for e in LABELS]
    assert ep.labels[1].start == 1.1 and ep.labels[-1].end == 999.0
    assert ep.stop_start_time == 3.3 and episode_sort_key(ep.episode_id) == (0, "farm", 3)


def test_time_strings_name_frames(tmp_path):
    write_episode(tmp_path, "farm_1")
    ep = load_episode(tmp_path, "farm_1")
    names = [ep.frame_path(str(t)).name for t in horizon_tara(ep.stop_start_time)]
    assert names[:6] == ["frame_0'0.jpg", "frame_0'2.jpg", "frame_0'4.jpg", "frame_0'6.jpg", "frame_0'8.jpg",
                         "frame_1'0.jpg"]
    assert names[-1] == "frame_3'8.jpg" and len(names) == 20  # 0'0 .. int(3.3)'8
    assert all(ep.frame_path(str(t)).exists() for t in horizon_tara(3.3))
    assert to_seconds("3'8") == 3.8


def test_missing_episode_folder_is_an_abort(tmp_path):
    write_episode(tmp_path, "farm_1")
    with pytest.raises(EpisodeAborted, match=r"^farm_7: episode folder: not found under "):
        load_episode(tmp_path, "farm_7")


def test_frames_are_needed_to_run_but_not_to_score(tmp_path):
    write_episode(tmp_path, "farm_1", frames=False)
    write_episode(tmp_path, "farm_2", labels=LABELS[:-1])  # no STOP
    (tmp_path / "farm_1" / "frames").rmdir()
    with pytest.raises(EpisodeAborted, match=r"^farm_1: frames/: missing folder$"):
        load_episode(tmp_path, "farm_1")
    ep = load_episode(tmp_path, "farm_1", frames=False)
    assert (ep.episode_id, ep.stop_start_time) == ("farm_1", 3.3)
    with pytest.raises(EpisodeAborted, match=r"^farm_2: label.json: no \[STOP\] segment$"):
        load_episode(tmp_path, "farm_2", frames=False)


def test_sort_key_handles_odd_names():
    assert episode_sort_key("farm_2") < episode_sort_key("farm_10") < episode_sort_key("greenhouse_1")
    assert episode_sort_key("village_9") < episode_sort_key("aaa_1")  # unknown scenes last
