"""How the ``hf`` backend turns ``--model_args`` into ``from_pretrained`` calls.

Everything that decides *which* weights load and *how* lives here, so it is written into results
once (``describe()``) and tested once: the model name -> source resolution (model card, ``tiny:``
factory, local folder, ``.gguf`` file, hub id), dtype / device_map defaults, bitsandbytes 4/8-bit,
attention implementation, ``trust_remote_code`` and the processor class. Which weight *files* may load
(safetensors or GGUF; pickles only with ``allow_pickle=1``) is ``weights.py``.

    opts = LoadOptions.from_args({"dtype": "auto", "quant": "4bit", "max_pixels": "57600"})
    src = resolve_source("tiny:qwen2.5-vl")          # ModelSource(path=..., random_weights=True)
    model = AutoModelForImageTextToText.from_pretrained(src.path, **model_kwargs(opts, src))

Imports of torch / transformers happen inside functions: importing this module stays cheap.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from taravln_local import cards
from taravln_local.backends.base import BackendError
from taravln_local.backends.hf.weights import one_line, weights_kwargs
from taravln_local.data_parallel import default_cuda_device_map
from taravln_local.config.ranges import Span, read_arg
from taravln_local.testing.tiny_models import KINDS, tiny_model_path

log = logging.getLogger(__name__)

DTYPES = ("auto", "bfloat16", "float16", "float32")
QUANTS = ("4bit", "8bit")
#: Every key the hf backend understands; anything else in --model_args is a typo and an error.
KNOWN_ARGS = frozenset({
    "llm", "vlm", "dtype", "device_map", "quant", "attn_implementation", "max_pixels", "min_pixels",
    "gguf_file", "trust_remote_code", "batch_size", "prefix_cache", "prefix_cache_mb", "allow_pickle",
})
_TRUE, _FALSE = {"1", "true", "yes", "on"}, {"0", "false", "no", "off", ""}
_announced_random: set[str] = set()


def _flag(args: dict[str, str], key: str) -> bool:
    value = args.get(key, "false").strip().lower()
    if value not in _TRUE | _FALSE:
        raise BackendError(f"hf: {key}={args[key]!r} is not true/false")
    return value in _TRUE


#: the integers of the hf model_args: counts and sizes torch and the processors take as an int32
INT_SPAN = Span(1, 2**31 - 1, integer=True)


def _int_arg(args: dict[str, str], key: str) -> int | None:
    value = read_arg("hf", args, key, INT_SPAN)
    return None if value is None else int(value)


def _check_choices(dtype: str, quant: str | None, max_pixels: int | None, min_pixels: int | None) -> None:
    if dtype not in DTYPES:
        raise BackendError(f"hf: dtype={dtype!r}; choose one of {', '.join(DTYPES)}")
    if quant is not None and quant not in QUANTS:
        raise BackendError(f"hf: quant={quant!r}; choose one of {', '.join(QUANTS)}")
    if max_pixels is not None and min_pixels is not None and min_pixels > max_pixels:
        raise BackendError(f"hf: min_pixels={min_pixels} is above max_pixels={max_pixels}")


def parse_args(args: dict[str, str]) -> dict[str, Any]:
    """The loading options of ``--model_args``, checked -- keys, switches, choices, each integer in
    :data:`INT_SPAN` -- without importing torch: what :func:`check_args` runs before a run writes anything."""
    unknown = sorted(set(args) - KNOWN_ARGS)
    if unknown:
        raise BackendError(f"hf: unknown model_args {unknown}; known: {', '.join(sorted(KNOWN_ARGS))}")
    trust, allow_pickle = (_flag(args, key) for key in ("trust_remote_code", "allow_pickle"))
    prefix = args.get("prefix_cache", "on").strip().lower()
    if prefix not in _TRUE | _FALSE:
        raise BackendError(f"hf: prefix_cache={args['prefix_cache']!r} is not on/off")
    values: dict[str, Any] = dict(
        dtype=args.get("dtype", "auto") or "auto",
        device_map=args.get("device_map") or None,
        quant=args.get("quant") or None,
        attn_implementation=args.get("attn_implementation") or None,
        max_pixels=_int_arg(args, "max_pixels"),
        min_pixels=_int_arg(args, "min_pixels"),
        trust_remote_code=trust,
        allow_pickle=allow_pickle,
        batch_size=_int_arg(args, "batch_size"),
        prefix_cache=prefix in _TRUE,
        prefix_cache_mb=_int_arg(args, "prefix_cache_mb"),
    )
    _check_choices(values["dtype"], values["quant"], values["max_pixels"], values["min_pixels"])
    return values


def check_args(args: dict[str, str]) -> None:
    """``--model_args`` checked as :func:`~taravln_local.backends.hf.backend.create` checks the loading options,
    before anything loads or is written (:func:`taravln_local.backends.registry.check_args`)."""
    parse_args(args)


@dataclass
class LoadOptions:
    """Validated loading options (the non-model ``--model_args`` keys), defaults resolved for this machine."""

    dtype: str = "auto"
    device_map: str | None = None
    quant: str | None = None
    attn_implementation: str | None = None
    max_pixels: int | None = None
    min_pixels: int | None = None
    trust_remote_code: bool = False
    allow_pickle: bool = False  # load pickled .bin weights too (weights.py); off: safetensors / GGUF only
    batch_size: int | None = None
    prefix_cache: bool = True  # prefill the shared system turn once (text models; greedy outputs unchanged)
    prefix_cache_mb: int | None = None  # navigator per-episode prefixes kept (prefix.py); None: GPU/5, 2 GiB CPU
    cuda: bool = False
    resolved_dtype: str = field(init=False, default="float32")

    def __post_init__(self) -> None:
        _check_choices(self.dtype, self.quant, self.max_pixels, self.min_pixels)
        if self.device_map is None:  # under a launcher: this rank's own GPU (data_parallel.py)
            self.device_map = default_cuda_device_map() if self.cuda else "cpu"
        if self.dtype != "auto":
            self.resolved_dtype = self.dtype
        elif self.cuda:
            import torch

            self.resolved_dtype = "bfloat16" if torch.cuda.is_bf16_supported() else "float16"
        else:
            self.resolved_dtype = "float32"

    @classmethod
    def from_args(cls, args: dict[str, str]) -> LoadOptions:
        values = parse_args(args)
        import torch

        return cls(**values, cuda=torch.cuda.is_available())

    def torch_dtype(self):
        import torch

        return getattr(torch, self.resolved_dtype)


# ---------------------------------------------------------------------------------------------------
# Model names -> sources


@dataclass(frozen=True)
class ModelSource:
    """What ``from_pretrained`` gets: ``path`` is a local folder or a hub id; ``gguf_file`` a file in it."""

    name: str
    path: str
    gguf_file: str | None = None
    random_weights: bool = False
    card: cards.ModelCard | dict[str, Any] | None = None  # when a card describes the model

    @property
    def key(self) -> tuple[str, str | None]:
        """Two names with equal keys are the same weights: load them once."""
        return (self.path, self.gguf_file)

    def quirk(self, name: str, default: Any = None) -> Any:
        card = self.card
        quirks = (card.get("chat_quirks") if isinstance(card, dict) else getattr(card, "chat_quirks", None)) or {}
        return quirks.get(name, default)

    def card_name(self) -> str | None:
        if self.card is None:
            return None
        return self.card.get("name") if isinstance(self.card, dict) else getattr(self.card, "name", None)


def resolve_source(name: str, gguf_file: str | None = None) -> ModelSource:
    """A ``llm=`` / ``vlm=`` value -> ModelSource: tiny name, model card, folder, ``.gguf`` file or hub id."""
    name = (name or "").strip()
    if not name:
        raise BackendError("hf: empty model name")
    if name.startswith("tiny:"):
        return _tiny(name)
    try:
        resolved = cards.resolve(name)
    except ValueError as exc:  # ModelResolutionError: an unknown name, or a card whose weights are missing
        raise BackendError(f"hf: {exc}") from None
    except FileNotFoundError:  # an install without the cards folder: names are folders or hub ids
        return _local_or_hub(name, name, gguf_file, None)
    if resolved.kind == "tiny":
        return _tiny(resolved.source)
    return _local_or_hub(name, resolved.source, gguf_file or resolved.gguf_file, resolved.card)


def _tiny(name: str) -> ModelSource:
    kind = name.removeprefix("tiny:")
    if kind not in KINDS:
        raise BackendError(f"hf: unknown tiny model {name!r}; choose tiny:{', tiny:'.join(KINDS)}")
    if name not in _announced_random:
        _announced_random.add(name)
        log.warning("hf: %s is a tiny RANDOM-WEIGHT model built locally: for smoke runs and tests only, "
                    "its answers are noise", name)
    return ModelSource(name, str(tiny_model_path(kind)), random_weights=True)


def _local_or_hub(name: str, source: str, gguf_file: str | None,
                  card: cards.ModelCard | None) -> ModelSource:
    path = Path(source).expanduser()
    if path.is_file():
        if path.suffix != ".gguf":
            raise BackendError(f"hf: {source} is a file but not a .gguf; pass its folder instead")
        if gguf_file and gguf_file != path.name:
            raise BackendError(f"hf: gguf_file={gguf_file} contradicts the model path {source}")
        return ModelSource(name, str(path.resolve().parent), path.name, card=card)
    if path.is_dir():
        if gguf_file and not (path / gguf_file).is_file():
            raise BackendError(f"hf: gguf_file {gguf_file} not found in {path}")
        return ModelSource(name, str(path.resolve()), gguf_file, card=card)
    if source.startswith(("/", ".", "~")):
        raise BackendError(f"hf: model {name!r}: no such file or folder {source}")
    return ModelSource(name, source, gguf_file, card=card)  # a hub id (from the local HF cache when offline)


# ---------------------------------------------------------------------------------------------------
# from_pretrained keyword arguments


def model_kwargs(opts: LoadOptions, src: ModelSource) -> dict[str, Any]:
    kw: dict[str, Any] = {
        "dtype": opts.torch_dtype(),
        "device_map": opts.device_map,
        "trust_remote_code": opts.trust_remote_code,
    }
    if opts.attn_implementation:
        kw["attn_implementation"] = opts.attn_implementation
    if src.gguf_file and opts.quant:
        raise BackendError("hf: quant= cannot be combined with a GGUF model (it is dequantized on load)")
    kw.update(weights_kwargs(src, opts.allow_pickle))  # safetensors (or GGUF) unless allow_pickle=1
    if opts.quant:
        kw["quantization_config"] = quantization_config(opts)
    return kw


def quantization_config(opts: LoadOptions):
    try:
        import bitsandbytes  # noqa: F401
    except ImportError as exc:
        raise BackendError(f'hf: quant={opts.quant} needs bitsandbytes: pip install -e ".[quant]" ({exc})') from exc
    from transformers import BitsAndBytesConfig

    if opts.quant == "4bit":
        return BitsAndBytesConfig(load_in_4bit=True, bnb_4bit_quant_type="nf4", bnb_4bit_use_double_quant=True,
                                  bnb_4bit_compute_dtype=opts.torch_dtype())
    return BitsAndBytesConfig(load_in_8bit=True)


def read_config(src: ModelSource, trust_remote_code: bool) -> dict[str, Any]:
    """config.json as a dict (GGUF files carry no config.json: they are always text LLMs)."""
    if src.gguf_file:
        return {"model_type": "gguf"}
    local = Path(src.path) / "config.json"
    if local.is_file():
        try:
            return json.loads(local.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise BackendError(f"hf: cannot read {local}: {one_line(str(exc))}") from None
    from transformers import AutoConfig

    try:
        return AutoConfig.from_pretrained(src.path, trust_remote_code=trust_remote_code).to_dict()
    except Exception as exc:  # OSError offline, ValueError for unknown model types
        raise BackendError(f"hf: cannot read the config of {src.name!r} ({src.path}): "
                           f"{one_line(str(exc))}") from exc


def is_multimodal(config: dict[str, Any]) -> bool:
    return "vision_config" in config


# ---------------------------------------------------------------------------------------------------
# Tokenizer and processor


def load_tokenizer(src: ModelSource, opts: LoadOptions):
    from transformers import AutoTokenizer

    kw: dict[str, Any] = {"trust_remote_code": opts.trust_remote_code}
    if src.gguf_file:
        kw["gguf_file"] = src.gguf_file
    tok = AutoTokenizer.from_pretrained(src.path, **kw)
    _prepare_tokenizer(tok)
    _require_template(tok, src)
    return tok


def _prepare_tokenizer(tok) -> None:
    tok.padding_side = "left"  # batched generation: prompts end where generation starts
    if tok.pad_token is None:
        tok.pad_token = tok.eos_token


def _require_template(holder, src: ModelSource) -> None:
    if not getattr(holder, "chat_template", None):
        raise BackendError(f"hf: {src.name!r} has no chat template (a base model?); use an instruct model")


def has_torchvision() -> bool:
    try:
        import torchvision  # noqa: F401
    except Exception:  # ImportError, or a CPU torch whose torchvision ops fail to register
        return False
    return True


_VIDEOLESS_BASES = {
    "qwen2_vl": "Qwen2VLProcessor",
    "qwen2_5_vl": "Qwen2_5_VLProcessor",
    "qwen3_vl": "Qwen3VLProcessor",
}


def videoless_processor_class(model_type: str):
    """A stock Qwen-VL processor minus its video processor.

    Without torchvision the stock classes cannot be built (their video processor needs it), for real
    checkpoints and ours alike; frames are images, so we drop the video side. ``AutoProcessor`` does not
    find registered custom classes reliably in transformers 5.x, hence the lookup by ``model_type``.
    """
    import transformers

    base = getattr(transformers, _VIDEOLESS_BASES[model_type])

    class VideolessProcessor(base):
        def __init__(self, image_processor=None, tokenizer=None, chat_template=None, **kwargs):
            # ProcessorMixin pairs positional arguments with get_attributes() (image_processor,
            # tokenizer here, from this signature), so the None for video_processor is dropped.
            super().__init__(image_processor, tokenizer, None, chat_template=chat_template, **kwargs)

    VideolessProcessor.__name__ = VideolessProcessor.__qualname__ = f"Videoless{base.__name__}"
    return VideolessProcessor


def load_processor(src: ModelSource, opts: LoadOptions, config: dict[str, Any], videoless: bool | None = None):
    """The checkpoint's processor; the video-less Qwen-VL variant when torchvision is missing."""
    model_type = config.get("model_type", "")
    if videoless is None:
        videoless = not has_torchvision()
    kw = {"trust_remote_code": opts.trust_remote_code}
    try:
        if videoless and model_type in _VIDEOLESS_BASES:
            proc = videoless_processor_class(model_type).from_pretrained(src.path, **kw)
        else:
            from transformers import AutoProcessor

            proc = AutoProcessor.from_pretrained(src.path, **kw)
    except Exception as exc:
        raise BackendError(f"hf: cannot load the processor of {src.name!r} ({src.path}): "
                           f"{one_line(str(exc))}") from exc
    if not hasattr(proc, "image_processor") or not hasattr(proc, "tokenizer"):
        raise BackendError(f"hf: {src.name!r}: AutoProcessor returned {type(proc).__name__}, not an image processor")
    _prepare_tokenizer(proc.tokenizer)
    if not getattr(proc, "chat_template", None):
        proc.chat_template = getattr(proc.tokenizer, "chat_template", None)
    _require_template(proc, src)
    return proc
