"""``--model_args`` of the ``vllm`` backend, checked before any engine starts (a typo costs no 30 s load).

Two kinds of key, as for ``hf``: those that decide the answers (in the config hash) and those that only say
where the model runs and how much memory it may take (:data:`LOCATION_ARGS`, out of the hash: a run resumed on
a bigger GPU, or with another ``gpu_memory_utilization``, is the same run).

    opts = EngineOptions.from_args({"vlm": "tiny:qwen2.5-vl-hd32", "max_pixels": "57600", "max_model_len": "4096"})
    opts.engine_kwargs(multimodal=True)   # {"dtype": "auto", "enable_prefix_caching": True, ...}

Answer-deciding keys: ``llm``, ``vlm`` (model names, resolved as ``hf`` resolves them), ``dtype``
(auto|bfloat16|float16|float32; auto: vLLM's choice, recorded in ``describe()``), ``max_pixels``, ``min_pixels``
(a VLM's pixel budget per frame; default the checkpoint's own), ``trust_remote_code`` (default false),
``allow_pickle`` (default false: only safetensors weights load, as for ``hf``).

Location keys: ``gpu_memory_utilization``, ``tensor_parallel_size``, ``max_model_len``, ``kv_cache_gb`` (the KV
cache's size, what ``VLLM_CPU_KVCACHE_SPACE`` sets on CPU; on a CPU with neither, and no
``gpu_memory_utilization``, :data:`CPU_KV_CACHE_GB`: vLLM's own CPU default reserves 92% of the machine's memory
for each engine, which refuses to start beside anything else, and two engines cannot share), ``max_num_seqs``, ``enforce_eager`` (default on for
CPU, whose graph compilation doubles the start-up time, off on a GPU), ``prefix_cache`` (on|off, default on).

Every number is checked against its range in :data:`SPANS` here, without vLLM: ``gpu_memory_utilization`` in
(0, 1], ``kv_cache_gb`` in (0, 65536], ``tensor_parallel_size`` in [1, 1024], ``max_num_seqs`` in [1, 1048576],
``max_model_len``, ``max_pixels`` and ``min_pixels`` in [1, 2^31-1]. NaN, an infinity or a 20-digit integer is
one line naming the key and its range, not an ``OverflowError`` inside the engine's constructor.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

from taravln_local.backends.base import BackendError
from taravln_local.config.ranges import Span, read_arg

DTYPES = ("auto", "bfloat16", "float16", "float32")
MODEL_KEYS = ("llm", "vlm")
OUTPUT_KEYS = ("dtype", "max_pixels", "min_pixels", "trust_remote_code", "allow_pickle")
#: where the engine runs and how much memory it may take: never part of the config hash
LOCATION_ARGS = ("gpu_memory_utilization", "tensor_parallel_size", "max_model_len", "kv_cache_gb", "max_num_seqs",
                 "enforce_eager", "prefix_cache")
KNOWN_ARGS = MODEL_KEYS + OUTPUT_KEYS + LOCATION_ARGS
#: each engine's KV cache on a CPU when nothing else says how much memory it may take
CPU_KV_CACHE_GB = 2
_TRUE, _FALSE = {"1", "true", "yes", "on"}, {"0", "false", "no", "off"}


def _flag(args: dict[str, str], key: str, default: bool | None) -> bool | None:
    value = args.get(key, "").strip().lower()
    if not value:
        return default
    if value not in _TRUE | _FALSE:
        raise BackendError(f"vllm: {key}={args[key]!r} is not on/off")
    return value in _TRUE


#: the largest count or size vLLM's C++ side takes as an int32
INT32_MAX = 2**31 - 1
#: each number's documented range; NaN, infinities and 20-digit integers are outside every one
SPANS: dict[str, Span] = {
    "max_pixels": Span(1, INT32_MAX, integer=True),
    "min_pixels": Span(1, INT32_MAX, integer=True),
    "gpu_memory_utilization": Span(0.0, 1.0, low_open=True),
    "tensor_parallel_size": Span(1, 1024, integer=True),
    "max_model_len": Span(1, INT32_MAX, integer=True),
    "kv_cache_gb": Span(0.0, 65536.0, low_open=True),  # 64 TiB: int(kv_cache_gb * 2**30) stays an int64
    "max_num_seqs": Span(1, 1_048_576, integer=True),
}


def _number(args: dict[str, str], key: str) -> Any:
    """``args[key]`` as a number within :data:`SPANS` (None when not given); one line otherwise."""
    return read_arg("vllm", args, key, SPANS[key])


@dataclass(frozen=True)
class EngineOptions:
    """Validated ``--model_args`` minus the model names (``None``: vLLM's own default)."""

    dtype: str = "auto"
    max_pixels: int | None = None
    min_pixels: int | None = None
    trust_remote_code: bool = False
    allow_pickle: bool = False
    gpu_memory_utilization: float | None = None
    tensor_parallel_size: int | None = None
    max_model_len: int | None = None
    kv_cache_gb: float | None = None
    max_num_seqs: int | None = None
    enforce_eager: bool | None = None  # None: on for CPU, off on a GPU
    prefix_cache: bool = True

    @classmethod
    def from_args(cls, args: dict[str, str]) -> EngineOptions:
        unknown = sorted(set(args) - set(KNOWN_ARGS))
        if unknown:
            raise BackendError(f"vllm: unknown model_args {unknown}; known: {', '.join(KNOWN_ARGS)}")
        dtype = args.get("dtype", "").strip() or "auto"
        if dtype not in DTYPES:
            raise BackendError(f"vllm: dtype={dtype!r}; choose one of {', '.join(DTYPES)}")
        opts = cls(dtype=dtype, max_pixels=_number(args, "max_pixels"),
                   min_pixels=_number(args, "min_pixels"),
                   trust_remote_code=bool(_flag(args, "trust_remote_code", False)),
                   allow_pickle=bool(_flag(args, "allow_pickle", False)),
                   gpu_memory_utilization=_number(args, "gpu_memory_utilization"),
                   tensor_parallel_size=_number(args, "tensor_parallel_size"),
                   max_model_len=_number(args, "max_model_len"),
                   kv_cache_gb=_number(args, "kv_cache_gb"),
                   max_num_seqs=_number(args, "max_num_seqs"),
                   enforce_eager=_flag(args, "enforce_eager", None),
                   prefix_cache=bool(_flag(args, "prefix_cache", True)))
        if opts.max_pixels is not None and opts.min_pixels is not None and opts.min_pixels > opts.max_pixels:
            raise BackendError(f"vllm: min_pixels={opts.min_pixels} is above max_pixels={opts.max_pixels}")
        return opts

    def pixel_budget(self, checkpoint_min: int | None, default_max: int | None = None) -> dict[str, int]:
        """``mm_processor_kwargs`` for a Qwen-VL processor: the budget asked for, else ``default_max`` (a 640x360
        frame's, :mod:`~taravln_local.backends.frame_budget`; None: the processor's own); and -- as ``hf`` does
        -- a ``max_pixels`` below the checkpoint's ``min_pixels`` lowers ``min_pixels`` with it (else the frame
        would be scaled back up past the budget)."""
        out: dict[str, int] = {}
        max_pixels = self.max_pixels if self.max_pixels is not None else default_max
        if max_pixels is not None:
            out["max_pixels"] = max_pixels
        if self.min_pixels is not None:
            out["min_pixels"] = self.min_pixels
        elif max_pixels is not None and checkpoint_min is not None and checkpoint_min > max_pixels:
            out["min_pixels"] = max_pixels
        return out

    def engine_kwargs(self, on_gpu: bool) -> dict[str, Any]:
        """Keyword arguments of ``vllm.LLM`` that do not depend on the model."""
        kw: dict[str, Any] = {"dtype": self.dtype, "trust_remote_code": self.trust_remote_code,
                              "enable_prefix_caching": self.prefix_cache,
                              "enforce_eager": (not on_gpu) if self.enforce_eager is None else self.enforce_eager,
                              # the per-request timings (RequestOutput.metrics) exist only with stats on
                              "disable_log_stats": False}
        if not self.allow_pickle:
            kw["load_format"] = "safetensors"
        for key in ("gpu_memory_utilization", "tensor_parallel_size", "max_model_len", "max_num_seqs"):
            if getattr(self, key) is not None:
                kw[key] = getattr(self, key)
        if self.kv_cache_gb is not None:
            kw["kv_cache_memory_bytes"] = int(self.kv_cache_gb * 2**30)
        elif not on_gpu and self.gpu_memory_utilization is None and not os.environ.get("VLLM_CPU_KVCACHE_SPACE"):
            kw["kv_cache_memory_bytes"] = CPU_KV_CACHE_GB * 2**30
        return kw
