"""Run identity: what changes the config hash, what does not, and what the mismatch message names."""

from __future__ import annotations

from taravln_local.backends.registry import location_args
from taravln_local.config import RunConfig
from taravln_local.identity import config_diff, config_hash, score_hash

EXTRA = {"dataset_path": "/data/A2A", "prompt_hashes": {"navigator_system": "abc"}}


def cfg(**kw) -> dict:
    base = dict(dataset="/data/A2A", output_path="out", model="openai",
                model_args="base_url=http://127.0.0.1:8000/v1,vlm=Qwen/Qwen2.5-VL-7B-Instruct,concurrency=8")
    base.update(kw)
    return RunConfig(**base).to_dict()


def test_each_backend_declares_its_location_args():
    assert set(location_args("openai")) == {"base_url", "concurrency", "timeout", "max_retries", "backoff",
                                            "max_response_mb", "api_key_env", "server"}
    assert set(location_args("hf")) == {"device_map", "batch_size", "prefix_cache", "prefix_cache_mb"}
    assert location_args("replay") == () and location_args(None) == ()


def test_where_and_how_fast_keep_the_hash():
    h = config_hash(cfg(), EXTRA)
    assert len(h) == 16
    same = [cfg(model_args="base_url=http://127.0.0.1:9001/v1,vlm=Qwen/Qwen2.5-VL-7B-Instruct,concurrency=32,timeout=5"),
            cfg(batch_size=64, limit=3, output_path="elsewhere", resume="off", scenes="farm")]
    assert all(config_hash(c, EXTRA) == h for c in same)


def test_what_changes_outputs_changes_the_hash_and_is_named():
    base = cfg()
    for change, named in ((cfg(model_args="base_url=http://127.0.0.1:8000/v1,vlm=Qwen/Qwen2.5-VL-32B-Instruct"),
                           ["model_args.vlm"]),
                          (cfg(protocol="corrected"), ["protocol"]),
                          (cfg(principles="IR,ER"), ["principles"]),
                          (cfg(max_new_tokens=64), ["max_new_tokens"])):
        assert config_hash(change, EXTRA) != config_hash(base, EXTRA)
        assert config_diff(base, change) == named
    assert config_hash(base, {**EXTRA, "prompt_hashes": {"navigator_system": "def"}}) != config_hash(base, EXTRA)
    # a location-only key of one backend is an output key of another: hf's batch_size is not openai's
    hf = cfg(model="hf", model_args="vlm=tiny:qwen2.5-vl,device_map=cpu,batch_size=4")
    assert config_hash(cfg(model="hf", model_args="vlm=tiny:qwen2.5-vl,device_map=auto"), EXTRA) == \
        config_hash(hf, EXTRA)
    assert config_hash(cfg(model="hf", model_args="vlm=tiny:qwen2.5-vl,dtype=float32"), EXTRA) != \
        config_hash(hf, EXTRA)


def test_score_hash_depends_on_source_and_settings():
    a = score_hash("0123456789abcdef", "faithful", "tara", "auto")
    assert a != score_hash("0123456789abcdef", "corrected", "tara", "auto")
    assert a != score_hash("upstream:/runs/x", "faithful", "tara", "auto")
    assert a == score_hash("0123456789abcdef", "faithful", "tara", "auto") and len(a) == 16


def test_an_option_added_later_keeps_old_hashes_at_its_default():
    old = {k: v for k, v in cfg().items() if k != "follow_links"}
    assert config_hash(cfg(follow_links=False), EXTRA) == config_hash(old, EXTRA)
    assert config_hash(cfg(follow_links=True), EXTRA) != config_hash(old, EXTRA)
