"""``--model vllm`` without vLLM: its model_args, its hash, its sampling settings and its timings, all readable in
``.venv`` (vLLM itself is in ``.venv-vllm``; the engine runs are tests/test_vllm_inprocess.py).

Why these matter: a typo in a model_arg must cost no 30 s engine start; a bigger GPU share or a longer context
must resume the same run (location args out of the hash); greedy must stay greedy and a sampled request must
carry its own seed; the profile's engine timings must be the engine's per request, and absent for backends that
have none (the hf and openai profiles stay as they were).
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
from PIL import Image

from helpers import run_cli
from taravln_local.answer_grammar import ANSWER_FORMATS
from taravln_local.backends.base import BackendError, Generation, GenerationConfig
from taravln_local.backends.first_requests import RequestCapture
from taravln_local.backends.hf.loading import ModelSource
from taravln_local.backends.vllm_engine import offline_engine
from taravln_local.backends.registry import location_args
from taravln_local.backends.vllm_engine.engine_options import EngineOptions
from taravln_local.backends.vllm_engine.offline_engine import checkpoint_min_pixels, image_runs
from taravln_local.backends.vllm_engine.request_metrics import request_timings
from taravln_local.backends.vllm_engine.request_params import settings
from taravln_local.config.run_config import RunConfig
from taravln_local.config.identity import config_diff, config_hash
from taravln_local.messages import Conversation, ImagePart, TextPart
from taravln_local.profiling import Profiler
from taravln_local.runner.backend_pair import BackendRequest
from taravln_local.sweep.models import pool_key

ROOT = Path(__file__).resolve().parent.parent
EXTRA = {"dataset_path": "/data/A2A", "prompt_hashes": {"navigator_system": "abc"}}
MODELS = "vlm=tiny:qwen2.5-vl-hd32,llm=tiny:qwen2-hd32"


def cfg(model_args: str) -> dict:
    return RunConfig(dataset="/data/A2A", output_path="out", model="vllm", model_args=model_args).to_dict()


def test_where_the_engine_runs_stays_out_of_the_hash_and_the_pool_key():
    assert set(location_args("vllm")) == {"gpu_memory_utilization", "tensor_parallel_size", "max_model_len",
                                          "kv_cache_gb", "max_num_seqs", "enforce_eager", "prefix_cache"}
    base = cfg(MODELS)
    moved = cfg(f"{MODELS},gpu_memory_utilization=0.45,tensor_parallel_size=2,max_model_len=8192,kv_cache_gb=1,"
                "enforce_eager=off,max_num_seqs=64,prefix_cache=off")
    assert config_hash(moved, EXTRA) == config_hash(base, EXTRA) and config_diff(base, moved) == []
    request = lambda args: BackendRequest("vllm", dict(a.split("=") for a in args.split(",")), frozenset({"decide"}))
    assert pool_key(request(moved["model_args"])) == pool_key(request(MODELS))  # a sweep shares the engine
    for change, named in ((f"{MODELS},dtype=bfloat16", "model_args.dtype"),
                          (f"{MODELS},max_pixels=57600", "model_args.max_pixels"),
                          ("vlm=tiny:qwen2.5-vl-hd32,llm=tiny:qwen2.5-vl-hd32", "model_args.llm")):
        assert config_hash(cfg(change), EXTRA) != config_hash(base, EXTRA)
        assert config_diff(base, cfg(change)) == [named]
    # the same model_args under hf hash otherwise: a backend is part of a run's identity
    hf = RunConfig(dataset="/data/A2A", output_path="out", model="hf", model_args=MODELS).to_dict()
    assert config_hash(hf, EXTRA) != config_hash(base, EXTRA)


@pytest.mark.parametrize("args, message", [
    ({"kv_cache": "1"}, "vllm: unknown model_args ['kv_cache']"),
    ({"dtype": "fp8"}, "vllm: dtype='fp8'; choose one of auto, bfloat16, float16, float32"),
    ({"gpu_memory_utilization": "1.5"}, "vllm: gpu_memory_utilization must be in (0, 1], got 1.5"),
    ({"max_model_len": "4k"}, "vllm: max_model_len='4k' is not an integer"),
    ({"tensor_parallel_size": "0"}, "vllm: tensor_parallel_size must be an integer in [1, 1024], got 0"),
    # issue 29, item 13: NaN, infinity and a 20-digit integer passed this check, then failed in vllm.LLM()
    ({"gpu_memory_utilization": "nan"}, "vllm: gpu_memory_utilization must be in (0, 1], got nan"),
    ({"kv_cache_gb": "inf"}, "vllm: kv_cache_gb must be in (0, 65536], got inf"),
    ({"kv_cache_gb": "1e999"}, "vllm: kv_cache_gb must be in (0, 65536], got 1e999"),
    ({"max_num_seqs": "9" * 20}, "vllm: max_num_seqs must be an integer in [1, 1048576], got 99999999999999999999"),
    ({"max_model_len": "1" * 5000}, "vllm: max_model_len must be an integer in [1, 2147483647], got '1111"),
    ({"max_pixels": "-inf"}, "vllm: max_pixels='-inf' is not an integer"),
    ({"enforce_eager": "maybe"}, "vllm: enforce_eager='maybe' is not on/off"),
    ({"max_pixels": "1000", "min_pixels": "2000"}, "vllm: min_pixels=2000 is above max_pixels=1000"),
])
def test_a_bad_model_arg_is_one_line_before_anything_loads(args, message):
    with pytest.raises(BackendError) as err:
        EngineOptions.from_args(args)
    assert str(err.value).startswith(message)


def test_engine_kwargs_follow_the_model_args(monkeypatch):
    opts = EngineOptions.from_args({"vlm": "x", "dtype": "bfloat16", "kv_cache_gb": "1.5", "max_model_len": "4096",
                                    "gpu_memory_utilization": "0.45"})
    assert opts.engine_kwargs(on_gpu=False) == {
        "dtype": "bfloat16", "trust_remote_code": False, "enable_prefix_caching": True, "enforce_eager": True,
        "disable_log_stats": False, "load_format": "safetensors", "gpu_memory_utilization": 0.45,
        "max_model_len": 4096, "kv_cache_memory_bytes": 3 * 2**29}
    gpu = EngineOptions.from_args({"allow_pickle": "1", "prefix_cache": "off"}).engine_kwargs(on_gpu=True)
    assert gpu["enforce_eager"] is False and "load_format" not in gpu and gpu["enable_prefix_caching"] is False
    # a CPU with no memory setting: a bounded KV cache, not vLLM's 92% of the machine per engine
    monkeypatch.delenv("VLLM_CPU_KVCACHE_SPACE", raising=False)
    assert EngineOptions.from_args({}).engine_kwargs(on_gpu=False)["kv_cache_memory_bytes"] == 2 * 2**30
    assert "kv_cache_memory_bytes" not in gpu
    assert "kv_cache_memory_bytes" not in EngineOptions.from_args({"gpu_memory_utilization": "0.3"}).engine_kwargs(False)
    monkeypatch.setenv("VLLM_CPU_KVCACHE_SPACE", "3")  # vLLM reads it itself
    assert "kv_cache_memory_bytes" not in EngineOptions.from_args({}).engine_kwargs(on_gpu=False)


def test_the_pixel_budget_lowers_the_checkpoints_min_pixels_as_hf_does(tmp_path):
    (tmp_path / "preprocessor_config.json").write_text('{"size": {"shortest_edge": 3136, "longest_edge": 12845056}}')
    assert checkpoint_min_pixels(str(tmp_path)) == 3136 and checkpoint_min_pixels(str(tmp_path / "none")) is None
    saved = tmp_path / "saved"  # transformers 5 writes the image processor into processor_config.json
    saved.mkdir()
    (saved / "processor_config.json").write_text('{"image_processor": {"size": {"shortest_edge": 65536}}}')
    assert checkpoint_min_pixels(str(saved)) == 65536
    assert EngineOptions.from_args({"max_pixels": "57600"}).pixel_budget(3136) == {"max_pixels": 57600}
    assert EngineOptions.from_args({"max_pixels": "2000"}).pixel_budget(3136) == {"max_pixels": 2000, "min_pixels": 2000}
    assert EngineOptions.from_args({}).pixel_budget(3136) == {}


def test_greedy_by_default_a_sampled_request_carries_its_own_seed_and_a_guided_one_its_regex():
    meta = {"stage": "decide", "episode_id": "farm_1", "time": "0'4"}
    greedy = GenerationConfig(max_new_tokens=32, seed=3)
    assert settings(greedy, greedy.request_seed(meta), None) == {"max_tokens": 32, "temperature": 0.0}
    sampled = GenerationConfig(max_new_tokens=32, temperature=0.7, top_p=0.9, seed=3)
    seed = sampled.request_seed(meta)
    assert seed != sampled.request_seed({**meta, "time": "0'5"})  # per request, not per batch
    assert settings(sampled, seed, 1.05) == {"max_tokens": 32, "temperature": 0.7, "top_p": 0.9, "top_k": 0,
                                             "seed": seed, "repetition_penalty": 1.05}
    guided = GenerationConfig(max_new_tokens=32, repetition_penalty=1.2, answer_format=ANSWER_FORMATS["stl"])
    assert settings(guided, None, 1.05) == {"max_tokens": 32, "temperature": 0.0, "repetition_penalty": 1.2,
                                            "structured_outputs": {"regex": ANSWER_FORMATS["stl"].regex()}}


def test_the_engines_timestamps_become_ttft_tpot_and_queue_time():
    stats = SimpleNamespace(num_generation_tokens=5, queued_ts=10.0, scheduled_ts=10.5, first_token_ts=11.0,
                            last_token_ts=11.8, first_token_latency=1.25)
    assert request_timings(stats) == pytest.approx({"ttft_s": 1.25, "tpot_s": 0.2, "queue_s": 0.5, "e2e_s": 2.05})
    one = SimpleNamespace(num_generation_tokens=1, queued_ts=1.0, scheduled_ts=1.0, first_token_ts=2.0,
                          last_token_ts=2.0, first_token_latency=1.0)
    assert request_timings(one)["tpot_s"] is None
    assert request_timings(None) is None  # an engine that kept no stats


def test_visual_tokens_are_the_runs_of_the_image_token():
    assert image_runs([1, 9, 9, 9, 2, 9, 9, 3], 9) == [3, 2] and image_runs([1, 2], 9) == []


def test_the_profile_pools_engine_timings_only_where_a_backend_reports_them():
    prof = Profiler()
    timed = [Generation("a", 10, 4, latency_s=0.5, extra={"engine_metrics": {"ttft_s": 0.1, "tpot_s": 0.02,
                                                                             "queue_s": 0.0, "e2e_s": 0.5}}),
             Generation("b", 10, 1, latency_s=0.3, extra={"engine_metrics": {"ttft_s": 0.3, "tpot_s": None,
                                                                             "queue_s": 0.2, "e2e_s": 0.3}})]
    with prof.batch("decide") as rec:
        rec.add(timed)
    with prof.batch("stl") as rec:
        rec.add([Generation("c", 5, 5, extra={"latency_amortized": True})])
    summary = prof.summary()
    engine = summary["decide"]["engine_metrics"]
    assert engine["requests"] == 2 and summary["decide"]["latency_kind"] == "measured"
    assert engine["ttft_s"]["p50"] == pytest.approx(0.2) and engine["tpot_s"]["total"] == pytest.approx(0.02)
    assert engine["queue_s"]["mean"] == pytest.approx(0.1) and engine["e2e_s"]["total"] == pytest.approx(0.8)
    assert "engine_metrics" not in summary["stl"]  # hf-like answers: the profile keys as before


def test_importing_the_backend_imports_neither_vllm_nor_torch():
    code = ("import sys, taravln_local.backends.vllm_engine.inprocess as m; "
            "from taravln_local.backends.registry import location_args; location_args('vllm'); "
            "print(sorted(k for k in ('vllm', 'torch', 'transformers') if k in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}).stdout
    assert out.strip() == "[]"


@pytest.mark.skipif(importlib.util.find_spec("vllm") is not None, reason="vLLM is installed here")
def test_without_vllm_the_run_stops_with_one_line_and_writes_nothing(tmp_path):
    res = run_cli("run", "--dataset", "demo", "--output_path", tmp_path / "out", "--model", "vllm",
                  "--model_args", MODELS, "--limit", "1", "--bertscore", "off", "--offline", expect=2)
    errors = [line for line in res.err.splitlines() if line.startswith("error:")]
    assert errors == ["error: vllm: --model vllm needs vLLM installed (No module named 'vllm'); on a CPU machine "
                      "bash scripts/install_vllm_cpu.sh builds .venv-vllm"]
    # as for a bad hf model name: the folder holds its lock at most, no run files
    assert [p.name for p in (tmp_path / "out").iterdir()] in ([], [".taravln.lock"])


@pytest.mark.skipif(importlib.util.find_spec("vllm") is not None, reason="vLLM is installed here")
def test_without_vllm_no_model_is_resolved_or_built_first(tmp_path, monkeypatch):
    """Issue 29: the tiny models were built (two RANDOM-WEIGHT warnings) before the missing vLLM was said."""
    from taravln_local.backends.vllm_engine import inprocess

    resolved = []
    monkeypatch.setattr(inprocess, "resolve_source", lambda name: resolved.append(name))
    res = run_cli("run", "--dataset", "demo", "--output_path", tmp_path / "out", "--model", "vllm",
                  "--model_args", MODELS, "--episodes", "farm_1", "--bertscore", "off", "--offline", expect=2)
    assert resolved == [] and "RANDOM-WEIGHT" not in res.err
    assert [line for line in res.err.splitlines() if line.strip()] == [
        "error: vllm: --model vllm needs vLLM installed (No module named 'vllm'); on a CPU machine "
        "bash scripts/install_vllm_cpu.sh builds .venv-vllm"]


# ------------------------------------------------------------------ the engine wrapper, with a stand-in LLM
class FakeTokenizer:
    chat_template = "fake"

    def apply_chat_template(self, messages, tokenize=False, add_generation_prompt=True, **kw):
        return "|".join(str(m["content"]) for m in messages)

    def encode(self, text, add_special_tokens=False):
        assert add_special_tokens is False  # the template wrote every special token
        return [len(part) for part in text.split("|")]

    def decode(self, ids, skip_special_tokens=False):
        return " ".join(map(str, ids))


class FakeLLM:
    """``LLM.generate`` as vLLM answers it: one RequestOutput per prompt, the frame's placeholder expanded."""

    IMAGE = 7

    def __init__(self, refuse_over: int | None = None):
        self.calls: list[int] = []
        self.refuse_over = refuse_over

    def generate(self, prompts, params, use_tqdm=False):
        self.calls.append(len(prompts))
        if self.refuse_over is not None and any(sum(p["prompt_token_ids"]) > self.refuse_over for p in prompts):
            raise ValueError("The decoder prompt (length 9000) is longer than the maximum model length of 4096.")
        outs = []
        for p, sp in zip(prompts, params):
            ids = list(p["prompt_token_ids"]) + [self.IMAGE] * (66 if "multi_modal_data" in p else 0)
            stats = SimpleNamespace(num_generation_tokens=3, queued_ts=1.0, scheduled_ts=1.1, first_token_ts=1.3,
                                    last_token_ts=1.5, first_token_latency=0.4)
            completion = SimpleNamespace(text="<think>x</think><action>[STOP]</action>", finish_reason="stop",
                                         token_ids=[1, 2, 3])
            outs.append(SimpleNamespace(prompt_token_ids=ids, outputs=[completion], metrics=stats, num_cached_tokens=5,
                                        sampling=sp))
        return outs


