"""Removing the reasoning block of "thinking" models (DeepSeek-R1 distills, Qwen3) from an answer.

Used at both edges: backends strip it before returning text (keeping the raw answer in
``Generation.extra``), and the corrected-mode parsers strip it again so a tag drafted inside
``<think>`` is never taken for the answer.

    >>> strip_think("<think>maybe <action>[STOP]</action></think><action>[FORWARD]</action>")
    '<action>[FORWARD]</action>'
    >>> strip_think("reasoning the template opened</think> answer")   # Qwen3 opens <think> in the prompt
    'answer'
"""

from __future__ import annotations

import re

_THINK_CLOSE = re.compile(r"</think>", re.IGNORECASE)
_THINK_OPEN = re.compile(r"<think>", re.IGNORECASE)


def _without_blocks(text: str) -> str:
    """``re.sub(r"<think>.*?</think>", "", text, flags=re.DOTALL | re.IGNORECASE)`` in linear time. The
    pattern rescans to the end from every unclosed ``<think>`` (quadratic: 0.5 s for 32,000 characters of
    them); but once the first remaining ``<think>`` has no ``</think>`` after it, no later one has, so the
    scan can stop there. A test compares the two on random text."""
    kept, at = [], 0
    while (opened := _THINK_OPEN.search(text, at)) and (closed := _THINK_CLOSE.search(text, opened.end())):
        kept.append(text[at:opened.start()])
        at = closed.end()
    kept.append(text[at:])
    return "".join(kept)


def strip_think(text: str) -> str:
    """Remove every ``<think>...</think>``; everything up to an orphan ``</think>`` (templates that open
    the block inside the prompt); and an unclosed ``<think>`` to the end (reasoning cut off by the
    token limit is not an answer)."""
    text = _without_blocks(text)
    closes = list(_THINK_CLOSE.finditer(text))
    if closes:
        text = text[closes[-1].end():]
    opened = _THINK_OPEN.search(text)
    if opened:
        text = text[: opened.start()]
    return text.strip()
