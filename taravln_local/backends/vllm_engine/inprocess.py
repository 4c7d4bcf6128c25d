"""The ``vllm`` backend: vLLM's offline engine in-process, routed by stage as ``hf`` routes them.

The translator and the STL builder share one LLM (``llm=``); the navigator uses the VLM (``vlm=``). Each model is
one :class:`~.offline_engine.OfflineEngine` (one ``vllm.LLM``, its own engine process); a name given for both
(``llm == vlm``, one multimodal model) starts one engine that serves every stage. Two different models are two
engines side by side: on a GPU give each its share (``gpu_memory_utilization=0.45``), on a CPU a small KV
cache (``kv_cache_gb=1``, or ``VLLM_CPU_KVCACHE_SPACE=1``). Names resolve as for ``hf``: a model card, a local
folder, a hub id (the local HF cache when offline), or a ``tiny:`` kind -- on vLLM's CPU build the head_dim-32
ones (``tiny:qwen2.5-vl-hd32``, ``tiny:qwen2-hd32``): its CPU attention refuses head_dim 16.

    python -m taravln_local.eval run --dataset demo --output_path out/vllm --model vllm --guided on \\
        --model_args vlm=tiny:qwen2.5-vl-hd32,llm=tiny:qwen2-hd32,max_pixels=57600

    backend = create({"vlm": "qwen2.5-vl-7b-instruct", "llm": "qwen2.5-7b-instruct",
                      "gpu_memory_utilization": "0.45"}, frozenset({"translate", "stl", "decide"}))
    gens = backend.chat(decide_conversations, GenerationConfig(max_new_tokens=32))   # one LLM.generate
    backend.describe()["engine_calls"]

The other keys are :mod:`.engine_options`'s; the location keys (``gpu_memory_utilization``,
``tensor_parallel_size``, ``max_model_len``, ...) stay out of the config hash. GGUF files are for ``hf`` or a
llama.cpp server. Importing this module imports neither vllm nor torch: that happens in ``create``.
"""

from __future__ import annotations

from typing import Any

from taravln_local.backends.base import BackendError, Generation, GenerationConfig
from taravln_local.backends.first_requests import RequestCapture
from taravln_local.backends.hf.loading import ModelSource, is_multimodal, read_config, resolve_source
from taravln_local.backends.hf.weights import one_line
from taravln_local.backends.vllm_engine.engine_options import LOCATION_ARGS, EngineOptions
from taravln_local.backends.vllm_engine.offline_engine import OfflineEngine
from taravln_local.messages import Conversation
from taravln_local.backends.routing import VLM, batch_route, pick_slot, plan_slots, text_slots
from taravln_local.stages import VLM_STAGES

__all__ = ["LOCATION_ARGS", "VllmBackend", "check_args", "create"]


class VllmBackend:
    """Implements ``base.Backend``; ``engines`` maps "llm" / "vlm" to engines (the same object when shared)."""

    name = "vllm"
    needs_language = True

    def __init__(self, engines: dict[str, OfflineEngine], stage_to_engine: dict[str, str], opts: EngineOptions,
                 image_stage_to_engine: dict[str, str] | None = None):
        self.engines = engines
        self.stage_to_engine = stage_to_engine  # the engine of a stage's conversations without an image
        # stages whose conversations come with an image (decide, repair, check; a seeing translate) -> engine
        self.image_stage_to_engine = dict(image_stage_to_engine or {})
        self.opts = opts
        self._closed_description: dict[str, Any] | None = None

    def engine_for(self, stage: str, carries_image: bool | None = None) -> OfflineEngine:
        """The engine answering ``stage`` (``routing.py``, as ``hf``); ``carries_image`` None: the stage's image
        engine when the backend was made to see images for it."""
        slot = pick_slot("vllm", stage, carries_image, self.stage_to_engine, self.image_stage_to_engine)
        if slot not in self.engines:
            raise BackendError(f"vllm: stage {stage!r} was not requested when the backend was created "
                               f"(serving {', '.join(sorted(self.stage_to_engine)) or 'nothing'})")
        return self.engines[slot]

    def chat(self, conversations: list[Conversation], generation: GenerationConfig) -> list[Generation]:
        if not conversations:
            return []
        return self.engine_for(*batch_route("vllm", conversations)).chat(conversations, generation)

    def request_capture(self, stage: str, carries_image: bool | None = None) -> RequestCapture:
        """Where the engine serving ``stage`` keeps a first request (``backends/first_requests.py``)."""
        return self.engine_for(stage, carries_image).request_capture

    def _distinct(self) -> list[OfflineEngine]:
        seen: dict[int, OfflineEngine] = {}
        for engine in self.engines.values():
            seen.setdefault(id(engine), engine)
        return list(seen.values())

    def describe(self) -> dict[str, Any]:
        if self._closed_description is not None:  # results are written after close()
            return dict(self._closed_description)
        import vllm

        opts = self.opts
        return {
            "backend": "vllm",
            "vllm_version": getattr(vllm, "__version__", None),
            "models": {slot: engine.describe() for slot, engine in self.engines.items()},
            "stages": dict(self.stage_to_engine),
            **({"image_stages": dict(self.image_stage_to_engine)}
               if set(self.image_stage_to_engine) - VLM_STAGES else {}),
            "shared_llm_vlm": len(self.engines) == 2 and self.engines["llm"] is self.engines["vlm"],
            "engine_calls": sum(engine.engine_calls for engine in self._distinct()),
            "dtype_arg": opts.dtype,
            "max_pixels": opts.max_pixels,
            "min_pixels": opts.min_pixels,
            "prefix_cache": opts.prefix_cache,
            "trust_remote_code": opts.trust_remote_code,
            "allow_pickle": opts.allow_pickle,
            "location": {key: getattr(opts, key) for key in ("gpu_memory_utilization", "tensor_parallel_size",
                                                              "max_model_len", "kv_cache_gb", "max_num_seqs",
                                                              "enforce_eager")},
            "random_weights": any(engine.src.random_weights for engine in self._distinct()),
        }

    def close(self) -> None:
        if self._closed_description is None and self.engines:
            self._closed_description = self.describe()
        for engine in self._distinct():
            engine.close()
        self.engines = {}


