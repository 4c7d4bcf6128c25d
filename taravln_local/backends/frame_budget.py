"""The default pixel budget of every VLM call: a dataset frame's, so no frame costs more than a dataset frame.

Why: the frame check accepts frames up to 4096 x 4096 (:data:`~taravln_local.data.frame_image.MAX_FRAME_PIXELS`),
and a Qwen-VL checkpoint's own budget is huge (Qwen2.5-VL: ``max_pixels`` 12,845,056, 16,384 visual tokens):
one 4096 x 4096 frame 0'0 cost the hf seeing translator 16,384 visual tokens, 359 s and 3 GB for one episode
on the tiny model. An A2A frame is 640 x 360 (:data:`FRAME_WIDTH` x :data:`FRAME_HEIGHT`).

So with no ``max_pixels`` in ``--model_args``, a Qwen-VL-style processor (hf, vllm) gets
:func:`default_max_pixels`: the pixel count of a 640 x 360 frame as that processor rounds it to multiples
of patch x merge (Qwen2.5-VL, 28: 364 x 644 = 234,416; Qwen3-VL, 32: 352 x 640 = 225,280) -- exactly what a
dataset frame is resized to anyway, so dataset frames (and every result made of them) are untouched, while a
larger frame is scaled down to that many pixels. Never above the checkpoint's own ``max_pixels``, never below
a ``min_pixels`` the user asked for. An explicit ``max_pixels`` wins. The budget is not in ``model_args`` and
so not in the config hash: a run's identity is what the user asked for, and for dataset frames nothing changed.

The openai backend sends frames as files; one with more pixels than a 640 x 360 frame (:data:`FRAME_PIXELS`)
is scaled down to fit before it is sent (:func:`fit_within`), a dataset frame goes as its bytes.

    >>> default_max_pixels(28, 3136, 12845056), default_max_pixels(32, 65536, 16777216)
    (234416, 225280)
    >>> rounded_size(4096, 4096, 28, 3136, 234416)
    (476, 476)
"""

from __future__ import annotations

import io
import math

FRAME_WIDTH, FRAME_HEIGHT = 640, 360  # an A2A frame (the authors' ``cv2.imwrite`` output)
FRAME_PIXELS = FRAME_WIDTH * FRAME_HEIGHT
#: how a record says where its ``max_pixels`` came from
FROM_MODEL_ARGS = "model_args"
FROM_FRAME = "640x360 frame (default)"
FROM_CHECKPOINT = "checkpoint"


def rounded_size(height: int, width: int, factor: int, min_pixels: int, max_pixels: int) -> tuple[int, int]:
    """``(height, width)`` as a Qwen-VL processor resizes a frame: each side rounded to a multiple of ``factor``
    (patch x merge), then scaled down to at most ``max_pixels`` or up to at least ``min_pixels`` (the rule of
    ``qwen_vl_utils.smart_resize`` and transformers' Qwen2-VL image processor)."""
    h, w = max(factor, round(height / factor) * factor), max(factor, round(width / factor) * factor)
    if h * w > max_pixels:
        beta = math.sqrt(height * width / max_pixels)
        h, w = math.floor(height / beta / factor) * factor, math.floor(width / beta / factor) * factor
    elif h * w < min_pixels:
        beta = math.sqrt(min_pixels / (height * width))
        h, w = math.ceil(height * beta / factor) * factor, math.ceil(width * beta / factor) * factor
    return h, w


def default_max_pixels(factor: int, checkpoint_min: int, checkpoint_max: int, asked_min: int | None = None) -> int:
    """The ``max_pixels`` a call gets when the user gave none (see the module docstring)."""
    h, w = rounded_size(FRAME_HEIGHT, FRAME_WIDTH, factor, checkpoint_min, checkpoint_max)
    return min(checkpoint_max, max(h * w, asked_min or 0))


def fit_within(width: int, height: int, max_pixels: int = FRAME_PIXELS) -> tuple[int, int] | None:
    """The size a ``width`` x ``height`` frame is scaled down to so it holds at most ``max_pixels`` (its aspect
    kept), or None when it fits already.

    >>> fit_within(640, 360), fit_within(4096, 4096), fit_within(1280, 720)
    (None, (480, 480), (640, 360))
    """
    if width * height <= max_pixels:
        return None
    scale = math.sqrt(max_pixels / (width * height))
    w, h = max(1, math.floor(width * scale)), max(1, math.floor(height * scale))
    while w * h > max_pixels:  # floating point may leave one pixel too many
        w, h = (w - 1, h) if w >= h else (w, h - 1)
    return w, h


def frame_within_budget(data: bytes, max_pixels: int = FRAME_PIXELS) -> bytes:
    """A frame file's bytes as the openai backend sends them: as they are when the picture holds at most
    ``max_pixels`` (every dataset frame, byte for byte), else scaled down to fit (:func:`fit_within`) and saved
    as a JPEG (quality 95). Bytes PIL cannot read go as they are: the frame check has refused a broken frame."""
    from PIL import Image

    try:
        with Image.open(io.BytesIO(data)) as img:  # reads the header: the size, no pixels yet
            size = fit_within(*img.size, max_pixels)
            if size is None:
                return data
            out = io.BytesIO()
            img.convert("RGB").resize(size, Image.Resampling.BICUBIC).save(out, format="JPEG", quality=95)
    except (OSError, ValueError, Image.DecompressionBombError):
        return data
    return out.getvalue()
