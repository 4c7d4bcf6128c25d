"""Sampling settings per role (issue 20, items 1 and 2): how they are given, resolved, hashed and written, and
what every backend does with them -- the values the ``authors`` preset sends, per-row seeds in ``hf``, a derived
per-request seed for servers, and an answer cache that never serves a sampled answer for a greedy request."""

from __future__ import annotations

import dataclasses
import math
import re

import pytest

from chat_server import ChatServer
from taravln_local.backends.answer_cache import conversation_key
from taravln_local.backends.base import BackendError, GenerationConfig
from taravln_local.backends.openai_chat import create as create_openai
from taravln_local.config.run_config import RunConfig
from taravln_local.config.fields import merge_layers
from taravln_local.errors import UsageError
from taravln_local.config.identity import config_hash
from taravln_local.messages import Conversation, ImagePart, TextPart
from taravln_local.runner.wiring import generation_configs
from taravln_local.backends.sample_seeds import request_seed

EXTRA = {"dataset_path": "/data/A2A", "prompt_hashes": {"navigator_system": "abc"}}
OLLAMA = {"temperature": 0.8, "top_p": 0.9, "top_k": 40, "repetition_penalty": 1.1}  # docs/evaluator.md


def cfg(**kw) -> RunConfig:
    return RunConfig(**{"dataset": "demo", "output_path": "out", "model": "openai",
                        "model_args": "model=Qwen/Qwen3-8B", **kw})


def conv(stage: str = "translate", episode: str = "farm_1", time: str | None = None) -> Conversation:
    meta = {"stage": stage, "episode_id": episode, **({"time": time} if time else {})}
    return Conversation(system="Rewrite the instruction.", user="go go forward umm", meta=meta)


# ------------------------------------------------------------------------------- config and identity
def test_greedy_keeps_its_hash_and_writes_no_sampling_key():
    plain = cfg().to_dict()
    for same in (cfg(gen_kwargs="preset=greedy"), cfg(gen_kwargs="temperature=0"),
                 cfg(llm_gen_kwargs="temperature=0,top_p=0.5,seed=9")):  # temperature 0 is greedy: the rest goes
        assert same.to_dict() == plain and config_hash(same.to_dict(), EXTRA) == config_hash(plain, EXTRA)


def test_sampling_settings_are_written_per_role_and_hashed():
    c = cfg(gen_kwargs="temperature=0.7,top_p=0.8,top_k=20,repetition_penalty=1.05,seed=3",
            llm_gen_kwargs={"temperature": 0.6, "seed": 4})
    written = c.to_dict()
    assert {k: written[k] for k in ("temperature", "top_p", "top_k", "repetition_penalty", "sampling_seed",
                                    "llm_temperature", "llm_sampling_seed")} == \
        {"temperature": 0.7, "top_p": 0.8, "top_k": 20, "repetition_penalty": 1.05, "sampling_seed": 3,
         "llm_temperature": 0.6, "llm_sampling_seed": 4}
    assert written["seed"] == 0  # the run's --seed is its own key
    assert config_hash(written, EXTRA) != config_hash(cfg().to_dict(), EXTRA)
    other_seed = cfg(gen_kwargs="temperature=0.7,top_p=0.8,top_k=20,repetition_penalty=1.05,seed=4",
                     llm_gen_kwargs={"temperature": 0.6, "seed": 4})
    assert config_hash(other_seed.to_dict(), EXTRA) != config_hash(written, EXTRA)
    # the written keys read back as the same config (as a config file gives them)
    again = RunConfig(**merge_layers(RunConfig, {k: v for k, v in written.items() if k != "dataset_path"}))
    assert again.to_dict() == written


def test_a_preset_and_the_values_it_stands_for_are_one_config():
    tara = cfg(gen_kwargs="preset=authors", llm_gen_kwargs="preset=authors")
    assert tara.gen_kwargs.settings() == {"max_new_tokens": 256, "temperature": 1.0, "top_p": 1.0, "top_k": 0,
                                          "repetition_penalty": 1.0}
    spelled = cfg(gen_kwargs="temperature=1,top_p=1,top_k=0,repetition_penalty=1",
                  llm_gen_kwargs="temperature=1.0,top_p=1.0,top_k=0,repetition_penalty=1.0")
    assert config_hash(tara.to_dict(), EXTRA) == config_hash(spelled.to_dict(), EXTRA)
    agrivln = cfg(protocol_variant="agrivln", gen_kwargs="preset=authors,seed=2")
    assert {k: agrivln.to_dict()[k] for k in OLLAMA} == OLLAMA and agrivln.gen_kwargs.seed == 2
    # settings given beside a preset win over its values
    assert cfg(protocol_variant="imac", gen_kwargs="preset=authors,top_k=10").gen_kwargs.top_k == 10


