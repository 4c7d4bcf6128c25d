"""An image-text-to-text model in-process (the navigator's ``decide`` role; text roles too when llm == vlm).

Frames are sized once, the way Qwen's own pipeline sizes them: ``qwen_vl_utils.fetch_image`` resizes
each frame to multiples of patch x merge within ``[min_pixels, max_pixels]`` and the image processor is
told not to resize again (without qwen-vl-utils the processor does the one resize, with the same budget).
The budget's ``min_pixels`` is the checkpoint's own (``preprocessor_config.json``); its ``max_pixels``, unless
``--model_args`` gives one, is a 640x360 frame's as this processor rounds it (:mod:`~taravln_local.backends.
frame_budget`: dataset frames untouched, a 4096 x 4096 frame 476 x 476, not 16,384 tokens); a ``max_pixels``
below the checkpoint's ``min_pixels`` lowers ``min_pixels`` with it. Both guard against the same trap: a second
resize with a large default ``min_pixels`` silently scales a downscaled frame back up.

    vm = VisionModel(resolve_source("tiny:qwen2.5-vl"), LoadOptions.from_args({"max_pixels": "57600"}), cfg)
    [gen] = vm.chat([decide_conversation], GenerationConfig(max_new_tokens=32))
    gen.extra["visual_tokens"]     # [66] for one 640x360 frame (299 at the default budget)

Per frame, visual tokens = (H / (patch * merge)) * (W / (patch * merge)) after resizing: 640x360 ->
644x364 on Qwen2.5-VL (patch 14) = 13 * 23 = 299; 640x352 on Qwen3-VL (patch 16) = 11 * 20 = 220.
"""

from __future__ import annotations

import io
import os
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from taravln_local.backends.base import BackendError
from taravln_local.backends.frame_budget import FROM_FRAME, FROM_MODEL_ARGS, default_max_pixels, rounded_size
from taravln_local.backends.hf.loading import LoadOptions, ModelSource, load_processor, model_kwargs
from taravln_local.backends.hf.prefix import PrefixCache, ReusePlan
from taravln_local.backends.hf.text import HFModel
from taravln_local.backends.hf.weights import load_weights
from taravln_local.data.frame_image import MAX_FRAME_BYTES
from taravln_local.data.safe_files import read_regular
from taravln_local.messages import Conversation

if TYPE_CHECKING:  # annotations only: torch and transformers load when a model does
    from concurrent.futures import ThreadPoolExecutor

    import torch
    from PIL import Image
    from transformers import BatchEncoding, PreTrainedModel


def _size_value(size: Any, key: str) -> int | None:
    if size is None:
        return None
    value = size.get(key) if hasattr(size, "get") else getattr(size, key, None)
    return int(value) if value is not None else None


def pixel_budget(image_processor: Any, opts: LoadOptions) -> tuple[int, int] | None:
    """(min_pixels, max_pixels) for a Qwen-VL-style processor (pixel-count ``size``), else None."""
    size = getattr(image_processor, "size", None)
    default_min, default_max = _size_value(size, "shortest_edge"), _size_value(size, "longest_edge")
    if not hasattr(image_processor, "merge_size") or default_max is None or default_min is None:
        if opts.max_pixels or opts.min_pixels:
            raise BackendError(f"hf: max_pixels/min_pixels need a Qwen-VL-style image processor, "
                               f"not {type(image_processor).__name__}")
        return None
    if opts.max_pixels:
        max_pixels = opts.max_pixels
    else:  # a dataset frame's budget, not the checkpoint's 16,384 tokens (frame_budget)
        factor = int(getattr(image_processor, "patch_size", 14) or 14) * int(image_processor.merge_size or 1)
        max_pixels = default_max_pixels(factor, default_min, default_max, opts.min_pixels)
    min_pixels = opts.min_pixels if opts.min_pixels is not None else default_min
    return min(min_pixels, max_pixels), max_pixels