def _source(name: str) -> ModelSource:
    """``hf``'s name resolution, its errors said for this backend; GGUF files are refused."""
    try:
        src = resolve_source(name)
    except BackendError as exc:
        raise BackendError(f"vllm: {str(exc).removeprefix('hf: ')}") from None
    if src.gguf_file:
        raise BackendError(f"vllm: {name!r} is a GGUF file; --model vllm loads safetensors checkpoints "
                           "(use --model hf, or a llama.cpp server through --model openai)")
    return src


def _start(src: ModelSource, opts: EngineOptions, want: str) -> OfflineEngine:
    multimodal = is_multimodal(read_config(src, opts.trust_remote_code))
    if want == "vlm" and not multimodal:
        raise BackendError(f"vllm: vlm={src.name!r} is a text-only model; the navigator needs an "
                           "image-text-to-text model")
    try:
        return OfflineEngine(src, opts, multimodal)
    except (OSError, ValueError, RuntimeError) as exc:  # a missing folder, an unsupported model, an engine that died
        raise BackendError(f"vllm: cannot start {want}={src.name!r} ({src.path}): "
                           f"{one_line(str(exc)) or type(exc).__name__}") from exc


def check_args(args: dict[str, str], generation: object = None) -> None:
    """The engine options of ``--model_args`` checked without vLLM (:mod:`.engine_options`), before a run
    writes anything (``registry.check_args``)."""
    EngineOptions.from_args(dict(args))


def create(args: dict[str, str], stages: frozenset[str],
           vision_stages: frozenset[str] = VLM_STAGES) -> VllmBackend:
    """Build the backend for ``stages`` (a subset of translate / stl / decide / repair / check) from
    ``--model_args``; ``vision_stages``: the stages whose conversations carry an image (``routing.py``)."""
    opts = EngineOptions.from_args(dict(args))
    plan = plan_slots("vllm", args, stages, vision_stages)
    try:  # before the names resolve: a tiny: model is built there, seconds spent to be told vLLM is missing
        import vllm  # noqa: F401  (here, so a missing vLLM is one line before anything loads)
    except ImportError as exc:
        raise BackendError(f"vllm: --model vllm needs vLLM installed ({exc}); on a CPU machine "
                           "bash scripts/install_vllm_cpu.sh builds .venv-vllm") from None
    sources = {slot: _source(args[slot]) for slot, needed in (("llm", plan.need_llm), ("vlm", plan.need_vlm))
               if needed}
    engines: dict[str, OfflineEngine] = {}
    try:
        if "llm" in sources and "vlm" in sources and sources["llm"].key == sources["vlm"].key:
            engines["llm"] = engines["vlm"] = _start(sources["vlm"], opts, "vlm")  # one multimodal model, every role
        else:
            for slot in ("vlm", "llm"):
                if slot in sources:
                    engines[slot] = _start(sources[slot], opts, slot)
    except BaseException:
        for engine in {id(e): e for e in engines.values()}.values():
            engine.close()
        raise
    for stage, slot in sorted(plan.image_slots.items()):
        if not engines[slot].multimodal:  # llm= serves a stage that sees a frame: it must see
            for engine in {id(e): e for e in engines.values()}.values():
                engine.close()
            raise BackendError(f"vllm: {stage} with an image needs an image-text-to-text model, and llm="
                               f"{args['llm']!r} is text-only; give vlm=<model> (it may equal llm=)")
    return VllmBackend(engines, text_slots(stages, VLM in engines), opts, plan.image_slots)