def test_the_card_preset_reads_the_cards_structured_recommendation():
    qwen3 = cfg(llm_gen_kwargs="preset=card").llm_gen_kwargs  # model=Qwen/Qwen3-8B: the card by its hub id
    assert (qwen3.temperature, qwen3.top_p, qwen3.top_k, qwen3.repetition_penalty) == (0.7, 0.8, 20, 1.0)
    r1 = cfg(model="hf", model_args="llm=deepseek-r1-distill-qwen-7b,vlm=tiny:qwen2.5-vl",
             llm_gen_kwargs="preset=card").llm_gen_kwargs
    assert (r1.temperature, r1.top_p, r1.top_k) == (0.6, 0.95, 0)
    with pytest.raises(UsageError, match="preset=card: the card 'qwen2.5-7b-instruct' recommends no sampling"):
        cfg(model="hf", model_args="llm=qwen2.5-7b-instruct", llm_gen_kwargs="preset=card")
    with pytest.raises(UsageError, match="no model card names 'tiny:qwen2.5-vl'"):
        cfg(model="hf", model_args="vlm=tiny:qwen2.5-vl", gen_kwargs="preset=card")


@pytest.mark.parametrize("given, message", [
    ("top_p=0.9", "top_p: sampling settings, which need temperature > 0"),
    ("temperature=-1", "temperature must be 0 or in [0.01, 100] (0: greedy); got '-1'"),
    ("temperature=0.7,top_p=1.5", "top_p must be in (0, 1]"),
    ("preset=hot", "preset must be one of greedy, card, authors"), ("temperature=warm", "must be a number"),
])
def test_a_bad_sampling_setting_is_one_line(given, message):
    with pytest.raises(UsageError, match=re.escape(message)):
        cfg(gen_kwargs=given)


# issue 29, items 1, 2, 3 and 6: each was accepted, hashed and run (an internal error per episode, a 128 TB KV
# reservation, a bare Infinity in run_config.json, or every sampled answer the last vocabulary id)
MAX_SEED = "9223372036854775807"


@pytest.mark.parametrize("given, message", [
    ("seed=18446744073709551616,temperature=0.7", f"seed must be an integer in [0, {MAX_SEED}]; got '18446744073709551616'"),
    ("max_new_tokens=0", "max_new_tokens must be an integer in [1, 32768]; got '0'"),
    ("max_new_tokens=-5", "max_new_tokens must be an integer in [1, 32768]; got '-5'"),
    ("max_new_tokens=1000000000000", "max_new_tokens must be an integer in [1, 32768]; got '1000000000000'"),
    ("max_new_tokens=" + "9" * 5000, "max_new_tokens must be an integer in [1, 32768]; got '9999"),
    ("temperature=0.7,top_k=100000000000000000000000000000", "top_k must be an integer in [0, 1048576] (0: no top-k)"),
    ("temperature=0.7,top_k=-1", "top_k must be an integer in [0, 1048576]"),
    ("temperature=inf", "temperature must be 0 or in [0.01, 100] (0: greedy); got 'inf'"),
    ("temperature=1e999", "temperature must be 0 or in [0.01, 100] (0: greedy); got '1e999'"),
    ("temperature=nan", "temperature must be 0 or in [0.01, 100] (0: greedy); got 'nan'"),
    ("temperature=1e-300", "temperature must be 0 or in [0.01, 100] (0: greedy); got '1e-300'"),
    ("temperature=0.7,repetition_penalty=inf", "repetition_penalty must be in [0.01, 100]; got 'inf'"),
    ("temperature=0.7,top_p=nan", "top_p must be in (0, 1]; got 'nan'"),
    ("temperature=0.5,temperature=0.9", "--gen_kwargs: 'temperature' is given twice ('0.5' and '0.9')"),
])
def test_every_setting_is_finite_and_in_its_documented_range(given, message):
    with pytest.raises(UsageError, match=re.escape(message)):
        cfg(gen_kwargs=given)


