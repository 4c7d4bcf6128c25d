"""Run identity: what changes the config hash, what does not, and what the mismatch message names."""

from __future__ import annotations

from taravln_local.backends.registry import location_args
from taravln_local.config.run_config import RunConfig
from taravln_local.config.identity import config_diff, config_hash, score_hash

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


# ------------------------------------------------------- the hash lists come from the field declarations
def test_the_hash_lists_follow_from_each_fields_identity_role():
    from dataclasses import fields

    from taravln_local.config.fields import LATER, LOCATION, identity_roles
    from taravln_local.config.identity import LATER_FIELDS, NON_OUTPUT_FIELDS

    roles = identity_roles(RunConfig)  # raises when a field has none
    assert list(roles) == [f.name for f in fields(RunConfig)]
    assert NON_OUTPUT_FIELDS == tuple(name for name, role in roles.items() if role == LOCATION)
    assert set(LATER_FIELDS) == {name for name, role in roles.items() if role == LATER}
    # the hand lists they replaced (main before issue 18), less "config", which RunConfig never had
    assert set(NON_OUTPUT_FIELDS) == {"output_path", "batch_size", "scenes", "episodes", "limit", "resume",
                                      "export_upstream", "progress", "offline", "fail_fast", "label"}
    # translator_vision (issue 22) is left out of the written block at its default: WRITTEN_KEYS below holds
    assert LATER_FIELDS == {"follow_links": False, "instruction_field": "instruction", "translator_vision": "off",
                            "method": "tara"}


def test_a_new_field_without_an_identity_role_is_refused():
    from dataclasses import dataclass

    import pytest

    from taravln_local.config.fields import OUTPUT, identity_roles, option

    @dataclass
    class Grown(RunConfig):
        new_knob: int = option(3, "an option whose author forgot to say whether it changes outputs")

    with pytest.raises(TypeError, match=r"no identity role .*\['new_knob'\]"):
        identity_roles(Grown)

    @dataclass
    class Declared(RunConfig):
        new_knob: int = option(3, "this one says", role=OUTPUT)

    assert identity_roles(Declared)["new_knob"] == OUTPUT


# ------------------------------------------ hashes pinned on main before the config model (commit c2b1bd4)
PINNED = {
    "67c72ec80027652a": dict(dataset="demo", output_path="out", model="random"),
    "cbb32d1ce632f12f": dict(dataset="/data/A2A", output_path="o", model="hf", guided="on", early_stop="off",
                             model_args="vlm=qwen2.5-vl-7b-instruct,dtype=bfloat16,device_map=auto",
                             bertscore="off", resume="off", principles="IR, ER", max_new_tokens=192,
                             llm_max_new_tokens=512),
    "a559d8cb38a1a43d": dict(dataset="/data/A2A", output_path="o", model="hf", model_args="vlm=x",
                             llm_model="openai", translator="off", scenes="farm,forest", episodes="farm_1",
                             llm_model_args="base_url=http://127.0.0.1:8000/v1,llm=Qwen/Qwen2.5-7B-Instruct,"
                                            "concurrency=8",
                             limit=3, protocol="corrected", protocol_variant="agrivln", complexity="label",
                             stl_fallback="single", instruction_field="MIa", follow_links=True, label="x",
                             progress="on", batch_size=3, seed=4, export_upstream=True, offline=True,
                             fail_fast=True, bertscore_model="m", bertscore_layers=6),
}
#: RunConfig.to_dict()'s keys in the order results.json and run_config.json wrote them on that commit
WRITTEN_KEYS = ["dataset", "output_path", "model", "model_args", "llm_model", "llm_model_args", "translator",
                "principles", "protocol", "protocol_variant", "instruction_field", "early_stop", "batch_size",
                "scenes", "episodes", "limit", "seed", "resume", "bertscore_model", "bertscore_layers", "bertscore",
                "complexity", "stl_fallback", "guided", "max_new_tokens", "llm_max_new_tokens", "export_upstream",
                "progress", "offline", "label", "fail_fast", "follow_links"]
#: keys added since, each after the ones before it (so an old block's keys keep their order)
ADDED_KEYS = ["method"]


def test_configs_of_existing_runs_keep_their_hashes_and_written_blocks():
    for expected, kw in PINNED.items():
        written = RunConfig(**kw).to_dict()
        assert config_hash(written, EXTRA) == expected, kw
        assert list(written) == WRITTEN_KEYS + ADDED_KEYS
    written = RunConfig(**PINNED["cbb32d1ce632f12f"]).to_dict()
    assert (written["guided"], written["early_stop"], written["translator"], written["resume"]) == \
        ("on", "off", "on", "off")
    assert (written["max_new_tokens"], written["llm_max_new_tokens"], written["principles"]) == (192, 512, "IR, ER")


def test_the_new_spellings_give_the_same_hash():
    from taravln_local.config.gen_kwargs import GenKwargs

    old = PINNED["cbb32d1ce632f12f"]
    new = {**old, "guided": True, "early_stop": False, "bertscore": False, "resume": False}
    del new["max_new_tokens"], new["llm_max_new_tokens"]
    for gen in ({"gen_kwargs": "max_new_tokens=192", "llm_gen_kwargs": {"max_new_tokens": 512}},
                {"gen_kwargs": GenKwargs(192), "llm_gen_kwargs": GenKwargs(max_new_tokens=512)}):
        assert config_hash(RunConfig(**new, **gen).to_dict(), EXTRA) == "cbb32d1ce632f12f"


def test_the_method_is_hashed_only_where_the_translator_switch_cannot_say_it():
    base = dict(dataset="/data/A2A", output_path="o", model="replay")
    off, agrivln = RunConfig(**base, translator="off").to_dict(), RunConfig(**base, method="agrivln").to_dict()
    assert off == agrivln and off["method"] == "agrivln"
    assert config_hash(off, EXTRA) == config_hash({k: v for k, v in off.items() if k != "method"}, EXTRA)
    assert config_diff(off, agrivln) == []
    imac = RunConfig(**base, method="imac").to_dict()
    assert config_hash(imac, EXTRA) == "52b3c8e14986aa4d"  # pinned: an imac run's identity
    assert config_diff(off, imac) == ["method", "protocol_variant"]
