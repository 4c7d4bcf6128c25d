"""Each stage's first request, as the backend sent it: what ``OUT/first_requests.json`` holds.

Why: a silently changed vision-token budget (VLMEvalKit #1370, vLLM #27981) or a doubled BOS from a chat template
(lm-evaluation-harness PR #2797) changes every answer and shows in no metric. So a run keeps, per stage, the
first request in the form the model got it:

- ``hf``: the token ids the processor / tokenizer produced for the batch's first row and their decoded text;
  for a VLM also its effective ``min_pixels`` / ``max_pixels`` and the visual tokens of each frame;
- ``openai``: the request body, each image replaced by ``<image 640x360 jpeg, N bytes>``;
- any other backend (replay, Random, Fixed), or an answer a sweep reused (no request was sent): the
  conversation as text, each image as ``<image farm_1/frames/frame_0'4.jpg>``.

How: a backend that can say more has ``request_capture(stage)`` giving a :class:`RequestCapture`; the run wraps
its backends in :class:`FirstRequestWatch`, which arms the capture for a stage's first call only, so the
backend builds an entry once (``offer`` takes a function: nothing is decoded on any other call).

    watch = FirstRequestWatch(backend)
    watch.chat(conversations, generation)   # the first call of the stage: its request is kept
    watch.entries["decide"]["text"]         # '<|im_start|>system\\n...'
"""

from __future__ import annotations

import base64
import copy
import io
import re
from typing import Any, Callable

from taravln_local.backends.base import Backend, Generation, GenerationConfig
from taravln_local.messages import Conversation, ImagePart

Entry = dict[str, Any]
_DATA_URL = re.compile(r"^data:image/(\w+);base64,")


class RequestCapture:
    """A slot a backend fills with its first request while armed (one per model or backend)."""

    def __init__(self) -> None:
        self._armed = False
        self._entry: Entry | None = None

    def arm(self) -> None:
        self._armed, self._entry = True, None

    def offer(self, make: Callable[[], Entry]) -> None:
        """Keep ``make()`` when armed and still empty; ``make`` is not called otherwise."""
        if self._armed and self._entry is None:
            self._entry = make()

    def take(self) -> Entry | None:
        entry, self._armed, self._entry = self._entry, False, None
        return entry


def capture_of(backend: object, stage: str, carries_image: bool | None = None) -> RequestCapture | None:
    """The capture of the backend that answers ``stage`` (a conversation with or without an image: two models
    may answer one stage, ``routing.py``), looking through wrappers (``inner``)."""
    while backend is not None:
        find = getattr(backend, "request_capture", None)
        if callable(find):
            return find(stage, carries_image)
        backend = getattr(backend, "inner", None)
    return None


def request_meta(conv: Conversation) -> Entry:
    """Which request an entry is (episode, step): a backend's own entry names it, a batch may skip rows."""
    return {k: conv.meta[k] for k in ("episode_id", "time") if k in conv.meta}


def _image_text(part: ImagePart) -> str:
    """An image by its last three path parts (``<image farm_1/frames/frame_0'4.jpg>``): the episode and frame."""
    return f"<image {'/'.join(part.path.parts[-3:])}>"


def conversation_text(conv: Conversation) -> str:
    """The conversation as plain text, turn by turn (what a backend without a tokenizer was asked)."""
    user = "".join(_image_text(p) if isinstance(p, ImagePart) else p.text for p in conv.user_parts)
    return f"system:\n{conv.system}\n\nuser:\n{user}"


def image_placeholder(url: str) -> str:
    """``<image 640x360 jpeg, 41230 bytes>`` for a ``data:image/...;base64,`` URL (the size when PIL reads it)."""
    match = _DATA_URL.match(url)
    if match is None:
        return url
    data = base64.b64decode(url[match.end():])
    size = ""
    try:
        from PIL import Image

        with Image.open(io.BytesIO(data)) as img:
            size = f"{img.width}x{img.height} "
    except Exception:  # not an image PIL reads: the byte count still says what was sent
        pass
    return f"<image {size}{match.group(1)}, {len(data)} bytes>"


def without_image_bytes(body: Any) -> Any:
    """A copy of a request body with every image data URL replaced by :func:`image_placeholder`."""
    if isinstance(body, dict):
        return {k: without_image_bytes(v) for k, v in body.items()}
    if isinstance(body, list):
        return [without_image_bytes(v) for v in body]
    return image_placeholder(body) if isinstance(body, str) and body.startswith("data:image/") else body


def rendered_entry(backend: object, conv: Conversation, answer: Generation | None) -> Entry:
    """The entry of a backend that keeps none: the conversation as text, and why no request is shown."""
    reused = answer is not None and answer.extra.get("cached")
    return {"form": "conversation", "backend": getattr(backend, "name", None), "text": conversation_text(conv),
            **({"note": "answer reused from an earlier variant of the sweep: no request was sent"} if reused else {})}


class FirstRequestWatch:
    """A backend that keeps each stage's first request (see the module docstring); otherwise the inner one."""

    def __init__(self, inner: Backend):
        self.inner = inner
        self.name = inner.name
        self.needs_language = inner.needs_language
        self.entries: dict[str, Entry] = {}

    def chat(self, conversations: list[Conversation], generation: GenerationConfig) -> list[Generation]:
        stage = conversations[0].meta.get("stage") if conversations else None
        if stage is None or stage in self.entries:
            return self.inner.chat(conversations, generation)
        capture = capture_of(self.inner, stage, bool(conversations[0].images))
        if capture is not None:
            capture.arm()
        try:
            answers = self.inner.chat(conversations, generation)
        finally:
            native = capture.take() if capture is not None else None
        entry = native or rendered_entry(self.inner, conversations[0], answers[0] if answers else None)
        self.entries[stage] = {**request_meta(conversations[0]), **entry, "generation": generation.to_dict()}
        return answers

    def describe(self) -> dict[str, Any]:
        return self.inner.describe()

    def close(self) -> None:
        self.inner.close()


def watch_pair(navigator: Backend, llm: Backend | None) -> tuple[FirstRequestWatch, FirstRequestWatch | None]:
    """Watches over a run's two backends; one watch when the navigator's backend serves the language stages."""
    nav = FirstRequestWatch(navigator)
    return nav, (None if llm is None else nav if llm is navigator else FirstRequestWatch(llm))


def first_requests(*watches: FirstRequestWatch | None) -> dict[str, Entry]:
    """Every stage's entry over the watched backends, in stage order of first use."""
    out: dict[str, Entry] = {}
    for watch in watches:
        if watch is not None:
            out.update({k: copy.deepcopy(v) for k, v in watch.entries.items() if k not in out})
    return out
