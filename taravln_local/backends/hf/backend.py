"""The ``hf`` backend: transformers models in-process, routed by stage.

The translator and the STL builder share one LLM (``llm=``); the navigator uses the VLM (``vlm=``), and so
does every conversation that carries an image (a translation that sees frame 0'0, ``--translator_vision
first_frame``: its stage is in ``vision_stages``; ``backends/routing.py``).
Only the models for the stages asked for are loaded, and a name given for both (``llm == vlm``, one
multimodal model) is loaded once and serves every stage. Names: a model card, a local folder, a
``.gguf`` file, a hub id (read from the local HF cache when offline), or ``tiny:qwen2.5-vl`` /
``tiny:qwen3-vl`` / ``tiny:qwen2`` (a random-weight model from the testing factory; said so on load).

    backend = create({"llm": "tiny:qwen2", "vlm": "tiny:qwen2.5-vl", "max_pixels": "57600"},
                     frozenset({"translate", "stl", "decide"}))
    gens = backend.chat(decide_conversations, GenerationConfig(max_new_tokens=32))   # one generate()
    backend.describe()["models"]["vlm"]["visual_tokens_640x360"]                     # 66

    python -m taravln_local.eval run --dataset demo --output_path out/hf --model hf \\
        --model_args llm=smollm2-135m-instruct-gguf,vlm=tiny:qwen2.5-vl

Other keys (see ``loading.KNOWN_ARGS``): dtype (auto|bfloat16|float16|float32; auto = bf16 on CUDA,
fp32 on CPU), device_map (auto on CUDA -- cuda:<local_rank> under a launcher -- else cpu), quant
(4bit|8bit, bitsandbytes), attn_implementation, max_pixels, min_pixels, gguf_file (for llm),
trust_remote_code (default false), allow_pickle (default false: only safetensors / GGUF weights load, see
``weights.py``), batch_size (a cap: bigger batches are split into chunks, one generate each),
prefix_cache (on|off, default on: each model prefills its shared system turn once per run, and the
navigator each episode's prompt up to its frame, see ``prefix.py``), prefix_cache_mb (how much of
those per-episode prefixes is kept; default a fifth of the GPU's memory, 2048 on CPU).

Importing this module imports neither torch nor transformers: that happens in ``create``.
"""

from __future__ import annotations

import gc
from typing import Any

from taravln_local.backends.base import BackendError, Generation, GenerationConfig
from taravln_local.backends.first_requests import RequestCapture
from taravln_local.backends.hf.loading import LoadOptions, ModelSource, is_multimodal, read_config, resolve_source
from taravln_local.backends.hf.loading import check_args as check_loading_args
from taravln_local.backends.hf.text import HFModel, TextModel
from taravln_local.backends.hf.vision import VisionModel
from taravln_local.backends.hf.weights import one_line
from taravln_local.backends.image_models import names_a_vlm
from taravln_local.backends.routing import VLM, batch_route, pick_slot, plan_slots, text_slots
from taravln_local.messages import Conversation
from taravln_local.stages import VLM_STAGES

# where the model sits, how many answers per generate(), whether (and how much) prefix is prefilled once
LOCATION_ARGS = ("device_map", "batch_size", "prefix_cache", "prefix_cache_mb")