def fake_engine(monkeypatch, llm: FakeLLM, multimodal: bool = True):
    monkeypatch.setattr(offline_engine, "sampling_params", settings)  # the kwargs dict instead of SamplingParams
    engine = object.__new__(offline_engine.OfflineEngine)  # no vLLM: the wrapper's own logic only
    engine.src, engine.opts, engine.multimodal = ModelSource("tiny:x", "/nowhere"), EngineOptions(), multimodal
    engine.llm, engine.tokenizer, engine.engine_calls = llm, FakeTokenizer(), 0
    engine.image_token_id, engine.defaults, engine.pixel_budget = FakeLLM.IMAGE, {}, {"max_pixels": 57600}
    engine.request_capture = RequestCapture()
    return engine


def _decide(frame: Path, episode: str):
    return Conversation(system="sys", user=[TextPart(f"go {episode}"), ImagePart(frame)],
                        meta={"stage": "decide", "episode_id": episode, "time": "0'0"})


@pytest.fixture
def frame(tmp_path) -> Path:
    Image.new("RGB", (64, 36), (10, 200, 30)).save(tmp_path / "f.jpg")
    return tmp_path / "f.jpg"


def test_a_batch_is_one_generate_with_pil_frames_and_the_engines_facts(monkeypatch, frame, tmp_path):
    llm = FakeLLM()
    engine = fake_engine(monkeypatch, llm)
    engine.request_capture.arm()
    broken = _decide(tmp_path / "missing.jpg", "farm_9")
    gen = GenerationConfig(max_new_tokens=16, temperature=0.5, seed=2, answer_format=ANSWER_FORMATS["decide"])
    out = engine.chat([_decide(frame, "farm_1"), broken, _decide(frame, "farm_2")], gen)
    assert llm.calls == [2] and engine.engine_calls == 1  # the readable two, in one call
    assert out[1].error.startswith("vllm: cannot read image") and out[1].extra["batch_size"] == 3
    first = out[0]
    assert first.text == "<action>[STOP]</action>" and first.extra["raw"].startswith("<think>")
    assert first.extra["visual_tokens"] == [66] and first.extra["prefix_cached_tokens"] == 5
    assert first.extra["sample_seed"] == gen.request_seed(_decide(frame, "farm_1").meta) != out[2].extra["sample_seed"]
    assert first.latency_s == pytest.approx(0.6) and "latency_amortized" not in first.extra  # the engine's e2e
    assert first.extra["engine_metrics"]["queue_s"] == pytest.approx(0.1) and first.extra["guided"] is True
    assert first.prompt_tokens == 2 + 66 and first.completion_tokens == 3  # system + user turn, the frame expanded
    entry = engine.request_capture.take()
    assert entry["backend"] == "vllm" and entry["visual_tokens"] == [66] and entry["max_pixels"] == 57600
    assert len(entry["token_ids"]) == entry["prompt_tokens"] == first.prompt_tokens
    assert entry["token_ids"][-66:] == [FakeLLM.IMAGE] * 66 and entry["sampling"]["seed"] == first.extra["sample_seed"]


