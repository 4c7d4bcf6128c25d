"""Sampling settings per role (issue 20, items 1 and 2): how they are given, resolved, hashed and written, and
what every backend does with them -- the values the ``authors`` preset sends, per-row seeds in ``hf``, a derived
per-request seed for servers, and an answer cache that never serves a sampled answer for a greedy request."""

from __future__ import annotations

import dataclasses

import pytest

from chat_server import ChatServer
from taravln_local.backends.answer_cache import conversation_key
from taravln_local.backends.base import BackendError, GenerationConfig
from taravln_local.backends.openai_chat import create as create_openai
from taravln_local.config import RunConfig
from taravln_local.config_fields import merge_layers
from taravln_local.errors import UsageError
from taravln_local.identity import config_hash
from taravln_local.messages import Conversation, ImagePart, TextPart
from taravln_local.runner.wiring import generation_configs
from taravln_local.sample_seeds import request_seed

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
    ("temperature=-1", "temperature must be >= 0"), ("temperature=0.7,top_p=1.5", "top_p must be in"),
    ("preset=hot", "preset must be one of greedy, card, authors"), ("temperature=warm", "must be a number"),
])
def test_a_bad_sampling_setting_is_one_line(given, message):
    with pytest.raises(UsageError, match=message):
        cfg(gen_kwargs=given)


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
