"""``replay`` backend: answers from a recorded responses file (docs/models.md, "Replay responses").

    {"farm_1": {"translator": "<raw>", "stl": "<raw>", "decide": {"0'0": "<raw>", "0'2": "..."}}}
    {"farm_1": {"repair": "<raw>", "stl": "<raw>", "check": {"0'0": "<raw>", ...}, "decide": {...}}}   # --method imac

The raw texts go through the same parsers as live model output, so a replay run reproduces step
by step what the authors' loop would have done with those responses. A missing entry is an error
for that one episode (``Generation.error`` names the episode, stage and time), never for the run.

The file's keys are its own: ``translator`` holds the answers of the ``translate`` stage, ``translator_vision``
those of a translation that sees frame 0'0 (``--translator_vision first_frame``: its conversation carries an image).

    python -m taravln_local.eval run --dataset demo --output_path out/r --model replay \
        --model_args responses=responses.json
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from taravln_local.backends.base import BackendError, Generation, GenerationConfig
from taravln_local.messages import Conversation
from taravln_local.stages import CHECK, DECIDE, REPAIR, STL, TRANSLATE, VLM_STAGES

# stage -> key in the responses file
FILE_KEYS = {TRANSLATE: "translator", STL: "stl", DECIDE: "decide", REPAIR: "repair", CHECK: "check"}
PER_FRAME = (DECIDE, CHECK)  # stages answered once per decided frame: {time: raw}
# a stage's key when its conversation carries an image but the stage's own key is a text one's (a translation
# that sees frame 0'0, --translator_vision first_frame): a replay can hold both answers side by side
IMAGE_FILE_KEYS = {TRANSLATE: "translator_vision"}


def load_responses(path: Path) -> dict[str, Any]:
    """Read and shape-check a responses file; a malformed file is a clear one-line error."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise BackendError(f"replay: responses file not found: {path}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BackendError(f"replay: {path}: not readable JSON ({exc})") from None
    if not isinstance(data, dict):
        raise BackendError(f"replay: {path}: top level must be an object keyed by episode id")
    return data


class ReplayBackend:
    name = "replay"
    needs_language = True

    def __init__(self, path: Path):
        self.path = Path(path)
        self.responses = load_responses(self.path)

    def _lookup(self, conv: Conversation) -> str:
        stage = conv.meta.get("stage")
        key = IMAGE_FILE_KEYS.get(stage) if conv.images else None
        key = key or FILE_KEYS.get(stage, str(stage))
        episode_id = conv.meta.get("episode_id")
        entry = self.responses.get(episode_id)
        where = f"{self.path.name}[{episode_id!r}]"
        if not isinstance(entry, dict):
            raise KeyError(f"replay: {where}: no recorded responses for this episode")
        if stage in PER_FRAME:
            steps = entry.get(key)
            time = conv.meta.get("time")
            if not isinstance(steps, dict):
                raise KeyError(f"replay: {where}[{key!r}]: missing or not an object")
            if time not in steps:
                raise KeyError(f"replay: {where}[{key!r}]: no response recorded for time {time}")
            text = steps[time]
        else:
            if key not in entry:
                raise KeyError(f"replay: {where}: no {key!r} response recorded")
            text = entry[key]
        if not isinstance(text, str):
            raise KeyError(f"replay: {where}: {key} response is {type(text).__name__}, not a string")
        return text

    def chat(self, conversations: list[Conversation], generation: GenerationConfig) -> list[Generation]:
        out = []
        for conv in conversations:
            try:
                out.append(Generation(text=self._lookup(conv)))
            except KeyError as exc:
                out.append(Generation(text="", error=str(exc.args[0])))
        return out

    def describe(self) -> dict[str, Any]:
        return {"backend": self.name, "responses": str(self.path.resolve())}

    def close(self) -> None:
        pass


def create(args: dict[str, str], stages: frozenset[str], vision_stages: frozenset[str] = VLM_STAGES) -> ReplayBackend:
    unknown = set(args) - {"responses"}
    if unknown:
        raise BackendError(f"replay: unknown model_args {sorted(unknown)}; expected responses=FILE")
    if "responses" not in args:
        raise BackendError("replay: needs --model_args responses=FILE")
    return ReplayBackend(Path(args["responses"]))


def sees_images(args: dict[str, str]) -> bool:
    """A recording answers a conversation with an image from its own key (``translator_vision``)."""
    return True
