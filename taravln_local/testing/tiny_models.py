"""Tiny random-weight Qwen models, built locally and cached, for tests, smoke runs and the demo.

No VLM weights can be downloaded here, so every backend test builds a real (tiny, random) model of the
same architecture as the checkpoints we run for real -- Qwen2.5-VL, Qwen3-VL and a Qwen2 text LLM --
saves it like a hub checkpoint (config, safetensors, tokenizer, processor, chat template) and loads it
back through the ordinary ``from_pretrained`` path. The image processors use the real checkpoints'
settings (patch size, merge size, pixel budget), so visual token counts match the real models: a
640x360 frame is 299 tokens on Qwen2.5-VL and 220 on Qwen3-VL.

    from taravln_local.testing import tiny_model_path
    folder = tiny_model_path("qwen2.5-vl")     # built once, then reused from the cache
    # ~/.cache/taravln_local/tiny/qwen2.5-vl-<version>/ ; TARAVLN_CACHE=/some/dir moves the root

    build_tiny("qwen2", "/tmp/tiny-qwen2")     # build into a folder of your choice
    tiny_model_path("qwen2.5-vl-hd32")         # the head_dim-32 variant vLLM's CPU attention can serve

Outputs of these models are noise; the backend says so when it loads one (``tiny:`` model names).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from taravln_local.testing.tokenizer import build_tokenizer, special_token_ids

#: ``-hd32``: the same model with 2 attention heads and 1 KV head (head_dim 32). vLLM's CPU attention
#: supports head_dim 32 and up; at our default 16 its first request gets HTTP 500 and the engine dies.
#: The default kinds stay as they are: run config hashes and tests depend on their exact weights.
KINDS = ("qwen2.5-vl", "qwen3-vl", "qwen2", "qwen2.5-vl-hd32", "qwen2-hd32")
HD32_SUFFIX = "-hd32"

#: Bump when the configs below change, so stale cached folders are not reused.
FACTORY_VERSION = "1"

#: Large enough that logits are well separated: greedy decoding must not hinge on float noise
#: (tests compare a conversation answered alone and inside a left-padded batch).
_INIT_RANGE = 0.2

# Vision width 64, not smaller: bitsandbytes' CPU 4-bit kernels need in_features >= their block size
# (64), and the tests quantize the whole model, vision tower included, as users do.
_TEXT = dict(
    hidden_size=64,
    intermediate_size=128,
    num_hidden_layers=2,
    num_attention_heads=4,
    num_key_value_heads=2,
    max_position_embeddings=4096,
    initializer_range=_INIT_RANGE,
)
# The -hd32 kinds: head_dim = hidden 64 / 2 heads = 32, so mrope_section must sum to 32 / 2 = 16.
_HD32 = dict(num_attention_heads=2, num_key_value_heads=1)
_HD32_MROPE = [4, 6, 6]

# The real checkpoints' image-processor settings (preprocessor_config.json of the -Instruct models).
_QWEN25_IMAGE = dict(
    patch_size=14, merge_size=2, temporal_patch_size=2, min_pixels=56 * 56, max_pixels=28 * 28 * 16384,
    image_mean=[0.48145466, 0.4578275, 0.40821073], image_std=[0.26862954, 0.26130258, 0.27577711],
)
_QWEN3_IMAGE = dict(
    patch_size=16, merge_size=2, temporal_patch_size=2, min_pixels=65536, max_pixels=16777216,
    image_mean=[0.5, 0.5, 0.5], image_std=[0.5, 0.5, 0.5],
)


def cache_root() -> Path:
    """``$TARAVLN_CACHE/tiny`` if set, else ``~/.cache/taravln_local/tiny``."""
    base = os.environ.get("TARAVLN_CACHE")
    root = Path(base) if base else Path.home() / ".cache" / "taravln_local"
    return root / "tiny"


def tiny_model_path(kind: str, cache_dir: str | os.PathLike | None = None) -> Path:
    """The folder of the cached tiny model ``kind``, building it first if needed.

    The build goes to a temporary sibling folder that is renamed into place, so a concurrent or
    interrupted build never leaves a half-written model behind; the loser of a race keeps the winner's.
    """
    _check_kind(kind)
    import transformers

    root = Path(cache_dir) if cache_dir is not None else cache_root()
    target = root / f"{kind}-v{FACTORY_VERSION}-tf{transformers.__version__}"
    if (target / "config.json").is_file():
        return target
    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{kind}-", dir=root))
    try:
        build_tiny(kind, tmp)
        tmp.chmod(0o755)  # mkdtemp makes it private; the cache is an ordinary folder
        try:
            os.replace(tmp, target)
        except OSError:
            if not (target / "config.json").is_file():  # not a lost race: a real failure
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return target


def build_tiny(kind: str, out_dir: str | os.PathLike, seed: int = 0) -> Path:
    """Build, randomly initialise (seeded) and save tiny model ``kind`` into ``out_dir``."""
    _check_kind(kind)
    import torch
    from transformers import GenerationConfig

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tok = build_tokenizer()
    ids = special_token_ids(tok)
    torch.manual_seed(seed)
    base, hd32 = kind.removesuffix(HD32_SUFFIX), kind.endswith(HD32_SUFFIX)
    if base == "qwen2":
        model = _qwen2(len(tok), ids, hd32)
    elif base == "qwen2.5-vl":
        model = _qwen25_vl(len(tok), ids, hd32)
    else:
        model = _qwen3_vl(len(tok), ids)
    model.generation_config = GenerationConfig(
        bos_token_id=ids["bos_token_id"],
        eos_token_id=[ids["eos_token_id"], ids["pad_token_id"]],
        pad_token_id=ids["pad_token_id"],
        do_sample=False,
    )
    from transformers.utils import logging as hf_logging

    bars_were_on = hf_logging.is_progress_bar_enabled()
    hf_logging.disable_progress_bar()  # a one-shard progress bar per tiny model is noise in test logs
    try:
        model.save_pretrained(out)  # safetensors, the transformers 5.x default
        tok.save_pretrained(out)
        if base != "qwen2":
            _save_processor(base, tok, out)
    finally:
        if bars_were_on:
            hf_logging.enable_progress_bar()
    return out


def _check_kind(kind: str) -> None:
    if kind not in KINDS:
        raise ValueError(f"unknown tiny model kind {kind!r}; choose one of {', '.join(KINDS)}")


# ---------------------------------------------------------------------------------------------------
# Configs


def _text_config(hd32: bool) -> dict[str, int | float]:
    return dict(_TEXT, **_HD32) if hd32 else dict(_TEXT)


def _qwen2(vocab_size: int, ids: dict[str, int], hd32: bool = False):
    from transformers import Qwen2Config, Qwen2ForCausalLM

    config = Qwen2Config(
        vocab_size=vocab_size,
        rope_parameters={"rope_type": "default", "rope_theta": 1e6},
        tie_word_embeddings=True,
        bos_token_id=ids["bos_token_id"],
        eos_token_id=ids["eos_token_id"],
        pad_token_id=ids["pad_token_id"],
        **_text_config(hd32),
    )
    return Qwen2ForCausalLM(config)


def _qwen25_vl(vocab_size: int, ids: dict[str, int], hd32: bool = False):
    from transformers import Qwen2_5_VLConfig, Qwen2_5_VLForConditionalGeneration

    text = dict(
        _text_config(hd32),
        vocab_size=vocab_size,
        # mrope_section must sum to head_dim / 2 (64 / 4 / 2 = 8; hd32: 16); the default assumes head_dim 128.
        rope_parameters={"rope_type": "default", "rope_theta": 1e6,
                         "mrope_section": list(_HD32_MROPE) if hd32 else [2, 3, 3]},
        bos_token_id=ids["bos_token_id"],
        eos_token_id=ids["eos_token_id"],
        pad_token_id=ids["pad_token_id"],
    )
    vision = dict(
        depth=2, hidden_size=64, intermediate_size=128, num_heads=2, patch_size=14, spatial_merge_size=2,
        temporal_patch_size=2, window_size=112, fullatt_block_indexes=[1], out_hidden_size=_TEXT["hidden_size"],
        initializer_range=_INIT_RANGE,
    )
    config = Qwen2_5_VLConfig(text_config=text, vision_config=vision, **_vision_ids(ids))
    return Qwen2_5_VLForConditionalGeneration(config)


def _qwen3_vl(vocab_size: int, ids: dict[str, int]):
    from transformers import Qwen3VLConfig, Qwen3VLForConditionalGeneration

    text = dict(
        _TEXT,
        vocab_size=vocab_size,
        head_dim=16,
        rope_parameters={
            "rope_type": "default", "rope_theta": 5e6, "mrope_section": [2, 3, 3], "mrope_interleaved": True,
        },
        bos_token_id=ids["bos_token_id"],
        eos_token_id=ids["eos_token_id"],
        pad_token_id=ids["pad_token_id"],
    )
    vision = dict(
        depth=2, hidden_size=64, intermediate_size=128, num_heads=2, patch_size=16, spatial_merge_size=2,
        temporal_patch_size=2, out_hidden_size=_TEXT["hidden_size"],
        num_position_embeddings=64,  # must be a perfect square (a learned 8x8 grid, interpolated)
        deepstack_visual_indexes=[1],  # must lie below the depth
        initializer_range=_INIT_RANGE,
    )
    config = Qwen3VLConfig(text_config=text, vision_config=vision, **_vision_ids(ids))
    return Qwen3VLForConditionalGeneration(config)


def _vision_ids(ids: dict[str, int]) -> dict[str, int]:
    keys = ("image_token_id", "video_token_id", "vision_start_token_id", "vision_end_token_id")
    return {k: ids[k] for k in keys}


# ---------------------------------------------------------------------------------------------------
# Processors


def _save_processor(kind: str, tok, out: Path) -> None:
    """Save a stock processor (image + video processor, tokenizer, chat template) like a hub checkpoint.

    Without torchvision (a CPU-only torch) the stock Qwen-VL processors cannot be built because of their
    video processor; we then save the PIL image processor and the tokenizer on their own, which
    ``backends.hf.loading.load_processor`` reads back with a video-less processor class.
    """
    settings = _QWEN25_IMAGE if kind == "qwen2.5-vl" else _QWEN3_IMAGE
    try:
        import torchvision  # noqa: F401

        has_torchvision = True
    except Exception:  # ImportError, or a CPU torch whose torchvision ops fail to register
        has_torchvision = False
    if has_torchvision:
        from transformers import Qwen2VLImageProcessor as ImageProcessor
    else:
        from transformers import Qwen2VLImageProcessorPil as ImageProcessor
    image_processor = ImageProcessor(**settings)
    if not has_torchvision:
        image_processor.save_pretrained(out)
        return
    if kind == "qwen2.5-vl":
        from transformers import Qwen2_5_VLProcessor as Processor
        from transformers import Qwen2VLVideoProcessor as VideoProcessor
    else:
        from transformers import Qwen3VLProcessor as Processor
        from transformers import Qwen3VLVideoProcessor as VideoProcessor
    video = VideoProcessor(patch_size=settings["patch_size"], merge_size=2, temporal_patch_size=2)
    Processor(image_processor=image_processor, tokenizer=tok, video_processor=video,
              chat_template=tok.chat_template).save_pretrained(out)
