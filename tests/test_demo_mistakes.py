"""The demo set's A2A-MI copies (data/mistakes.py): one mistake each that frame 0'0 contradicts, the oracle
answers of every stage for them, and the files that existed before them unchanged to the byte."""

import hashlib
import json
import re

import numpy as np
import pytest
from PIL import Image

from helpers import read_results, run_cli, samples_by_id
from taravln_local.data import demo, render
from taravln_local.data.instructions import DEMO_EPISODES, LANDMARK_COLOURS
from taravln_local.data.load import load_episode
from taravln_local.data.mistakes import DEMO_MISTAKES, MISTAKE_FIELDS, first_turn
from taravln_local.roles.tags import first_tag

SPEC = {ep.episode_id: ep for ep in DEMO_EPISODES}
#: sha256 over (relative path, bytes) of every file the demo set had before A2A-MI (info.json in its old form)
BEFORE_MI = "d076d1b92611ac94543379cdf334bbebb2c541d50e053b781ea4fd06f6aeddff"
OLD_INFO_KEYS = ["episode_id", "instruction", "length", "subtask_count"]


@pytest.fixture(scope="module")
def demo_root(tmp_path_factory):
    return demo.ensure_demo_dataset(tmp_path_factory.mktemp("cache"))


def test_the_files_from_before_a2a_mi_are_byte_identical(demo_root):
    h = hashlib.sha256()
    new = {demo.MARKER} | {demo.MI_RESPONSES_FILE.format(f) for f in MISTAKE_FIELDS}
    for p in sorted(q for q in demo_root.rglob("*") if q.is_file() and q.name not in new):
        data = p.read_bytes()
        if p.name == "info.json":
            info = json.loads(data)
            assert list(info) == OLD_INFO_KEYS + list(MISTAKE_FIELDS)  # the new keys after the old, in order
            old = {k: info[k] for k in OLD_INFO_KEYS}
            data = (json.dumps(old, indent=4, ensure_ascii=False) + "\n").encode()
        h.update(str(p.relative_to(demo_root)).encode())
        h.update(data)
    assert h.hexdigest() == BEFORE_MI


def extract_tag(text, name):
    return first_tag(text, name, padded=True)


def frame0(root, eid):
    return np.asarray(Image.open(root / eid / "frames" / "frame_0'0.jpg").convert("RGB")).astype(int)


def colour_mask(img, colour, tol=50):
    return np.abs(img - np.array(colour)).max(axis=2) <= tol


@pytest.mark.parametrize("eid", sorted(SPEC))
def test_each_mistake_contradicts_what_frame_0_0_shows(demo_root, eid):
    ep, img = SPEC[eid], frame0(demo_root, eid)
    info = json.loads((demo_root / eid / "info.json").read_text())
    mistakes = DEMO_MISTAKES[eid]
    landmarks = {lm.name: lm for lm, _ in demo.demo_world(ep).landmarks}
    for field in MISTAKE_FIELDS:
        m = mistakes[field]
        assert info[field] == m.instruction != ep.instruction
        assert m.span in m.instruction and m.landmark in landmarks
        # the landmark the mistake is about is drawn in frame 0'0, in its own colour
        seen = colour_mask(img, landmarks[m.landmark].colour)
        assert seen.sum() > 100, (field, m.landmark)
    # MIa: the colour said is nowhere in the frame, and no landmark of the episode has it
    a = mistakes["MIa"]
    wrong_colour = a.wrong.split()[0]
    assert a.clean.split()[0] != wrong_colour and wrong_colour in LANDMARK_COLOURS
    assert all(not name.startswith(wrong_colour) for name in landmarks)
    assert colour_mask(img, LANDMARK_COLOURS[wrong_colour]).sum() == 0
    # MIn: the object named is none of the episode's landmarks
    n = mistakes["MIn"]
    assert not any(n.wrong in name for name in landmarks) and n.clean in n.landmark
    # MIv: the turn's landmark stands on the clean turn's side of frame 0'0, the mistaken copy turns away
    v = mistakes["MIv"]
    side, target = first_turn(ep)
    xs = np.nonzero(colour_mask(img, landmarks[target].colour))[1]
    centre = (xs.min() + xs.max()) / 2
    assert (v.side, v.landmark, v.wrong) == (side, target, {"left": "right", "right": "left"}[side])
    assert (centre < render.WIDTH / 2 - 40) if side == "left" else (centre > render.WIDTH / 2 + 40)
    clean_sides = re.findall(r"\b(?:left|right)\b", ep.instruction, re.I)
    mi_sides = re.findall(r"\b(?:left|right)\b", v.instruction, re.I)
    assert len(clean_sides) == len(mi_sides) and clean_sides != mi_sides


def test_load_reads_each_copy_and_keeps_the_clean_text(demo_root):
    for field in MISTAKE_FIELDS:
        ep = load_episode(demo_root, "forest_2", instruction_field=field)
        assert ep.instruction == DEMO_MISTAKES["forest_2"][field].instruction
        assert ep.clean_instruction == SPEC["forest_2"].instruction


@pytest.mark.parametrize("field", MISTAKE_FIELDS)
def test_the_oracle_files_answer_every_stage(demo_root, field):
    mi = json.loads((demo_root / f"oracle_responses_{field}.json").read_text())
    clean = json.loads((demo_root / demo.RESPONSES_FILE).read_text())
    assert mi == demo.demo_mi_replay_responses(demo_root, field) and set(mi) == set(SPEC)
    for eid, entry in mi.items():
        m, ep = DEMO_MISTAKES[eid][field], SPEC[eid]
        assert list(entry) == ["translator", "translator_vision", "repair", "stl", "check", "decide"]
        # the text-only translator keeps the mistake; the one that sees frame 0'0 gives the reference translation
        assert extract_tag(entry["translator"], "after_instruction") == m.translation != ep.translation
        assert extract_tag(entry["translator_vision"], "after_instruction") == ep.translation
        # repair: the span, the clean instruction, a summary
        assert extract_tag(entry["repair"], "mistake") == m.span
        assert extract_tag(entry["repair"], "corrected_instruction") == ep.instruction
        assert extract_tag(entry["repair"], "decision_summary")
        # the clean list and decisions; a check at every frame a decision has, none finding a mistake
        assert (entry["stl"], entry["decide"]) == (clean[eid]["stl"], clean[eid]["decide"])
        assert list(entry["check"]) == list(entry["decide"])
        for raw in entry["check"].values():
            assert extract_tag(raw, "mistake") == "None." == extract_tag(raw, "corrected_instruction")
            assert extract_tag(raw, "decision_summary").startswith("Subtask NO.")


def test_an_mi_replay_keeps_the_mistake_in_the_translation_and_solves_every_episode(demo_root, tmp_path):
    run_cli("run", "--dataset", demo_root, "--output_path", tmp_path / "r", "--model", "replay",
            "--model_args", f"responses={demo_root / 'oracle_responses_MIn.json'}", "--instruction_field", "MIn",
            "--bertscore", "off")
    recs = samples_by_id(tmp_path / "r")
    for eid, r in recs.items():
        m = DEMO_MISTAKES[eid]["MIn"]
        assert (r["before_instruction"], r["clean_instruction"], r["after_instruction"]) == \
               (m.instruction, SPEC[eid].instruction, m.translation)
    assert read_results(tmp_path / "r")["results"]["all"]["SR"] == 1.0
