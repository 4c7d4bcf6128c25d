"""One model on vLLM's offline ``LLM`` engine: a batch of conversations in, one ``generate`` call, answers out.

Why this shape: vLLM schedules a list of prompts itself (continuous batching, paged KV cache, prefix caching),
so the runner's batch goes in whole: one ``LLM.generate`` call per ``chat`` (:attr:`OfflineEngine.engine_calls`
counts them). Prompts are rendered here with the checkpoint's own chat template (the ``hf`` backend's rendering:
the same system turn, the same card quirks) and tokenized without added special tokens, so a template that
writes BOS gets one BOS; frames go in as PIL images (``multi_modal_data``), never as base64, and vLLM's
processor sizes them to the pixel budget (``mm_processor_kwargs``: ``max_pixels`` from ``--model_args``, else a
640x360 frame's, :func:`default_pixel_max`) and expands the image placeholder.

    engine = OfflineEngine(resolve_source("tiny:qwen2.5-vl-hd32"), EngineOptions.from_args({}), multimodal=True)
    [gen] = engine.chat([decide_conversation], GenerationConfig(max_new_tokens=32))
    gen.extra["visual_tokens"], gen.extra["engine_metrics"]["ttft_s"], engine.engine_calls

An answer's ``latency_s`` is the engine's own measure of that request (arrival to last token,
:mod:`.request_metrics`), so the profile calls it ``measured``; ``<think>...</think>`` is stripped from the text
(the raw decode stays in ``extra["raw"]``). A batch vLLM refuses as a whole (a prompt longer than
``max_model_len``) is answered one request at a time, so only the request at fault fails.

Importing this module imports neither vllm nor torch: the engine starts in ``OfflineEngine.__init__``.
"""

from __future__ import annotations

import io
import json
import logging
import time
from pathlib import Path
from typing import Any

from taravln_local.backends.base import Generation, GenerationConfig
from taravln_local.backends.frame_budget import FROM_FRAME, FROM_MODEL_ARGS, default_max_pixels
from taravln_local.backends.first_requests import RequestCapture, request_meta
from taravln_local.backends.hf.loading import ModelSource
from taravln_local.backends.hf.weights import one_line
from taravln_local.backends.vllm_engine.engine_options import EngineOptions
from taravln_local.backends.vllm_engine.request_metrics import request_timings
from taravln_local.backends.vllm_engine.request_params import sampling_params, settings
from taravln_local.data.frame_image import MAX_FRAME_BYTES
from taravln_local.data.safe_files import read_regular
from taravln_local.messages import Conversation, fold_system_turn
from taravln_local.reasoning import strip_think

log = logging.getLogger(__name__)


def _image_processor_configs(folder: str) -> list[dict[str, Any]]:
    """A local folder's image processor settings: ``preprocessor_config.json`` (hub checkpoints), then the
    ``image_processor`` block of its ``processor_config.json`` (as transformers 5 saves one)."""
    out = []
    for name, block in (("preprocessor_config.json", None), ("processor_config.json", "image_processor")):
        try:
            config = json.loads((Path(folder) / name).read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError):
            continue
        config = config.get(block) if block and isinstance(config, dict) else config
        if isinstance(config, dict):
            out.append(config)
    return out


def _count(value: Any) -> int | None:
    return int(value) if isinstance(value, (int, float)) and not isinstance(value, bool) and value > 0 else None


def _pixels(config: dict[str, Any], edge: str, key: str) -> int | None:
    size = config.get("size") if isinstance(config.get("size"), dict) else {}
    return _count(size.get(edge, config.get(key)))


def checkpoint_min_pixels(folder: str) -> int | None:
    """The checkpoint's own ``min_pixels`` (its image processor's ``size.shortest_edge``), or None."""
    for config in _image_processor_configs(folder):
        value = _pixels(config, "shortest_edge", "min_pixels")
        if value is not None:
            return value
    return None


def default_pixel_max(folder: str) -> int | None:
    """The ``max_pixels`` a Qwen-VL-style checkpoint gets when ``--model_args`` gives none: a 640x360 frame's as
    its processor rounds it (:func:`~taravln_local.backends.frame_budget.default_max_pixels`); None for a
    processor that says no pixel budget (patch and merge size, min and max pixels)."""
    for config in _image_processor_configs(folder):
        low, high = _pixels(config, "shortest_edge", "min_pixels"), _pixels(config, "longest_edge", "max_pixels")
        patch, merge = _count(config.get("patch_size")), _count(config.get("merge_size"))
        if None not in (low, high, patch, merge):
            return default_max_pixels(patch * merge, low, high)
    return None


