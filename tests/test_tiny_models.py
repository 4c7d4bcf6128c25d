"""The tiny-model factory: a locally trained Qwen tokenizer and tiny Qwen2 / Qwen2.5-VL / Qwen3-VL models
that save and reload like hub checkpoints, with the real checkpoints' visual-token budgets."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("transformers")

from taravln_local.testing import build_tiny, cache_root, tiny_model_path  # noqa: E402
from taravln_local.testing.tokenizer import SPECIAL_TOKENS, build_tokenizer, special_token_ids  # noqa: E402


@pytest.fixture(scope="module")
def frame_640x360(tmp_path_factory):
    import numpy as np
    from PIL import Image

    path = tmp_path_factory.mktemp("frames") / "frame.jpg"
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (360, 640, 3), dtype=np.uint8)).save(path)
    return path


def test_tokenizer_round_trip_special_tokens_and_template(tmp_path):
    from transformers import AutoTokenizer

    tok = build_tokenizer()
    ids = special_token_ids(tok)
    assert len(set(ids.values())) == 6  # bos == pad == <|endoftext|>, as in Qwen
    assert tok.eos_token == "<|im_end|>" and tok.pad_token == "<|endoftext|>" and tok.padding_side == "left"
    text = "Walk 3 m past the corn row, then stop. Ünïcode ✓ <think>x</think>"
    assert tok.decode(tok(text)["input_ids"]) == text  # byte-level: any text round-trips
    for special in SPECIAL_TOKENS:
        assert len(tok(special, add_special_tokens=False)["input_ids"]) == 1

    messages = [
        {"role": "system", "content": [{"type": "text", "text": "You navigate."}]},
        {"role": "user", "content": [{"type": "text", "text": "Go."}, {"type": "image", "path": "f.jpg"}]},
    ]
    rendered = tok.apply_chat_template(messages, tokenize=False, add_generation_prompt=True)
    assert rendered == ("<|im_start|>system\nYou navigate.<|im_end|>\n<|im_start|>user\n"
                        "Go.<|vision_start|><|image_pad|><|vision_end|><|im_end|>\n<|im_start|>assistant\n")
    plain = tok.apply_chat_template([{"role": "user", "content": "hi"}], tokenize=False)
    assert plain.startswith("<|im_start|>system\nYou are a helpful assistant.<|im_end|>\n")

    tok.save_pretrained(tmp_path)
    again = AutoTokenizer.from_pretrained(tmp_path)
    assert again(rendered)["input_ids"] == tok(rendered)["input_ids"]
    assert again.padding_side == "left" and again.chat_template == tok.chat_template


def test_tiny_model_path_builds_once_atomically(tmp_path, monkeypatch):
    folder = tiny_model_path("qwen2", cache_dir=tmp_path)
    assert (folder / "config.json").is_file() and (folder / "model.safetensors").is_file()
    assert json.loads((folder / "config.json").read_text())["model_type"] == "qwen2"
    stamp = (folder / "model.safetensors").stat().st_mtime_ns
    assert tiny_model_path("qwen2", cache_dir=tmp_path) == folder  # reused, not rebuilt
    assert (folder / "model.safetensors").stat().st_mtime_ns == stamp
    assert [p.name for p in tmp_path.iterdir()] == [folder.name]  # no temporary build folder left behind

    monkeypatch.setenv("TARAVLN_CACHE", str(tmp_path / "elsewhere"))
    assert cache_root() == tmp_path / "elsewhere" / "tiny"
    with pytest.raises(ValueError, match="unknown tiny model kind"):
        tiny_model_path("llama")


@pytest.mark.parametrize("kind,model_type,tokens_default,tokens_57600", [
    ("qwen2.5-vl", "qwen2_5_vl", 299, 66),
    ("qwen3-vl", "qwen3_vl", 220, 50),
])
def test_vision_models_reload_with_real_token_budgets(kind, model_type, tokens_default, tokens_57600,
                                                      tmp_path, frame_640x360):
    import torch
    from PIL import Image
    from transformers import AutoModelForImageTextToText, AutoProcessor

    folder = build_tiny(kind, tmp_path / kind)
    assert json.loads((folder / "config.json").read_text())["model_type"] == model_type
    processor = AutoProcessor.from_pretrained(folder)
    model = AutoModelForImageTextToText.from_pretrained(folder, use_safetensors=True)
    assert sum(p.numel() for p in model.parameters()) < 1_000_000

    messages = [{"role": "user", "content": [{"type": "image"}, {"type": "text", "text": "Where?"}]}]
    text = processor.apply_chat_template(messages, tokenize=False, add_generation_prompt=True)
    image = Image.open(frame_640x360)
    for budget, expected in ((None, tokens_default), (57600, tokens_57600)):
        kw = {} if budget is None else {"images_kwargs": {"size": {"longest_edge": budget, "shortest_edge": 3136}}}
        enc = processor(text=[text], images=[image], return_tensors="pt", **kw)
        assert int(enc["image_grid_thw"].prod()) // 4 == expected
        assert int((enc["input_ids"] == model.config.image_token_id).sum()) == expected
    with torch.inference_mode():
        out = model.generate(**enc, max_new_tokens=3, do_sample=False)
    assert out.shape[1] <= enc["input_ids"].shape[1] + 3


@pytest.mark.parametrize("kind,base", [("qwen2.5-vl-hd32", "qwen2.5-vl"), ("qwen2-hd32", "qwen2")])
def test_hd32_variants_have_head_dim_32_and_leave_the_default_kinds_alone(kind, base, tmp_path):
    """vLLM's CPU attention needs head_dim >= 32: the -hd32 kinds have 2 heads, 1 KV head (mrope [4, 6, 6])
    and are otherwise their base kind; the base kinds keep head_dim 16, so existing hashes hold."""
    configs = {}
    for k in (kind, base):
        config = json.loads((build_tiny(k, tmp_path / k) / "config.json").read_text())
        configs[k] = config.get("text_config", config)
    hd32, default = configs[kind], configs[base]
    assert hd32["hidden_size"] // hd32["num_attention_heads"] == 32 and hd32["num_key_value_heads"] == 1
    assert default["hidden_size"] // default["num_attention_heads"] == 16 and default["num_key_value_heads"] == 2
    if "mrope_section" in default["rope_parameters"]:
        assert hd32["rope_parameters"]["mrope_section"] == [4, 6, 6] and default["rope_parameters"]["mrope_section"] == [2, 3, 3]
    differ = {k for k in set(hd32) | set(default) if hd32.get(k) != default.get(k)}
    assert differ <= {"num_attention_heads", "num_key_value_heads", "rope_parameters", "head_dim"}, differ