@pytest.mark.parametrize("table, message", [
    ({"temperature": math.inf}, "temperature must be 0 or in [0.01, 100] (0: greedy); got inf"),  # TOML inf, JSON Infinity
    ({"temperature": math.nan}, "temperature must be 0 or in [0.01, 100] (0: greedy); got nan"),
    ({"temperature": 10**400}, "temperature must be 0 or in [0.01, 100] (0: greedy); got an integer of about 401 digits"),
    ({"temperature": 0.7, "seed": 2**64}, f"seed must be an integer in [0, {MAX_SEED}]; got 18446744073709551616"),
    ({"max_new_tokens": 10**12}, "max_new_tokens must be an integer in [1, 32768]; got 1000000000000"),
    ({"max_new_tokens": True}, "max_new_tokens must be an integer; got True"),
])
def test_a_config_files_table_is_ranged_as_the_flag_is(table, message):
    with pytest.raises(UsageError, match=re.escape(message)):
        cfg(llm_gen_kwargs=table)


def test_the_runs_seed_and_the_model_args_are_ranged_and_their_keys_given_once():
    with pytest.raises(UsageError, match=re.escape(f"--seed must be an integer in [0, {MAX_SEED}]; got 18446744073709551616")):
        cfg(seed=2**64)
    with pytest.raises(UsageError, match=re.escape("--seed must be an integer in [0,")):
        cfg(seed=-1)
    with pytest.raises(UsageError, match="--model_args: model_args key 'model' is given twice; give each key once"):
        cfg(model_args="model=a,model=b")
    with pytest.raises(UsageError, match="--llm_model_args: model_args key 'api_key_env' is given twice"):
        cfg(llm_model="openai", llm_model_args="model=a,api_key_env=A,api_key_env=B")
    edges = cfg(seed=2**63 - 1, gen_kwargs="temperature=0.01,top_k=1048576,repetition_penalty=100,max_new_tokens=32768")
    assert (edges.seed, edges.gen_kwargs.max_new_tokens, edges.gen_kwargs.temperature) == (2**63 - 1, 32768, 0.01)


def test_a_greedy_request_carries_the_runs_seed_folded_into_31_bits():
    """Issue 29, item 1: greedy requests sent the run's seed raw (llama.cpp takes a uint32, vLLM an int64)."""
    meta = conv().meta
    assert GenerationConfig(seed=5).request_seed(meta) == 5  # below 2**31: the seed itself, as recorded before
    assert GenerationConfig(seed=2**63 - 1).request_seed(meta) == 2**31 - 1
    assert GenerationConfig(seed=2**40 + 7).request_seed(meta) == 7
    assert GenerationConfig().request_seed(meta) is None
    sampled = GenerationConfig(seed=2**63 - 1, temperature=0.7).request_seed(meta)
    assert 0 <= sampled < 2**31


def test_each_stage_gets_its_roles_sampling_and_seed():
    gen = generation_configs(cfg(seed=5, gen_kwargs="temperature=0.7,top_k=20",
                                 llm_gen_kwargs="temperature=0.6,seed=9"))
    assert (gen["decide"].temperature, gen["decide"].top_k, gen["decide"].seed) == (0.7, 20, 5)
    assert (gen["translate"].temperature, gen["stl"].seed) == (0.6, 9)


# ------------------------------------------------------------------------------------ request seeds
def test_a_request_seed_depends_on_the_seed_episode_stage_and_step_only():
    base = {"episode_id": "farm_1", "stage": "decide", "time": "0'4"}
    assert request_seed(3, base) == request_seed(3, dict(reversed(list(base.items()))))
    others = [request_seed(4, base), request_seed(3, {**base, "episode_id": "farm_2"}),
              request_seed(3, {**base, "stage": "stl"}), request_seed(3, {**base, "time": "0'5"})]
    assert request_seed(3, base) not in others and all(0 <= s < 2**31 for s in others)
    greedy = GenerationConfig(seed=3)
    assert greedy.request_seed(base) == 3  # greedy requests keep the run's seed, as before


def test_the_answer_cache_key_holds_every_sampling_setting():
    c = conv()
    keys = {conversation_key("translate", c, {"m": 1}, g) for g in (
        GenerationConfig(max_new_tokens=8), GenerationConfig(max_new_tokens=8, temperature=0.7, seed=3),
        GenerationConfig(max_new_tokens=8, temperature=0.7, seed=4),
        GenerationConfig(max_new_tokens=8, temperature=0.7, seed=3, top_k=20),
        GenerationConfig(max_new_tokens=8, temperature=0.7, seed=3, repetition_penalty=1.1))}
    assert len(keys) == 5


