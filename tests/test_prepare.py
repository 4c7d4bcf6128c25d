"""``prepare``: generated videos (constant 25/30/60 fps, variable frame rate, 4:3, a phone clip) become
validated A2A episodes whose frames are the pictures on screen every 0.2 s; ``run --model replay`` scores
them exactly; corrupt inputs give one line each and the rest are prepared; a second run skips what is
unchanged; ``--check`` validates a dataset without writing. (Without PyAV: tests/test_import_graph.py.)

Each frame of a test video carries its own index as a 16-block black/white code, so a prepared
``frame_S'T.jpg`` says which source frame it is.
"""

from __future__ import annotations

import json
import os
from fractions import Fraction
from pathlib import Path

import pytest
from a2a_builders import write_episode
from helpers import read_samples, samples_by_id
from PIL import Image

from taravln_local.config.run_config import RunConfig
from taravln_local.data.safe_files import Confinement
from taravln_local.eval.cli import main
from taravln_local.commands.run_command import run_evaluation
from taravln_local.recordings.checks import episode_problems
from taravln_local.recordings.example import write_example, write_video
from taravln_local.recordings.frames import grid_time
from taravln_local.recordings.labels import read_labels
from taravln_local.recordings.staging import Staging

pytest.importorskip("av")  # the video extra: in CI through .[all]

FWD_STOP = [{"time_range": [0.0, 2.0], "action": "[FORWARD]"}, {"time_range": [2.0, 999], "action": "[STOP]"}]
GRAY, RED = (128, 128, 128), (220, 30, 30)