def budget_source(budget: tuple[int, int] | None, opts: LoadOptions) -> str | None:
    """Where ``max_pixels`` came from, for the record: ``model_args``, or the default of :mod:`.frame_budget`."""
    if budget is None:
        return None
    return FROM_MODEL_ARGS if opts.max_pixels else FROM_FRAME


def visual_tokens_for(height: int, width: int, factor: int, budget: tuple[int, int]) -> int:
    """Visual tokens of one ``height x width`` frame under ``budget`` (qwen-vl-utils' smart_resize rule, as
    :func:`~taravln_local.backends.frame_budget.rounded_size` computes it without that optional package)."""
    h, w = rounded_size(height, width, factor, budget[0], budget[1])
    return (h // factor) * (w // factor)


def _rope_positions(model: PreTrainedModel, ids: torch.Tensor, **candidates: Any) -> torch.Tensor | None:
    """The model's own ``get_rope_index`` positions for ``ids`` (Qwen-VL's 3D ones), given whichever of
    ``candidates`` its signature takes; None for models that number positions themselves."""
    import inspect

    rope_index = getattr(getattr(model, "model", None), "get_rope_index", None)
    if rope_index is None:
        return None
    accepted = inspect.signature(rope_index).parameters
    return rope_index(ids, **{k: v for k, v in candidates.items() if k in accepted and v is not None})[0]


def frame_start(model: PreTrainedModel, row: list[int], image_token_id: int | None = None) -> int | None:
    """Where a prompt's first frame starts (its vision-start token, else its first image token); None: no frame."""
    start = getattr(model.config, "vision_start_token_id", None)
    marker = start if start is not None else image_token_id
    return row.index(marker) if marker is not None and marker in row else None


def mrope_text_positions(model: PreTrainedModel, ids: torch.Tensor) -> torch.Tensor | None:
    """Positions for text-only rows ``ids`` (a row prefix being built)."""
    import torch

    return _rope_positions(model, ids, attention_mask=torch.ones_like(ids), mm_token_type_ids=torch.zeros_like(ids))


def mrope_reuse_inputs(model: PreTrainedModel, inputs: BatchEncoding, plan: ReusePlan) -> dict[str, Any]:
    """The frames, and for Qwen-VL the multimodal rotary positions of the whole reused layout (prefix,
    padding, suffix with the image): generate then continues them itself."""
    out = {k: inputs[k] for k in ("pixel_values", "image_grid_thw") if k in inputs}
    if "mm_token_type_ids" in inputs:
        out["mm_token_type_ids"] = (plan.input_ids == model.config.image_token_id).to(inputs["mm_token_type_ids"].dtype)
    positions = _rope_positions(model, plan.input_ids, image_grid_thw=out.get("image_grid_thw"),
                                attention_mask=plan.attention_mask, mm_token_type_ids=out.get("mm_token_type_ids"))
    if positions is not None:
        out["position_ids"] = positions
    return out


class VisionModel(HFModel):
    """``AutoModelForImageTextToText`` + its processor; answers image and text-only conversations."""

    kind = "vision"

    def __init__(self, src: ModelSource, opts: LoadOptions, config: dict[str, Any]):
        super().__init__(src, opts)
        from transformers import AutoModelForImageTextToText

        t0 = time.perf_counter()
        self.processor = load_processor(src, opts, config)
        self.tokenizer = self.processor.tokenizer
        self.model = load_weights(AutoModelForImageTextToText, src, model_kwargs(opts, src),
                                  opts.allow_pickle).eval()
        self.load_s = time.perf_counter() - t0
        # the text system turn, and each episode's prompt up to its frame
        self.prefix_cache = PrefixCache(self.model, enabled=opts.prefix_cache, row_budget_mb=opts.prefix_cache_mb)
        ip = self.processor.image_processor
        self.patch_size = int(getattr(ip, "patch_size", 14) or 14)
        self.merge_size = int(getattr(ip, "merge_size", 1) or 1)
        self.budget = pixel_budget(ip, opts)
        self.budget_source = budget_source(self.budget, opts)  # recorded: model_args, or the 640x360 default
        self.image_token_id = getattr(self.processor, "image_token_id", None)
        self.fetch_image = None
        self._pool: ThreadPoolExecutor | None = None  # threads that read a batch's frames (built on first use)
        if self.budget is not None:
            try:
                from qwen_vl_utils import fetch_image

                self.fetch_image = fetch_image
            except Exception:  # no qwen-vl-utils / torchvision: the processor resizes, with the same budget
                pass

    def input_dtype(self):
        return self.model.dtype  # pixel values in the model's dtype (bf16 on CUDA), as HF's examples do

    # -- frames -----------------------------------------------------------------------------------------
    def load_image(self, path: Path):
        """The frame, already resized to the pixel budget when qwen-vl-utils is available (read as a regular
        file of bounded size: a frame swapped for a FIFO after the runner's check cannot block)."""
        from PIL import Image

        with Image.open(io.BytesIO(read_regular(Path(path), MAX_FRAME_BYTES))) as img:
            if self.fetch_image is not None:
                ele = {"image": img, "min_pixels": self.budget[0], "max_pixels": self.budget[1]}
                return self.fetch_image(ele, image_patch_size=self.patch_size)
            return img.convert("RGB")

    def _frames_of(self, conv: Conversation) -> list[Image.Image] | Exception:
        try:
            return [self.load_image(part.path) for part in conv.images]
        except (OSError, ValueError) as exc:
            return exc

    def _load_frames(self, conversations: list[Conversation]) -> list[list[Image.Image] | Exception]:
        """Each conversation's frames, or the error that made one unreadable. A batch's frames are decoded
        and resized on several threads (PIL releases the GIL): 3-4 ms per 640x360 frame on one core."""
        if len(conversations) < 2:
            return [self._frames_of(c) for c in conversations]
        if self._pool is None:
            from concurrent.futures import ThreadPoolExecutor

            self._pool = ThreadPoolExecutor(max_workers=min(8, os.cpu_count() or 1), thread_name_prefix="frames")
        return list(self._pool.map(self._frames_of, conversations))

    def close(self) -> None:
        pool, self._pool = getattr(self, "_pool", None), None
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)
        super().close()

    def images_kwargs(self) -> dict[str, Any]:
        """What the image processor is told: never resize a frame that fetch_image sized already.

        Resizing twice is the trap: the downscaled frame (floored to multiples of patch x merge) has fewer
        pixels than max_pixels, and a second smart_resize with min_pixels near max_pixels scales it back up
        (Qwen3-VL at max_pixels=57600: 50 tokens become 66).
        """
        if self.budget is None:
            return {}
        if self.fetch_image is not None:
            return {"do_resize": False}
        return {"size": {"shortest_edge": self.budget[0], "longest_edge": self.budget[1]}}

    # -- prefix reuse: the system turn is text and comes before the frame -------------------------------
    def render(self, conv: Conversation) -> str:
        return self.processor.apply_chat_template(conv.to_hf_messages(), tokenize=False, add_generation_prompt=True,
                                                  **self.template_kwargs())

    def select_rows(self, inputs: BatchEncoding, rows: list[int]) -> BatchEncoding:
        """Rows of the batch with their own frames: pixel rows are grouped per image by its grid."""
        out = super().select_rows(inputs, rows)
        if "pixel_values" in inputs and "image_grid_thw" in inputs:
            grid = inputs["image_grid_thw"]
            per_image = grid.prod(dim=-1).tolist()
            if len(per_image) != inputs["input_ids"].shape[0]:
                raise ValueError("not one frame per conversation")
            starts = [sum(per_image[:i]) for i in range(len(per_image))]
            out["pixel_values"] = __import__("torch").cat(
                [inputs["pixel_values"][starts[i]:starts[i] + per_image[i]] for i in rows])
            out["image_grid_thw"] = grid[rows]
        return out

    def row_prefix_end(self, row: list[int]) -> int | None:
        """A navigator prompt is cached up to its frame: the system turn and the episode's subtask list,
        which the next steps repeat until a subtask changes state."""
        return frame_start(self.model, row, self.image_token_id)

    def text_positions(self, ids: torch.Tensor) -> torch.Tensor | None:
        return mrope_text_positions(self.model, ids)

    def reuse_inputs(self, inputs: Any, plan: Any) -> dict[str, Any]:
        return mrope_reuse_inputs(self.model, inputs, plan)

    # -- batch encoding -------------------------------------------------------------------------------
    def encode(self, conversations: list[Conversation]) -> tuple[Any, list[dict[str, Any]]]:
        texts, images, extras, counts = [], [], [], []
        for conv, frames in zip(conversations, self._load_frames(conversations)):
            if isinstance(frames, Exception):  # one unreadable frame fails its conversation, not the batch
                extras.append({"error": f"hf: cannot read image: {frames}", "visual_tokens": []})
                continue
            texts.append(self.processor.apply_chat_template(
                conv.to_hf_messages(), tokenize=False, add_generation_prompt=True, **self.template_kwargs()))
            images.extend(frames)
            counts.append(len(frames))
            extras.append({})
        if not texts:
            return None, extras
        kwargs: dict[str, Any] = {}
        if images:
            kwargs["images"] = images
            if self.images_kwargs():
                kwargs["images_kwargs"] = self.images_kwargs()
        bos = self.tokenizer.bos_token
        if bos and texts[0].startswith(bos):  # the template wrote BOS already (as apply_chat_template does)
            kwargs["add_special_tokens"] = False
        inputs = self.processor(text=texts, padding=True, return_tensors="pt", **kwargs)
        per_image = self._visual_tokens(inputs, counts)
        ok = iter(per_image)
        for e in extras:
            if "error" not in e:
                e["visual_tokens"] = next(ok)
        return inputs, extras

    def _visual_tokens(self, inputs: BatchEncoding, counts: list[int]) -> list[list[int]]:
        """Visual tokens per image, grouped by conversation."""
        if "image_grid_thw" in inputs:
            flat = (inputs["image_grid_thw"].prod(dim=-1) // (self.merge_size ** 2)).tolist()
        elif self.image_token_id is not None:  # other families: count placeholder tokens per row
            rows = (inputs["input_ids"] == self.image_token_id).sum(dim=1).tolist()
            return [[int(r)] if n else [] for r, n in zip(rows, counts)]
        else:
            flat = []
        grouped, k = [], 0
        for n in counts:
            grouped.append([int(v) for v in flat[k:k + n]])
            k += n
        return grouped

    def request_facts(self, extra: dict[str, Any]) -> dict[str, Any]:
        """The effective pixel budget (None: the processor's own) and this request's visual tokens per frame."""
        factor = self.patch_size * self.merge_size
        return {"min_pixels": self.budget[0] if self.budget else None,
                "max_pixels": self.budget[1] if self.budget else None,
                "max_pixels_from": self.budget_source,
                "visual_tokens": list(extra.get("visual_tokens") or []),
                "visual_tokens_640x360": visual_tokens_for(360, 640, factor, self.budget) if self.budget else None}

    # -- description ----------------------------------------------------------------------------------
    def describe(self) -> dict[str, Any]:
        out = super().describe()
        factor = self.patch_size * self.merge_size
        out.update({
            "processor_class": type(self.processor).__name__,
            "image_processor_class": type(self.processor.image_processor).__name__,
            "min_pixels": self.budget[0] if self.budget else None,
            "max_pixels": self.budget[1] if self.budget else None,
            "max_pixels_from": self.budget_source,
            "patch_size": self.patch_size,
            "merge_size": self.merge_size,
            "visual_tokens_640x360": visual_tokens_for(360, 640, factor, self.budget) if self.budget else None,
        })
        return out
