"""One internal chat-message type, converted at the edges.

Roles build :class:`Conversation` objects; each backend converts them once, at its edge, to what its
engine wants (an HF chat template + processor inputs, an OpenAI chat-completions request, ...).
Prompt logic is therefore tested once, not once per backend.

    conv = Conversation(
        system="You are a navigator.",
        user=[TextPart("<subtask_list> ... </subtask_list>"), ImagePart(Path("frame_0'0.jpg"))],
        meta={"stage": "decide", "episode_id": "farm_1", "time": "0'0"},
    )
    conv.to_openai_messages()   # [{"role": "system", ...}, {"role": "user", "content": [...]}]
"""

from __future__ import annotations

import base64
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Union

from taravln_local.backends.frame_budget import frame_within_budget
from taravln_local.data.frame_image import MAX_FRAME_BYTES
from taravln_local.data.safe_files import read_regular
from taravln_local.text_safety import sanitize


@dataclass(frozen=True)
class TextPart:
    text: str


@dataclass(frozen=True)
class ImagePart:
    """An image by path (frames live on disk; backends load or encode them lazily)."""

    path: Path

    def data_url(self) -> str:
        """``data:image/jpeg;base64,...`` exactly as the authors send frames -- a frame with more pixels than a
        640x360 one scaled down to fit first (:func:`~taravln_local.backends.frame_budget.frame_within_budget`:
        a 4096 x 4096 frame is no 16,384 visual tokens on the server)."""
        raw = read_regular(Path(self.path), MAX_FRAME_BYTES)  # never a FIFO
        data = base64.b64encode(frame_within_budget(raw)).decode("ascii")
        return f"data:image/jpeg;base64,{data}"


Part = Union[TextPart, ImagePart]


@dataclass
class Conversation:
    """A system prompt plus one user turn (all three roles use exactly this shape).

    ``user`` is a plain string (text only) or a list of parts; ``meta`` carries the role name
    (``translator`` / ``stl`` / ``decide``), the episode id and the step time so that replay and
    seeded policies can answer without parsing the prompt.

    Text that UTF-8 cannot hold (a lone surrogate in a dataset's instruction) is replaced by U+FFFD as the
    conversation is made: no tokenizer or HTTP body can carry it, and one such instruction would otherwise
    fail every request of its episode. The record keeps the dataset's text as it was.
    """

    system: str
    user: str | list[Part]
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.system = sanitize(self.system)[0]
        if isinstance(self.user, str):
            self.user = sanitize(self.user)[0]
        else:
            self.user = [TextPart(sanitize(p.text)[0]) if isinstance(p, TextPart) else p for p in self.user]

    @property
    def user_parts(self) -> list[Part]:
        return [TextPart(self.user)] if isinstance(self.user, str) else list(self.user)

    @property
    def images(self) -> list[ImagePart]:
        return [p for p in self.user_parts if isinstance(p, ImagePart)]

    def to_openai_messages(self) -> list[dict[str, Any]]:
        """Chat-completions messages; text-only users stay plain strings (as the authors send them)."""
        if isinstance(self.user, str):
            user_content: Any = self.user
        else:
            user_content = []
            for part in self.user:
                if isinstance(part, TextPart):
                    user_content.append({"type": "text", "text": part.text})
                else:
                    user_content.append({"type": "image_url", "image_url": {"url": part.data_url()}})
        return [{"role": "system", "content": self.system}, {"role": "user", "content": user_content}]

    def to_hf_messages(self) -> list[dict[str, Any]]:
        """Messages for ``apply_chat_template`` of HF processors (content always a list of parts)."""
        content: list[dict[str, Any]] = []
        for part in self.user_parts:
            if isinstance(part, TextPart):
                content.append({"type": "text", "text": part.text})
            else:
                content.append({"type": "image", "path": str(part.path)})
        return [
            {"role": "system", "content": [{"type": "text", "text": self.system}]},
            {"role": "user", "content": content},
        ]

    def to_text_messages(self) -> list[dict[str, str]]:
        """Plain-string messages for text-only chat templates (LLM tokenizers)."""
        if self.images:
            raise ValueError("conversation has images; use to_hf_messages() with a VLM processor")
        text = "".join(p.text for p in self.user_parts if isinstance(p, TextPart))
        return [{"role": "system", "content": self.system}, {"role": "user", "content": text}]


def fold_system_turn(msgs: list[dict[str, str]]) -> list[dict[str, str]]:
    r"""Text messages with the system turn folded into the start of the user turn, for a model whose card says
    ``system_prompt: avoid`` (the DeepSeek-R1 distills, whose authors advise against system turns); ``hf`` and
    ``vllm`` render such a model's prompts this way.

        >>> fold_system_turn([{"role": "system", "content": "Be brief."}, {"role": "user", "content": "Go."}])
        [{'role': 'user', 'content': 'Be brief.\n\nGo.'}]
    """
    if not msgs or msgs[0]["role"] != "system":
        return msgs
    system, user = msgs[0]["content"], msgs[1]["content"]
    return [{"role": "user", "content": f"{system}\n\n{user}" if system else user}]
