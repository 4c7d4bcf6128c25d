"""``OUT/first_requests.json`` (issue 20 item 6): each stage's first request as the model got it -- hf: the token
ids and their text, a VLM's pixel budget and visual tokens per frame; openai: the request body without the image
bytes; replay and the policies: the rendered conversation -- written once per run by rank 0 through RunFolder."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from taravln_local.backends.base import GenerationConfig
from taravln_local.backends.first_requests import FirstRequestWatch, image_placeholder, without_image_bytes
from taravln_local.config.run_config import RunConfig
from taravln_local.data.dataset_root import resolve_dataset_root
from taravln_local.data.demo import RESPONSES_FILE
from taravln_local.messages import Conversation, ImagePart, TextPart
from taravln_local.outputs.layout import FIRST_REQUESTS_NAME
from taravln_local.commands.run_command import run_evaluation

sys.path.insert(0, str(Path(__file__).parent))
from chat_server import ChatServer  # noqa: E402

STAGES = ["translate", "stl", "decide"]


def replay_cfg(out: Path, **more) -> RunConfig:
    responses = resolve_dataset_root("demo") / RESPONSES_FILE
    settings = {"episodes": "farm_1,garden_1", **more}
    return RunConfig(dataset="demo", output_path=str(out), model="replay", model_args=f"responses={responses}",
                     bertscore=False, **settings)


def read(out: Path) -> dict:
    return json.loads((out / FIRST_REQUESTS_NAME).read_text(encoding="utf-8"))


def test_replay_run_writes_each_stages_rendered_conversation_once(tmp_path):
    out = tmp_path / "r"
    results = run_evaluation(replay_cfg(out))
    data = read(out)
    assert data["config_hash"] == results.config.hash
    assert list(data["stages"]) == STAGES
    decide = data["stages"]["decide"]
    assert (decide["form"], decide["backend"], decide["episode_id"], decide["time"]) == \
        ("conversation", "replay", "farm_1", "0'0")
    assert decide["text"].startswith("system:\nYou are the navigator") and "<image farm_1/frames/frame_0'0.jpg>" in decide["text"]
    assert decide["generation"]["max_new_tokens"] == 256
    # a resumed run keeps the file its first session wrote; a new config over the folder writes its own
    before = (out / FIRST_REQUESTS_NAME).read_bytes()
    run_evaluation(replay_cfg(out, episodes="farm_1,garden_1,farm_2"))
    assert (out / FIRST_REQUESTS_NAME).read_bytes() == before
    again = run_evaluation(replay_cfg(out, protocol_variant="agrivln", resume=False))
    assert read(out)["config_hash"] == again.config.hash != results.config.hash


def test_policy_runs_record_only_the_decide_stage(tmp_path):
    run_evaluation(RunConfig(dataset="demo", output_path=str(tmp_path / "p"), model="random", episodes="farm_1"))
    assert list(read(tmp_path / "p")["stages"]) == ["decide"]


def test_hf_records_token_ids_their_text_and_the_vlms_pixel_budget(tmp_path):
    pytest.importorskip("transformers")
    out = tmp_path / "hf"
    run_evaluation(RunConfig(dataset="demo", output_path=str(out), model="hf", episodes="farm_1", bertscore=False,
                             model_args="llm=tiny:qwen2,vlm=tiny:qwen2.5-vl,max_pixels=57600", stl_fallback="single",
                             gen_kwargs="max_new_tokens=8", llm_gen_kwargs="max_new_tokens=8"))
    stages = read(out)["stages"]
    assert list(stages) == STAGES
    from taravln_local.testing.tokenizer import build_tokenizer

    tok = build_tokenizer()
    for stage, entry in stages.items():
        assert entry["form"] == "tokens" and entry["prompt_tokens"] == len(entry["token_ids"])
        assert tok.decode(entry["token_ids"], skip_special_tokens=False) == entry["text"]
        assert entry["text"].startswith("<|im_start|>system\n"), stage
    decide = stages["decide"]
    assert decide["model"] == "tiny:qwen2.5-vl" and decide["max_pixels"] == 57600 and decide["min_pixels"]
    assert decide["visual_tokens"] == [decide["visual_tokens_640x360"]] == [66]  # one 640x360 frame
    assert decide["text"].count("<|image_pad|>") == 66


def test_openai_records_the_body_without_image_bytes(tmp_path):
    pytest.importorskip("httpx")
    from PIL import Image

    from taravln_local.backends.openai_chat import create

    frame = tmp_path / "0'0.jpg"
    Image.new("RGB", (640, 360), (40, 120, 30)).save(frame, format="JPEG")
    conv = Conversation(system="You are a navigator.", user=[TextPart("walk"), ImagePart(frame)],
                        meta={"stage": "decide", "episode_id": "farm_1", "time": "0'0"})
    with ChatServer() as server:
        backend = create({"base_url": server.base_url, "vlm": "vlm-y", "timeout": "10"}, frozenset({"decide"}))
        watch = FirstRequestWatch(backend)
        try:
            watch.chat([conv], GenerationConfig(max_new_tokens=8))
            watch.chat([conv], GenerationConfig(max_new_tokens=8))
        finally:
            watch.close()
        [first, _] = server.chat_requests
    entry = watch.entries["decide"]
    assert entry["form"] == "request body" and entry["episode_id"] == "farm_1"
    sent = first.body
    image = f"<image 640x360 jpeg, {frame.stat().st_size} bytes>"
    assert entry["body"]["messages"][1]["content"][1]["image_url"]["url"] == image
    sent["messages"][1]["content"][1]["image_url"]["url"] = image
    assert entry["body"] == sent  # otherwise exactly what went out
    assert "base64" not in json.dumps(entry)


def test_image_placeholder_and_nested_bodies():
    assert image_placeholder("data:image/png;base64,AAAA") == "<image png, 3 bytes>"  # not decodable: no size
    assert without_image_bytes({"a": [{"u": "data:image/png;base64,AAAA"}, "text"]}) == \
        {"a": [{"u": "<image png, 3 bytes>"}, "text"]}