# ------------------------------------------------------------------------------------------ servers
def _bodies(gen: GenerationConfig, convs: list[Conversation], **args: str) -> list[dict]:
    with ChatServer(owned_by=args.pop("owned_by", None)) as server:
        with create_openai({"base_url": server.base_url, "model": "m", "backoff": "0.01", **args},
                           frozenset({"translate", "decide"})) as backend:
            gens = backend.chat(convs, gen)
            info = backend.describe()
        assert all(g.error is None for g in gens)
        assert [g.extra["sample_seed"] for g in gens] == [gen.request_seed(c.meta) for c in convs]
        assert info["seed_support"]
        return sorted((r.body for r in server.chat_requests), key=lambda b: b["seed"])


def test_the_authors_preset_sends_the_openai_defaults_for_t_aravln():
    gen = generation_configs(cfg(llm_gen_kwargs="preset=authors"))["translate"]
    [body] = _bodies(gen, [conv()])
    assert (body["temperature"], body["top_p"], body["seed"]) == (1.0, 1.0, gen.request_seed(conv().meta))
    assert "top_k" not in body and "repetition_penalty" not in body  # neutral: not sent (the API has neither)


def test_the_authors_preset_sends_ollamas_defaults_for_agrivln_in_the_engines_spelling():
    gen = generation_configs(cfg(protocol_variant="agrivln", llm_gen_kwargs="preset=authors"))["translate"]
    convs = [conv(episode=f"farm_{k}") for k in range(3)]
    for bodies in (_bodies(gen, convs, server="vllm"), _bodies(gen, convs, owned_by="vllm")):
        assert [{k: b[k] for k in OLLAMA} for b in bodies] == [OLLAMA] * 3
        assert len({b["seed"] for b in bodies}) == 3  # one seed per request
    [llamacpp] = _bodies(gen, convs[:1], server="llamacpp")
    assert llamacpp["repeat_penalty"] == 1.1 and "repetition_penalty" not in llamacpp


def test_top_k_on_the_openai_api_is_refused_before_anything_is_sent():
    gen = GenerationConfig(max_new_tokens=8, temperature=0.7, top_k=20)
    with ChatServer() as server, create_openai({"base_url": server.base_url, "model": "m", "server": "openai"},
                                               frozenset({"translate"})) as backend:
        with pytest.raises(BackendError, match="the OpenAI API has no top_k"):
            backend.chat([conv()], gen)
        assert server.chat_requests == []


def _openai_run(tmp_path, base_url: str, model_args: str, *flags: str) -> tuple[int, str]:
    from taravln_local.eval.cli import main

    return main(["run", "--dataset", "demo", "--model", "openai", "--bertscore", "off", "--output_path",
                 str(tmp_path / "out"), "--model_args", f"base_url={base_url},model=m,{model_args}".rstrip(","),
                 *flags]), str(tmp_path / "out")


@pytest.mark.parametrize("flags, words", [
    (("--gen_kwargs", "temperature=0.7,top_k=20"), "--gen_kwargs top_k=20: server=openai"),
    (("--llm_gen_kwargs", "temperature=0.7,repetition_penalty=1.1"), "--llm_gen_kwargs repetition_penalty=1.1"),
])
def test_top_k_with_server_openai_is_refused_before_anything_is_written(tmp_path, capsys, flags, words):
    """Issue 29, item 9. Was: the folder claimed, then every episode an internal error (refused per request)."""
    with ChatServer() as server:
        rc, out = _openai_run(tmp_path, server.base_url, "server=openai", *flags)
        assert server.chat_requests == []
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and words in err[0] and "the OpenAI API has no" in err[0]
    assert not (tmp_path / "out").exists()


def test_top_k_on_a_server_detected_as_openai_is_refused_before_the_folder_is_claimed(tmp_path, capsys):
    """Issue 29, item 9, the detected case: GET /models names OpenAI, asked while the backends are built."""
    with ChatServer(owned_by="openai") as server:
        rc, out = _openai_run(tmp_path, server.base_url, "", "--gen_kwargs", "temperature=0.7,top_k=20")
        assert server.chat_requests == []
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--gen_kwargs top_k=20: the server answers as OpenAI's API" in err[0]
    assert not (tmp_path / "out" / "run_config.json").exists() and not (tmp_path / "out" / "samples_a2a.jsonl").exists()
    from test_resume_after_kill import scripted_models

    with ChatServer(owned_by="vllm", responder=scripted_models) as server:  # an engine that has the knob: top_k sent
        rc, out = _openai_run(tmp_path, server.base_url, "", "--gen_kwargs", "temperature=0.7,top_k=20", "--limit", "1")
        sampled = [r.body for r in server.chat_requests if r.body["temperature"] == 0.7]  # the navigator's
    assert rc == 0 and sampled and all(b["top_k"] == 20 for b in sampled)