def image_runs(ids: list[int], image_token_id: int | None) -> list[int]:
    """The lengths of the runs of ``image_token_id`` in a prompt: one run per frame, its visual tokens."""
    runs: list[int] = []
    previous = None
    for token in ids:
        if token == image_token_id:
            if previous == image_token_id:
                runs[-1] += 1
            else:
                runs.append(1)
        previous = token
    return runs


class OfflineEngine:
    """One ``vllm.LLM`` for one model (a text LLM, or a VLM that answers image and text conversations)."""

    budget_source: str | None = None  # where max_pixels came from, recorded: model_args, or the 640x360 default

    def __init__(self, src: ModelSource, opts: EngineOptions, multimodal: bool):
        import torch
        from vllm import LLM

        self.src, self.opts, self.multimodal = src, opts, multimodal
        self.kind = "vision" if multimodal else "text"
        self.engine_calls = 0
        self.request_capture = RequestCapture()
        kwargs = opts.engine_kwargs(on_gpu=torch.cuda.is_available())
        self.pixel_budget: dict[str, int] = {}
        if multimodal:
            default_max = None if opts.max_pixels is not None else default_pixel_max(src.path)
            self.pixel_budget = opts.pixel_budget(checkpoint_min_pixels(src.path), default_max)
            self.budget_source = (FROM_MODEL_ARGS if opts.max_pixels is not None else
                                  FROM_FRAME if default_max is not None else None)
            kwargs["limit_mm_per_prompt"] = {"image": 1, "video": 0}  # one frame per conversation
            if self.pixel_budget:
                kwargs["mm_processor_kwargs"] = dict(self.pixel_budget)
        t0 = time.perf_counter()
        self.llm: Any = LLM(model=src.path, tokenizer=src.path, **kwargs)
        self.load_s = time.perf_counter() - t0
        self.tokenizer = self.llm.get_tokenizer()
        config = self.llm.model_config
        self.image_token_id = getattr(config.hf_config, "image_token_id", None)
        self.defaults = dict(config.get_diff_sampling_param() or {})  # the checkpoint's generation_config.json
        self.dtype = str(config.dtype).removeprefix("torch.")
        self.max_model_len = int(config.max_model_len)
        log.info("vllm: %s loaded in %.1f s (%s, max_model_len %d)", src.name, self.load_s, self.dtype,
                 self.max_model_len)

    # -- prompts -------------------------------------------------------------------------------------
    def template_kwargs(self) -> dict[str, Any]:
        """Chat-template variables from the model card (``enable_thinking`` for Qwen3), as for ``hf``."""
        value = self.src.quirk("enable_thinking")
        return {} if value is None else {"enable_thinking": bool(value)}

    def messages(self, conv: Conversation) -> list[dict[str, Any]]:
        """The ``hf`` backend's messages: parts for a VLM, plain strings for a text LLM (a card with
        ``system_prompt: avoid`` folds the system text into the user turn)."""
        if self.multimodal:
            return conv.to_hf_messages()
        msgs = conv.to_text_messages()
        return fold_system_turn(msgs) if self.src.quirk("system_prompt") == "avoid" else msgs

    def render(self, conv: Conversation) -> str:
        return self.tokenizer.apply_chat_template(self.messages(conv), tokenize=False, add_generation_prompt=True,
                                                  **self.template_kwargs())

    def prompt(self, conv: Conversation) -> dict[str, Any]:
        """vLLM's prompt for one conversation: token ids (the template holds every special token) and frames."""
        from PIL import Image

        ids = self.tokenizer.encode(self.render(conv), add_special_tokens=False)
        frames = []
        for part in conv.images:
            with Image.open(io.BytesIO(read_regular(Path(part.path), MAX_FRAME_BYTES))) as img:
                frames.append(img.convert("RGB"))
        return {"prompt_token_ids": ids, **({"multi_modal_data": {"image": frames}} if frames else {})}

    # -- answers ---------------------------------------------------------------------------------------
    def repetition_default(self) -> float | None:
        value = self.defaults.get("repetition_penalty")
        return float(value) if isinstance(value, (int, float)) else None

    def chat(self, conversations: list[Conversation], gen: GenerationConfig) -> list[Generation]:
        results: list[Generation | None] = [None] * len(conversations)
        prompts, rows = [], []
        for i, conv in enumerate(conversations):
            try:
                prompts.append(self.prompt(conv))
                rows.append(i)
            except (OSError, ValueError) as exc:  # one unreadable frame fails its conversation, not the batch
                results[i] = Generation(text="", error=f"vllm: cannot read image: {exc}", extra={"visual_tokens": []})
        seeds = [gen.request_seed(conversations[i].meta) if gen.sampled else None for i in rows]
        params = [sampling_params(gen, seed, self.repetition_default()) for seed in seeds]
        t0 = time.perf_counter()
        outputs = self._generate(prompts, params) if prompts else []
        share = (time.perf_counter() - t0) / max(1, len(prompts))
        for row, (i, out) in enumerate(zip(rows, outputs)):
            if isinstance(out, str):  # refused by the engine (too long for max_model_len, ...)
                results[i] = Generation(text="", error=f"vllm: {out}", error_transient=False)
            else:
                results[i] = self._finish(out, gen, seeds[row], share)
                if results[i].error is None:
                    self.request_capture.offer(lambda c=conversations[i], o=out, s=seeds[row]:
                                               self._request_entry(c, o, gen, s))
        for g in results:
            g.extra["batch_size"] = len(conversations)
            if gen.answer_format is not None:
                g.extra["guided"] = True
        return results  # type: ignore[return-value]

    def _generate(self, prompts: list[dict[str, Any]], params: list[Any]) -> list[Any]:
        """One ``LLM.generate`` for the batch; a batch refused as a whole is retried request by request, and a
        request refused alone comes back as its error text."""
        self.engine_calls += 1
        try:
            return self.llm.generate(prompts, params, use_tqdm=False)
        except ValueError as exc:
            if len(prompts) == 1:
                return [one_line(str(exc))]
        out: list[Any] = []
        for prompt, param in zip(prompts, params):
            out.extend(self._generate([prompt], [param]))
        return out

    def _finish(self, out: Any, gen: GenerationConfig, seed: int | None, share: float) -> Generation:
        completion = out.outputs[0]
        raw = completion.text
        timings = request_timings(out.metrics)
        extra: dict[str, Any] = {"raw": raw, "finish_reason": completion.finish_reason,
                                 "visual_tokens": image_runs(list(out.prompt_token_ids), self.image_token_id)
                                 if self.image_token_id is not None else [],
                                 "prefix_cached_tokens": int(out.num_cached_tokens or 0)}
        if seed is not None:
            extra["sample_seed"] = seed
        if timings is not None:
            extra["engine_metrics"] = timings
        else:  # no engine stats: the batch's wall shared out, as hf does
            extra["latency_amortized"] = True
        return Generation(text=strip_think(raw), prompt_tokens=len(out.prompt_token_ids),
                          completion_tokens=len(completion.token_ids),
                          latency_s=timings["e2e_s"] if timings is not None else share, extra=extra)

    def _request_entry(self, conv: Conversation, out: Any, gen: GenerationConfig, seed: int | None) -> dict[str, Any]:
        """The first request as the engine saw it: its token ids with every frame's placeholders expanded."""
        ids = list(out.prompt_token_ids)
        entry = {**request_meta(conv), "form": "tokens", "backend": "vllm", "model": self.src.name,
                 "prompt_tokens": len(ids), "token_ids": ids,
                 "text": self.tokenizer.decode(ids, skip_special_tokens=False),
                 "sampling": settings(gen, seed, self.repetition_default())}
        if self.multimodal:
            entry.update(min_pixels=self.pixel_budget.get("min_pixels"), max_pixels=self.pixel_budget.get("max_pixels"),
                         max_pixels_from=self.budget_source, visual_tokens=image_runs(ids, self.image_token_id))
        return entry

    # -- description -----------------------------------------------------------------------------------
    def describe(self) -> dict[str, Any]:
        return {
            "name": self.src.name,
            "source": self.src.path,
            "card": self.src.card_name(),
            "random_weights": self.src.random_weights,
            "kind": self.kind,
            "dtype": self.dtype,
            "max_model_len": self.max_model_len,
            "load_s": round(self.load_s, 3),
            "engine_calls": self.engine_calls,
            "prefix_caching": self.opts.prefix_cache,
            "chat_template_kwargs": self.template_kwargs(),
            "system_prompt": "in user turn" if self.src.quirk("system_prompt") == "avoid" and not self.multimodal
            else "system turn",
            "generation_defaults": dict(self.defaults),
            **({"max_pixels": self.pixel_budget.get("max_pixels"), "min_pixels": self.pixel_budget.get("min_pixels"),
                "max_pixels_from": self.budget_source} if self.multimodal else {}),
        }

    def close(self) -> None:
        llm, self.llm = getattr(self, "llm", None), None
        if llm is None:
            return
        try:
            llm.llm_engine.engine_core.shutdown()
        except Exception as exc:  # an engine already gone: nothing left to free
            log.debug("vllm: shutting down %s: %s", self.src.name, exc)