def test_a_batch_the_engine_refuses_is_answered_request_by_request(monkeypatch):
    llm = FakeLLM(refuse_over=500)
    engine = fake_engine(monkeypatch, llm, multimodal=False)
    short = Conversation(system="s", user="go", meta={"stage": "stl", "episode_id": "a"})
    long = Conversation(system="s", user="x" * 600, meta={"stage": "stl", "episode_id": "b"})
    out = engine.chat([short, long], GenerationConfig(max_new_tokens=8))
    assert llm.calls == [2, 1, 1] and engine.engine_calls == 3
    assert out[0].error is None and out[0].extra["visual_tokens"] == [] and "sample_seed" not in out[0].extra
    assert out[1].error.startswith("vllm: The decoder prompt (length 9000) is longer") and not out[1].error_transient


def test_with_no_max_pixels_the_engine_gets_a_640x360_frames_budget(tmp_path):
    """Issue 29 (Also): the vLLM processor gets a dataset frame's pixel budget, as hf does; model_args wins."""
    from taravln_local.backends.vllm_engine.offline_engine import default_pixel_max

    hub = tmp_path / "hub"  # a hub checkpoint's preprocessor_config.json (Qwen2.5-VL's keys)
    hub.mkdir()
    (hub / "preprocessor_config.json").write_text(
        '{"min_pixels": 3136, "max_pixels": 12845056, "patch_size": 14, "merge_size": 2}')
    saved = tmp_path / "saved"  # transformers 5's processor_config.json (Qwen3-VL's sizes)
    saved.mkdir()
    (saved / "processor_config.json").write_text('{"image_processor": {"size": {"shortest_edge": 65536, '
                                                 '"longest_edge": 16777216}, "patch_size": 16, "merge_size": 2}}')
    assert default_pixel_max(str(hub)) == 364 * 644 and default_pixel_max(str(saved)) == 352 * 640
    assert default_pixel_max(str(tmp_path / "none")) is None  # no budget the processor says: its own, as before
    assert EngineOptions.from_args({}).pixel_budget(3136, 234416) == {"max_pixels": 234416}
    assert EngineOptions.from_args({"max_pixels": "57600"}).pixel_budget(3136, 234416) == {"max_pixels": 57600}
