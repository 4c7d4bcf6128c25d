"""Whether a model name names an image-text-to-text model, decided without loading it.

``--translator_vision first_frame`` with a separate ``--llm_model`` needs that backend to see frame 0'0. A run
refuses before it writes anything when it does not, so the answer must come from what a name says on its face:

- ``tiny:qwen2.5-vl`` / ``tiny:qwen3-vl`` (any ``tiny:`` kind with ``-vl``): yes; ``tiny:qwen2``: no;
- a model card (by card name or hub id): yes when its role is ``navigator`` or ``both``;
- a local folder: yes when its ``config.json`` has a ``vision_config`` (how the hf backend tells them apart);
- anything else (a hub id no card describes, a ``.gguf`` file, a server's model name): no -- the user says
  ``vlm=NAME`` to name a VLM explicitly (it may equal ``llm=``, and is then loaded once).

    names_a_vlm("tiny:qwen2.5-vl"), names_a_vlm("qwen2.5-vl-7b-instruct"), names_a_vlm("qwen2.5-7b-instruct")
    # (True, True, False)
"""

from __future__ import annotations

import json
from pathlib import Path

from taravln_local.cards import TINY_PREFIX, load_cards


def names_a_vlm(name: str | None) -> bool:
    """See the module docstring."""
    name = (name or "").strip()
    if not name:
        return False
    if name.startswith(TINY_PREFIX):
        return "-vl" in name.removeprefix(TINY_PREFIX)
    try:
        cards = load_cards()
    except (FileNotFoundError, ValueError):  # no cards folder, or a broken card: names are paths or hub ids
        cards = {}
    card = cards.get(name) or cards.get(name.lower()) or next(
        (c for c in cards.values() if c.id.lower() == name.lower()), None)
    if card is not None:
        return card.is_navigator
    config = Path(name).expanduser() / "config.json"
    try:
        return "vision_config" in json.loads(config.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, TypeError):
        return False