class HFBackend:
    """Implements ``base.Backend``; ``models`` maps "llm" / "vlm" to loaded models (the same object when shared)."""

    name = "hf"
    needs_language = True

    def __init__(self, models: dict[str, HFModel], stage_to_model: dict[str, str], opts: LoadOptions,
                 image_stage_to_model: dict[str, str] | None = None):
        self.models = models
        self.stage_to_model = stage_to_model  # the model of a stage's conversations without an image
        # stages that also come with an image (decide; translate with --translator_vision) -> their model
        self.image_stage_to_model = dict(image_stage_to_model or {})
        self.opts = opts
        self._closed_description: dict[str, Any] | None = None

    def model_for(self, stage: str, carries_image: bool | None = None) -> HFModel:
        """The model that answers ``stage`` (``routing.py``); ``carries_image`` None: the stage's image model
        when the backend was made to see images for it, else its text model."""
        return self.models[pick_slot("hf", stage, carries_image, self.stage_to_model, self.image_stage_to_model)]

    def chat(self, conversations: list[Conversation], generation: GenerationConfig) -> list[Generation]:
        if not conversations:
            return []
        return self.model_for(*batch_route("hf", conversations)).chat(conversations, generation)

    def request_capture(self, stage: str, carries_image: bool | None = None) -> RequestCapture:
        """Where the model serving ``stage`` keeps a first request (``backends/first_requests.py``)."""
        return self.model_for(stage, carries_image).request_capture

    def describe(self) -> dict[str, Any]:
        if self._closed_description is not None:  # results are often written after close()
            return dict(self._closed_description)
        opts = self.opts
        models = {slot: m.describe() for slot, m in self.models.items()}
        vision = next((d for d in models.values() if "max_pixels" in d), {})
        return {
            "backend": "hf",
            "models": models,
            "stages": dict(self.stage_to_model),
            **({"image_stages": dict(self.image_stage_to_model)} if self._sees_beyond_decide() else {}),
            "shared_llm_vlm": len(self.models) == 2 and self.models["llm"] is self.models["vlm"],
            "dtype": opts.resolved_dtype,
            "dtype_arg": opts.dtype,
            "quant": opts.quant,
            "device_map": opts.device_map,
            "attn_implementation": opts.attn_implementation,
            "max_pixels": vision.get("max_pixels"),
            "min_pixels": vision.get("min_pixels"),
            **({"max_pixels_from": vision["max_pixels_from"]} if vision.get("max_pixels_from") else {}),
            "batch_size": opts.batch_size,
            "prefix_cache": opts.prefix_cache,
            "prefix_cache_mb": opts.prefix_cache_mb,
            "trust_remote_code": opts.trust_remote_code,
            "allow_pickle": opts.allow_pickle,
            "random_weights": any(d["random_weights"] for d in models.values()),
        }

    def _sees_beyond_decide(self) -> bool:
        """Whether a stage besides the VLM stages sees images (described only then: old descriptions stay)."""
        return bool(set(self.image_stage_to_model) - VLM_STAGES)

    def close(self) -> None:
        if self._closed_description is None:
            self._closed_description = self.describe()
        seen = set()
        for m in self.models.values():
            if id(m) not in seen:
                seen.add(id(m))
                m.close()
        self.models = {}
        gc.collect()
        try:
            import torch

            if torch.cuda.is_available():
                torch.cuda.empty_cache()
        except ImportError:  # pragma: no cover - torch was imported by create()
            pass


def _load(src: ModelSource, opts: LoadOptions, want: str) -> HFModel:
    """A TextModel or VisionModel for ``src``; ``want`` ("llm" / "vlm") only decides the error messages."""
    config = read_config(src, opts.trust_remote_code)
    try:
        if is_multimodal(config):
            return VisionModel(src, opts, config)
        if want == "vlm":
            raise BackendError(f"hf: vlm={src.name!r} is a text-only model ({config.get('model_type')}); "
                               "the navigator needs an image-text-to-text model")
        return TextModel(src, opts)
    except BackendError:
        raise
    except (OSError, ValueError, ImportError) as exc:  # offline cache misses, bad folders, missing extras
        raise BackendError(f"hf: cannot load {want}={src.name!r} ({src.path}): {one_line(str(exc))}") from exc


def create(args: dict[str, str], stages: frozenset[str], vision_stages: frozenset[str] = VLM_STAGES) -> HFBackend:
    """Build the backend for ``stages`` (a subset of translate / stl / decide / repair / check) from
    ``--model_args``; ``vision_stages``: the stages whose conversations carry an image (``routing.py``)."""
    opts = LoadOptions.from_args(dict(args))
    plan = plan_slots("hf", args, stages, vision_stages)
    if args.get("gguf_file") and not args.get("llm"):
        raise BackendError("hf: gguf_file= applies to llm=, which is missing")
    sources = {}
    if plan.need_llm:
        sources["llm"] = resolve_source(args["llm"], args.get("gguf_file") or None)
    if plan.need_vlm:
        sources["vlm"] = resolve_source(args["vlm"])
    models: dict[str, HFModel] = {}
    if "llm" in sources and "vlm" in sources and sources["llm"].key == sources["vlm"].key:
        models["llm"] = models["vlm"] = _load(sources["vlm"], opts, "vlm")  # one multimodal model, every role
    else:
        for slot, src in sources.items():
            models[slot] = _load(src, opts, slot)
    for stage, slot in sorted(plan.image_slots.items()):
        if not isinstance(models[slot], VisionModel):  # llm= serves a stage that sees a frame: it must see
            raise BackendError(f"hf: {stage} with an image needs an image-text-to-text model, and llm="
                               f"{args['llm']!r} is text-only; give vlm=<model> (it may equal llm=)")
    return HFBackend(models, text_slots(stages, VLM in models), opts, plan.image_slots)


def check_args(args: dict[str, str], generation: object = None) -> None:
    """The loading options of ``--model_args`` checked without torch, before a run writes anything
    (``registry.check_args``); the models themselves are checked when they load."""
    check_loading_args(args)


def sees_images(args: dict[str, str]) -> bool:
    """Whether these model_args see images in the language stages: a ``vlm=``, or an ``llm=`` that names an
    image-text-to-text model (``image_models.py``; decided without loading it)."""
    return bool(args.get("vlm")) or names_a_vlm(args.get("llm"))