# ------------------------------------------------------------------------------------------- helpers
def code_image(i: int, size=(64, 36)) -> Image.Image:
    """Frame ``i`` as 16 blocks (2 rows of 8), white for a 1 bit: readable after H.264, JPEG and resizing."""
    w, h = size
    im = Image.new("RGB", size, (0, 0, 0))
    for bit in range(16):
        if i >> bit & 1:
            col, row = bit % 8, bit // 8
            im.paste((255, 255, 255), (col * w // 8, row * h // 2, (col + 1) * w // 8, (row + 1) * h // 2))
    return im


def read_code(path: Path) -> int:
    im = Image.open(path).convert("L")
    w, h = im.size
    return sum(1 << bit for bit in range(16)
               if im.getpixel(((bit % 8) * w // 8 + w // 16, (bit // 8) * h // 2 + h // 4)) > 128)


def coded_video(path: Path, times, **kw) -> Path:
    return write_video(path, times, lambda i, t: code_image(i), **kw)


def constant(fps: int, n: int) -> list[Fraction]:
    return [Fraction(i, fps) for i in range(n)]


def entry(eid: str, video: str, label=FWD_STOP, length=-1.0, **extra) -> dict:
    out = {"episode_id": eid, "video": video, "instruction": "Walk to the barrel and stop.", "length": length,
           "label": label}
    out.update(extra)
    return out


def write_labels(path: Path, entries: list) -> Path:
    path.write_text("".join((e if isinstance(e, str) else json.dumps(e)) + "\n" for e in entries))
    return path


def prepare(videos: Path, labels: Path, out: Path, *more: str) -> int:
    return main(["prepare", "--videos", str(videos), "--labels", str(labels), "--output_path", str(out), *more])


def frame_names(episode: Path) -> list[str]:
    return sorted((p.name for p in (episode / "frames").iterdir()), key=lambda n: (len(n), n))


def grid_names(n: int) -> list[str]:
    return sorted((f"frame_{grid_time(k)}.jpg" for k in range(n)), key=lambda n: (len(n), n))


def problem_lines(err: str) -> list[str]:
    return [line for line in err.replace("\r\x1b[K", "\n").splitlines() if line.startswith("[taravln] problem:")]


# VFR: irregular gaps, a long hold (0.21 -> 0.5 covers grid 0.4), frames exactly on grid points (0.2, 0.6,
# 1.4), frames just before and after them; the last gap is short so that the last frame's duration
# (1/25 s from the stream's rate) cannot reach the 3.0 s grid point: ends at 2.85 s -> 15 frames
VFR_MS = [0, 33, 100, 190, 200, 210, 500, 600, 650, 790, 800, 950, 1200, 1250, 1400, 1410, 1700, 2000, 2300,
          2390, 2610, 2750, 2810]
CASES = {  # episode -> (file name, presentation times, writer options, expected frames = ceil(end / 0.2))
    "farm_1": ("c25.mp4", constant(25, 78), {"rate": 25}, 16),  # ends 3.12 s: 3'0 is on screen
    "farm_2": ("c30.mp4", constant(30, 90), {"rate": 30}, 15),  # ends 3.0 s exactly: 3'0 is not
    "farm_3": ("c60.mkv", constant(60, 183), {"rate": 60}, 16),  # ends 3.05 s
    "farm_4": ("vfr.mp4", [Fraction(ms, 1000) for ms in VFR_MS],
               {"rate": 25, "codec": "mpeg4", "time_base": Fraction(1, 1000), "options": {"qscale": "2"}}, 15),
    # the first picture 0.5 s into the file: time 0 is the first picture, so the grid is farm_1's
    "farm_5": ("offset.mp4", [Fraction(1, 2) + Fraction(i, 25) for i in range(75)],
               {"rate": 25, "time_base": Fraction(1, 50)}, 15),
}


@pytest.fixture(scope="module")
def grid_dataset(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("grid")
    videos = tmp / "videos"
    videos.mkdir()
    for name, times, kw, _ in CASES.values():
        coded_video(videos / name, times, **kw)
    labels = write_labels(tmp / "labels.jsonl", [entry(eid, case[0]) for eid, case in CASES.items()])
    assert prepare(videos, labels, tmp / "ds", "--progress", "off") == 0
    return tmp / "ds"


# ------------------------------------------------------------------------------------------ the grid
@pytest.mark.parametrize("eid", list(CASES))
def test_frames_are_the_pictures_on_screen_every_0_2_s_by_presentation_time(grid_dataset, eid):
    _, times, _, expected = CASES[eid]
    episode = grid_dataset / eid
    names = frame_names(episode)
    assert names == grid_names(expected)
    for k in range(expected):
        t = Fraction(k, 5)
        shown = max(i for i, ti in enumerate(times) if ti - times[0] <= t)  # the last frame with pts <= t
        path = episode / "frames" / f"frame_{grid_time(k)}.jpg"
        with Image.open(path) as im:
            assert im.size == (640, 360) and im.format == "JPEG"
        assert read_code(path) == shown, (eid, str(grid_time(k)))
    side = json.loads((episode / ".prepared.json").read_text())
    assert side["decoded"]["grid_frames"] == expected and side["decoded"]["fit"] == "letterbox"
    assert json.loads((episode / "info.json").read_text()) == {
        "episode_id": eid, "instruction": "Walk to the barrel and stop.", "length": -1.0}
    assert json.loads((episode / "label.json").read_text()) == FWD_STOP


def test_25_30_and_60_fps_give_the_same_grid(grid_dataset):
    """The same 3 s walk at three frame rates: the frame on screen at every grid time is the same moment."""
    for eid in ("farm_1", "farm_2", "farm_3"):
        times = CASES[eid][1]
        fps = 1 / times[1]
        codes = [read_code(grid_dataset / eid / "frames" / f"frame_{grid_time(k)}.jpg") for k in range(15)]
        assert [Fraction(c) / fps for c in codes] == [Fraction(k, 5) for k in range(15)], eid


# ------------------------------------------------------------------------------------ other shapes
def band_image(size, band_rows):
    """Gray picture with a red band over its top ``band_rows`` rows."""
    im = Image.new("RGB", size, GRAY)
    im.paste(RED, (0, 0, size[0], band_rows))
    return im


def near(pixel, colour, tol=40):
    return all(abs(a - b) <= tol for a, b in zip(pixel, colour))


def test_a_4_3_video_is_letterboxed_or_cropped_by_the_flag_and_recorded(tmp_path):
    videos = tmp_path / "v"
    videos.mkdir()
    # 48x36 (4:3), red over the top quarter (9 of 36 rows)
    write_video(videos / "four3.mp4", constant(25, 75), lambda i, t: band_image((48, 36), 9), size=(48, 36), rate=25)
    labels = write_labels(tmp_path / "l.jsonl", [entry("garden_1", "four3.mp4")])
    for fit in ("letterbox", "crop"):
        assert prepare(videos, labels, tmp_path / fit, "--fit", fit) == 0
    box = Image.open(tmp_path / "letterbox" / "garden_1" / "frames" / "frame_1'0.jpg").convert("RGB")
    crop = Image.open(tmp_path / "crop" / "garden_1" / "frames" / "frame_1'0.jpg").convert("RGB")
    assert box.size == crop.size == (640, 360)
    # letterbox: the whole 4:3 picture at 480x360 in the middle, black bars of 80 px left and right
    assert near(box.getpixel((40, 180)), (0, 0, 0)) and near(box.getpixel((600, 180)), (0, 0, 0))
    assert near(box.getpixel((100, 180)), GRAY) and near(box.getpixel((320, 60)), RED)
    assert near(box.getpixel((320, 120)), GRAY)  # the band ends at 90 px of 360
    # crop: scaled to 640x480 and 60 px cut at top and bottom -- the band keeps 120 - 60 = 60 px
    assert near(crop.getpixel((10, 180)), GRAY) and near(crop.getpixel((630, 200)), GRAY)  # no bars
    assert near(crop.getpixel((320, 30)), RED) and near(crop.getpixel((320, 80)), GRAY)  # not stretched (90 px)
    for fit in ("letterbox", "crop"):
        side = json.loads((tmp_path / fit / "garden_1" / ".prepared.json").read_text())
        assert side["decoded"]["fit"] == fit == side["fingerprint"]["settings"]["fit"]
        assert (side["decoded"]["width"], side["decoded"]["height"]) == (48, 36)


def test_a_phone_clip_with_a_display_rotation_is_turned_upright(tmp_path):
    videos = tmp_path / "v"
    videos.mkdir()

    def draw(i, t):  # stored landscape 64x36, white strip down the left edge
        im = Image.new("RGB", (64, 36), GRAY)
        im.paste((255, 255, 255), (0, 0, 8, 36))
        return im

    # the display matrix says: turn 90 degrees counter-clockwise -> a 36x64 portrait, the strip at the bottom
    write_video(videos / "phone.mp4", constant(30, 90), draw, rotation=90)
    labels = write_labels(tmp_path / "l.jsonl", [entry("village_1", "phone.mp4")])
    assert prepare(videos, labels, tmp_path / "ds") == 0
    im = Image.open(tmp_path / "ds" / "village_1" / "frames" / "frame_0'4.jpg").convert("RGB")
    assert im.size == (640, 360)
    assert near(im.getpixel((320, 350)), (255, 255, 255)) and near(im.getpixel((320, 20)), GRAY)
    assert near(im.getpixel((100, 180)), (0, 0, 0)) and near(im.getpixel((540, 180)), (0, 0, 0))  # portrait: bars
    side = json.loads((tmp_path / "ds" / "village_1" / ".prepared.json").read_text())
    assert (side["decoded"]["width"], side["decoded"]["height"], side["decoded"]["rotation"]) == (36, 64, 90)


# ------------------------------------------------------------------------------------ run on the result
def test_run_replay_on_prepared_recordings_scores_exactly(tmp_path):
    videos = tmp_path / "v"
    videos.mkdir()
    coded_video(videos / "a.mp4", constant(25, 130), rate=25)  # 5.2 s: frames 0'0 .. 5'0
    coded_video(videos / "b.mp4", constant(30, 150), rate=30)  # 5.0 s: frames 0'0 .. 4'8
    label = [{"time_range": [0.0, 0.4], "action": "[WAIT]"}, {"time_range": [0.4, 4.6], "action": "[FORWARD]"},
             {"time_range": [4.6, 999], "action": "[STOP]"}]
    labels = write_labels(tmp_path / "l.jsonl", [entry("farm_901", "a.mp4", label, length=5.2),
                                                 entry("forest_902", "b.mp4", label, length=-1.0)])
    assert prepare(videos, labels, tmp_path / "ds") == 0
    assert frame_names(tmp_path / "ds" / "farm_901") == grid_names(26)
    assert frame_names(tmp_path / "ds" / "forest_902") == grid_names(25)

    def answer(action):
        return f"<thought>t</thought><action> {action} </action><state> Subtask NO.1 keeps state of doing </state>"

    horizon = [grid_time(k) for k in range(25)]  # 0'0 .. 4'8
    stl = ('<subtask_list>[{"step": 1, "subtask": "walk to the barrel", "start_condition": "always", '
           '"end_condition": "at the barrel"}]</subtask_list>')
    # farm_901 walks and stops at 4.2 s, 0.4 s of FORWARD short; forest_902 turns away from 1.0 s on
    responses = {
        "farm_901": {"translator": "<after_instruction>Walk to the barrel.</after_instruction>", "stl": stl,
                     "decide": {str(t): answer("[STOP]" if t.value >= 4.2 else "[FORWARD]") for t in horizon}},
        "forest_902": {"translator": "<after_instruction>Walk to the barrel.</after_instruction>", "stl": stl,
                       "decide": {str(t): answer("[FORWARD]" if t.value < 1.0 else "[RIGHT ROTATE]") for t in horizon}},
    }
    path = tmp_path / "responses.json"
    path.write_text(json.dumps(responses))
    cfg = RunConfig(dataset=str(tmp_path / "ds"), output_path=str(tmp_path / "out"), model="replay",
                    model_args=f"responses={path}", bertscore="off")
    run_evaluation(cfg)
    recs = samples_by_id(tmp_path / "out")
    farm, forest = recs["farm_901"], recs["forest_902"]
    assert farm["status"] == forest["status"] == "ok"
    # valid stop at 4.2: 0.4 s of FORWARD left of 4.2 s; with a length: 0.4 / 4.2 * 5.2 m
    assert (farm["type"], farm["stop_t"], farm["SR"], farm["NE"]) == ("valid_stop", 4.2, 1, 0.495)
    # 5 right answers in the first 4 s window: deviation at 4.0, stop_t 2.0; 2.6 s of FORWARD x 1.3 m/s
    assert (forest["type"], forest["stop_t"], forest["SR"], forest["NE"]) == ("deviation", 2.0, 0, 3.38)


def test_the_documented_example_runs_from_video_to_a_perfect_replay(tmp_path, capsys):
    paths = write_example(tmp_path, fps=10, size=(320, 180))
    assert prepare(tmp_path, paths["labels"], tmp_path / "dataset") == 0
    assert "prepare: 1 episode: 1 prepared" in capsys.readouterr().out
    assert main(["run", "--dataset", str(tmp_path / "dataset"), "--output_path", str(tmp_path / "out"),
                 "--model", "replay", "--model_args", f"responses={paths['responses']}", "--bertscore", "off"]) == 0
    [rec] = read_samples(tmp_path / "out")
    assert (rec["episode_id"], rec["status"], rec["type"], rec["SR"], rec["NE"]) == \
           ("greenhouse_1", "ok", "valid_stop", 1, 0.0)


# ------------------------------------------------------------------------------------- corrupt inputs
def test_each_corrupt_input_gives_one_line_and_the_rest_are_prepared(tmp_path, capsys):
    videos = tmp_path / "v"
    videos.mkdir()
    coded_video(videos / "good.mp4", constant(25, 75), rate=25)  # 3.0 s
    (videos / "broken.mp4").write_bytes(b"this is not a video\n" * 100)
    whole = (videos / "good.mp4").read_bytes()  # an MP4 written in one go keeps its index at the end: cut, none
    (videos / "cut.mp4").write_bytes(whole[: len(whole) // 2])
    overlap = [{"time_range": [0.0, 2.0], "action": "[FORWARD]"}, {"time_range": [1.5, 999], "action": "[STOP]"}]
    unknown = [{"time_range": [0.0, 1.0], "action": "[FORWARD]"}, {"time_range": [1.0, 2.0], "action": "[BACKWARD]"},
               {"time_range": [2.0, 999], "action": "[STOP]"}]
    past = [{"time_range": [0.0, 3.6], "action": "[FORWARD]"}, {"time_range": [3.6, 999], "action": "[STOP]"}]
    no_instruction = entry("farm_906", "good.mp4")
    del no_instruction["instruction"]
    labels = write_labels(tmp_path / "l.jsonl", [
        entry("farm_901", "good.mp4"),
        entry("farm_902", "broken.mp4"),
        entry("farm_903", "good.mp4", past),
        entry("farm_904", "good.mp4", overlap),
        entry("farm_905", "good.mp4", unknown),
        no_instruction,
        entry("farm_907", "good.mp4"),
        entry("farm_908", "cut.mp4"),
    ])
    assert prepare(videos, labels, tmp_path / "ds", "--progress", "on") == 1
    captured = capsys.readouterr()
    lines = problem_lines(captured.err)
    assert len(lines) == 6, lines
    by_id = {eid: [l for l in lines if f": {eid}: " in l] for eid in ("farm_902", "farm_903", "farm_904",
                                                                      "farm_905", "farm_906", "farm_908")}
    assert all(len(v) == 1 for v in by_id.values()), by_id
    assert by_id["farm_902"][0].endswith(
        "l.jsonl:2: farm_902: video broken.mp4: unreadable video (Invalid data found when processing input)")
    assert by_id["farm_908"][0].endswith(
        "l.jsonl:8: farm_908: video cut.mp4: unreadable video (Invalid data found when processing input)")
    assert "l.jsonl:3: farm_903: label.json: entry 0 ends at 3.6 s, past the end of the video (3.00 s)" \
        in by_id["farm_903"][0]
    assert by_id["farm_904"][0].endswith("farm_904: label.json: entry 0 ends at 2.0 but entry 1 starts at 1.5 (overlap)")
    assert by_id["farm_905"][0].endswith("farm_905: label.json: entry 1: unknown action '[BACKWARD]'")
    assert "l.jsonl:6: farm_906: missing key 'instruction'" in by_id["farm_906"][0]
    assert sorted(p.name for p in (tmp_path / "ds").iterdir() if not p.name.startswith(".")) == ["farm_901", "farm_907"]
    assert not (tmp_path / "ds" / ".prepare-staging").exists()
    assert frame_names(tmp_path / "ds" / "farm_901") == grid_names(15)
    assert "prepare: 8 episodes: 2 prepared, 0 unchanged (skipped), 6 with problems; 30 frames, 6.0 s of video; " \
           "6 problems" in captured.out
    assert "\r" in captured.err and "] 8/8" in captured.err  # the bar was drawn


def test_a_video_too_short_for_the_decision_loop_is_one_line(tmp_path, capsys):
    videos = tmp_path / "v"
    videos.mkdir()
    coded_video(videos / "short.mp4", constant(25, 60), rate=25)  # 2.4 s: frames up to 2'2
    labels = write_labels(tmp_path / "l.jsonl", [entry("farm_1", "short.mp4")])  # STOP at 2.0: reads to 2'8
    assert prepare(videos, labels, tmp_path / "ds") == 1
    lines = problem_lines(capsys.readouterr().err)
    assert lines == [("[taravln] problem: l.jsonl:1: farm_1: frames/frame_2'4.jpg: the video ends at 2.40 s, but "
                      "the decision loop reads frames up to 2'8 (int(STOP start) + 0.8 s, or + 1.8 s when the STOP "
                      "starts past x.6 s: the longest horizon, --protocol_variant agrivln's); record at least 1.2 s "
                      "past the STOP start")]
    assert not (tmp_path / "ds" / "farm_1").exists()


def test_a_video_too_short_for_the_agrivln_horizon_is_refused(tmp_path, capsys):
    """STOP at 6.8 s: T-araVLN reads up to 6'8, AgriVLN HEAD up to 7'8; a 7.0 s clip has no 7'0 .. 7'8."""
    videos = tmp_path / "v"
    videos.mkdir()
    coded_video(videos / "seven.mp4", constant(25, 175), rate=25)  # 7.0 s: frames up to 6'8
    late = [{"time_range": [0.0, 6.8], "action": "[FORWARD]"}, {"time_range": [6.8, 999], "action": "[STOP]"}]
    labels = write_labels(tmp_path / "l.jsonl", [entry("farm_1", "seven.mp4", late)])
    assert prepare(videos, labels, tmp_path / "ds") == 1
    lines = problem_lines(capsys.readouterr().err)
    assert lines == [("[taravln] problem: l.jsonl:1: farm_1: frames/frame_7'0.jpg: the video ends at 7.00 s, but "
                      "the decision loop reads frames up to 7'8 (int(STOP start) + 0.8 s, or + 1.8 s when the STOP "
                      "starts past x.6 s: the longest horizon, --protocol_variant agrivln's); record at least 1.2 s "
                      "past the STOP start")]
    assert not (tmp_path / "ds" / "farm_1").exists()


def test_labels_file_problems_are_one_line_each(tmp_path, capsys):
    videos = tmp_path / "v"
    videos.mkdir()
    coded_video(videos / "good.mp4", constant(25, 75), rate=25)
    labels = write_labels(tmp_path / "l.jsonl", [
        entry("farm_1", "good.mp4"),
        "{not json",
        entry("farm_2", "good.mp4", instrucion="typo"),
        entry("farm_3", "good.mp4", length=None),
        entry("../escape_1", "good.mp4"),
        entry("lab_3", "good.mp4"),
        entry("farm_4", "missing.mp4"),
        entry("farm_1", "good.mp4"),
    ])
    assert prepare(videos, labels, tmp_path / "ds") == 1
    lines = [l.removeprefix("[taravln] problem: ") for l in problem_lines(capsys.readouterr().err)]
    assert len(lines) == 7, lines
    assert lines[0].startswith("l.jsonl:2: not JSON")
    assert lines[1].startswith("l.jsonl:3: farm_2: unknown key 'instrucion'")
    assert lines[2] == "l.jsonl:4: farm_3: length must be a number of metres (-1.0 when unknown); got null"
    assert lines[3].startswith('l.jsonl:5: ../escape_1: episode_id must look like {place}_{number}')
    assert lines[4] == "l.jsonl:8: farm_1: episode_id already used at l.jsonl:1; neither is prepared"
    assert lines[5].startswith("l.jsonl:6: lab_3: folder name: unknown scene 'lab'")
    assert lines[6].startswith("l.jsonl:7: farm_4: video 'missing.mp4': not found in --videos")
    assert not any(p.name in ("farm_1", "lab_3") for p in (tmp_path / "ds").iterdir())
    assert not (tmp_path / "escape_1").exists()


def test_the_csv_form_gives_the_same_episode(tmp_path):
    videos = tmp_path / "v"
    videos.mkdir()
    coded_video(videos / "good.mp4", constant(25, 75), rate=25)
    label = [{"time_range": [0.0, 0.4], "action": "[WAIT]"}, {"time_range": [0.4, 2.0], "action": "[FORWARD]"},
             {"time_range": [2.0, 999], "action": "[STOP]"}]
    write_labels(tmp_path / "l.jsonl", [entry("farm_1", "good.mp4", label, length=5.2)])
    (tmp_path / "l.csv").write_text(
        "episode_id,video,instruction,length,start,end,action\n"
        'farm_1,good.mp4,"Walk to the barrel and stop.",5.2,0.0,0.4,[WAIT]\n'
        "farm_1,,,,0.4,2.0,[FORWARD]\n"
        "farm_1,,,,2.0,999,[STOP]\n")
    assert prepare(videos, tmp_path / "l.jsonl", tmp_path / "a") == 0
    assert prepare(videos, tmp_path / "l.csv", tmp_path / "b") == 0
    for name in ("info.json", "label.json"):
        assert (tmp_path / "a" / "farm_1" / name).read_text() == (tmp_path / "b" / "farm_1" / name).read_text()
    assert frame_names(tmp_path / "a" / "farm_1") == frame_names(tmp_path / "b" / "farm_1") == grid_names(15)


def test_the_labels_templates_are_valid_and_say_the_same(tmp_path):
    docs = Path(__file__).resolve().parent.parent / "docs"
    jsonl, problems = read_labels(docs / "labels_template.jsonl")
    as_csv, csv_problems = read_labels(docs / "labels_template.csv")
    assert problems == csv_problems == [] and len(jsonl) == 2
    assert [e.data for e in jsonl] == [e.data for e in as_csv]
    with Staging(tmp_path) as staging:
        for e in jsonl:
            staged = staging.episode(e.episode_id)
            staged.write_json(e.info(), e.data["label"])
            assert episode_problems(staged.dir, Confinement.of(tmp_path), frames=False) == ([], [])


# --------------------------------------------------------------------------------------- idempotence
def test_a_second_prepare_skips_and_a_changed_label_redoes_only_that_episode(tmp_path, capsys):
    videos = tmp_path / "v"
    videos.mkdir()
    coded_video(videos / "good.mp4", constant(25, 75), rate=25)
    entries = [entry("farm_1", "good.mp4"), entry("farm_2", "good.mp4")]
    labels = write_labels(tmp_path / "l.jsonl", entries)
    ds = tmp_path / "ds"
    assert prepare(videos, labels, ds) == 0
    capsys.readouterr()

    def frame(eid):
        return ds / eid / "frames" / "frame_0'0.jpg"

    before = {eid: (os.stat(ds / eid).st_ino, os.stat(frame(eid)).st_mtime_ns) for eid in ("farm_1", "farm_2")}

    assert prepare(videos, labels, ds) == 0
    assert "prepare: 2 episodes: 0 prepared, 2 unchanged (skipped), 0 with problems; 30 frames, 6.0 s" \
        in capsys.readouterr().out
    assert {eid: (os.stat(ds / eid).st_ino, os.stat(frame(eid)).st_mtime_ns) for eid in before} == before

    entries[1]["label"] = [{"time_range": [0.0, 2.2], "action": "[FORWARD]"},
                           {"time_range": [2.2, 999], "action": "[STOP]"}]
    write_labels(labels, entries)
    assert prepare(videos, labels, ds) == 0
    assert "1 prepared, 1 unchanged (skipped)" in capsys.readouterr().out
    assert (os.stat(ds / "farm_1").st_ino, os.stat(frame("farm_1")).st_mtime_ns) == before["farm_1"]
    assert json.loads((ds / "farm_2" / "label.json").read_text()) == entries[1]["label"]

    # a frame lost from a prepared episode, or a new --fit: redone, not skipped
    frame("farm_1").unlink()
    assert prepare(videos, labels, ds) == 0
    assert "1 prepared, 1 unchanged (skipped)" in capsys.readouterr().out and frame("farm_1").exists()
    assert prepare(videos, labels, ds, "--fit", "crop") == 0
    assert "2 prepared, 0 unchanged" in capsys.readouterr().out
    # the video touched (a new take under the same name): redone
    os.utime(videos / "good.mp4", ns=(1, 1))
    assert prepare(videos, labels, ds, "--fit", "crop") == 0
    assert "2 prepared, 0 unchanged" in capsys.readouterr().out


def test_a_folder_not_made_by_prepare_is_never_overwritten(tmp_path, capsys):
    videos = tmp_path / "v"
    videos.mkdir()
    coded_video(videos / "good.mp4", constant(25, 75), rate=25)
    ds = tmp_path / "ds"
    write_episode(ds, "farm_1", [(0, 2.0, "[FORWARD]"), (2.0, 999, "[STOP]")])  # the authors' layout, by hand
    before = (ds / "farm_1" / "info.json").read_text()
    labels = write_labels(tmp_path / "l.jsonl", [entry("farm_1", "good.mp4"), entry("farm_2", "good.mp4")])
    assert prepare(videos, labels, ds) == 1
    lines = problem_lines(capsys.readouterr().err)
    assert len(lines) == 1 and "farm_1" in lines[0] and "was not made by prepare" in lines[0]
    assert (ds / "farm_1" / "info.json").read_text() == before and (ds / "farm_2" / ".prepared.json").exists()


# --------------------------------------------------------------------------------------------- check
def test_check_validates_a_dataset_without_writing_and_reports_the_same_way(tmp_path, capsys):
    ds = tmp_path / "authors"
    write_episode(ds, "farm_1", [(0, 0.6, "[WAIT]"), (0.6, 4.0, "[FORWARD]"), (4.0, 999, "[STOP]")])
    write_episode(ds, "farm_2", [(0, 2.0, "[FORWARD]"), (2.0, 999, "[STOP]")])
    write_episode(ds, "forest_1", [(0, 2.0, "[FORWARD]"), (1.0, 999, "[STOP]")])  # overlap
    (ds / "farm_2" / "frames" / "frame_1'4.jpg").write_bytes(b"not an image at all")
    listing = sorted((p, p.stat().st_mtime_ns) for p in ds.rglob("*"))
    assert main(["prepare", "--output_path", str(ds), "--check"]) == 1
    captured = capsys.readouterr()
    lines = [l.removeprefix("[taravln] problem: ") for l in problem_lines(captured.err)]
    assert lines == ["farm_2: frames/frame_1'4.jpg: unreadable image (not a JPEG or PNG image)",
                     "forest_1: label.json: entry 0 ends at 2.0 but entry 1 starts at 1.0 (overlap)"], lines
    assert "check: 3 episodes: 1 ok, 2 with problems; 25 frames, 5.0 s of video; 2 problems" in captured.out
    assert sorted((p, p.stat().st_mtime_ns) for p in ds.rglob("*")) == listing  # nothing written


def test_check_passes_what_prepare_made(grid_dataset, capsys):
    assert main(["prepare", "--output_path", str(grid_dataset), "--check"]) == 0
    assert "check: 5 episodes: 5 ok, 0 with problems; 77 frames, 15.4 s of video; 0 problems" \
        in capsys.readouterr().out


def test_check_refuses_an_episode_without_the_agrivln_horizon(tmp_path, capsys):
    """The authors' layout with frames to int(sst)'8 only: STOP at 6.8 s, AgriVLN HEAD reads 7'0 .. 7'8 too."""
    ds = tmp_path / "authors"
    write_episode(ds, "farm_1", [(0, 6.8, "[FORWARD]"), (6.8, 999, "[STOP]")])  # frames 0'0 .. 6'8
    assert main(["prepare", "--output_path", str(ds), "--check"]) == 1
    lines = [l.removeprefix("[taravln] problem: ") for l in problem_lines(capsys.readouterr().err)]
    assert lines == ["farm_1: frames/frame_7'0.jpg: missing (the decision loop reads 0'0..7'8)"], lines