# --------------------------------------------------------------------------------------------- hf
@pytest.fixture(scope="module")
def tiny_hf():
    pytest.importorskip("transformers")
    from taravln_local.backends.hf.backend import create

    backend = create({"llm": "tiny:qwen2", "vlm": "tiny:qwen2.5-vl", "max_pixels": "57600"},
                     frozenset({"translate", "decide"}))
    yield backend
    backend.close()


def test_the_authors_preset_reaches_generate(tiny_hf):
    model = tiny_hf.models["llm"].model
    seen: dict = {}
    original = model.generate

    def generate(*args, **kwargs):
        seen.update(kwargs)
        return original(*args, **kwargs)

    gen = generation_configs(cfg(protocol_variant="agrivln", llm_gen_kwargs="preset=authors,max_new_tokens=4"))
    model.generate = generate
    try:
        [answer] = tiny_hf.chat([conv()], gen["translate"])
    finally:
        del model.generate
    [sampler] = [p for p in seen["logits_processor"] if type(p).__name__ == "RowSampler"]
    assert {k: sampler.settings[k] for k in ("temperature", "top_k", "top_p")} == \
        {"temperature": 0.8, "top_k": 40, "top_p": 0.9}
    assert seen["generation_config"].repetition_penalty == 1.1 and seen["generation_config"].do_sample is False
    assert sampler.seeds == [answer.extra["sample_seed"]] == [gen["translate"].request_seed(conv().meta)]


def _frames(tmp_path) -> list:
    import numpy as np
    from PIL import Image

    rng = np.random.default_rng(1)
    paths = []
    for i in range(3):
        paths.append(tmp_path / f"frame_{i}.jpg")
        Image.fromarray(rng.integers(0, 255, (360, 640, 3), dtype=np.uint8)).save(paths[-1])
    return paths


def test_a_sampled_row_answers_the_same_alone_and_in_any_batch(tiny_hf, tmp_path):
    frames = _frames(tmp_path)
    convs = [Conversation(system="You are a navigator.", user=[TextPart("go " * (i + 1)), ImagePart(f)],
                          meta={"stage": "decide", "episode_id": f"farm_{i}", "time": "0'2"})
             for i, f in enumerate(frames)]
    gen = GenerationConfig(max_new_tokens=6, temperature=0.9, top_p=0.95, top_k=50, seed=3)
    batch = [g.extra["raw"] for g in tiny_hf.chat(convs, gen)]
    alone = [tiny_hf.chat([c], gen)[0].extra["raw"] for c in convs]
    reordered = [g.extra["raw"] for g in tiny_hf.chat(convs[::-1], gen)][::-1]
    assert batch == alone == reordered
    reseeded = [g.extra["raw"] for g in tiny_hf.chat(convs, dataclasses.replace(gen, seed=4))]
    assert reseeded != batch
    greedy = GenerationConfig(max_new_tokens=6)
    assert all("sample_seed" not in g.extra for g in tiny_hf.chat(convs[:1], greedy))


def test_the_row_sampler_refuses_a_temperature_that_overflows_float32():
    """Issue 29, item 6. Was: temperature 1e-300 made every logit infinite in float32, and every sampled answer the
    last vocabulary id (decoded as empty text, reported as an ordinary unparsable answer). The config refuses
    it (test_every_setting_is_finite_and_in_its_documented_range); the sampler too, for a hand-made config."""
    pytest.importorskip("transformers")
    import torch

    from taravln_local.backends.hf.sampling import row_sampler

    for temperature in (1e-300, 0.001, math.inf, math.nan):
        with pytest.raises(ValueError, match="row sampler: temperature .* is outside"):
            row_sampler(GenerationConfig(temperature=temperature, seed=1), [1])
    scores = torch.tensor([[0.0, 3.0, 1.0, -2.0]])
    picked = row_sampler(GenerationConfig(temperature=0.01, seed=1), [1])(None, scores)
    assert picked.argmax().item() == 1  # the smallest temperature allowed samples the best token, not the last
