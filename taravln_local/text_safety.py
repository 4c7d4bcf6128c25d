"""Untrusted text from a model made safe to store and parse: lone surrogates replaced, length capped, both counted.

A model (or a server, or a replay file written by hand) can emit a lone UTF-16 surrogate such as
``"\\ud800"``: Python keeps it in a ``str``, but it cannot be written as UTF-8, so one such answer would
make the samples file's append raise and every resume hit the same crash. The runner passes every
answer through :func:`sanitize` as it comes out of a backend; the number replaced is recorded with the
answer (``generation["replaced_code_points"]``). Every JSON file we write goes through :func:`dumps`,
which keeps any other such text (a dataset's) losslessly as JSON escapes.

An answer is also cut at :data:`MAX_ANSWER_CHARS` (:func:`cap`): a server, a replay file or a runaway
decode can return megabytes, and every parser and every samples line would carry them. No honest answer
comes near it (1,024 tokens of English are about 5,000 characters); the cut is recorded with the answer
(``generation["truncated_chars"]``) and the parsers then see a prefix, as they would of a token-limited answer.

    >>> sanitize("bad \\ud800 char")
    ('bad \\ufffd char', 1)
"""

from __future__ import annotations

import json
import math
import re
from typing import Any

_SURROGATE = re.compile("[\ud800-\udfff]")
REPLACEMENT = "\ufffd"
#: Longest answer kept from any backend; what is beyond it is dropped (and counted).
MAX_ANSWER_CHARS = 32_000


def sanitize(text: str) -> tuple[str, int]:
    """``text`` with every lone surrogate replaced by U+FFFD, and how many there were."""
    if not isinstance(text, str):
        return text, 0
    return _SURROGATE.subn(REPLACEMENT, text)


def cap(text: str, limit: int = MAX_ANSWER_CHARS) -> tuple[str, int]:
    """``text`` cut to ``limit`` characters, and how many were dropped.

    >>> cap("abcdef", 4)
    ('abcd', 2)
    """
    if not isinstance(text, str) or len(text) <= limit:
        return text, 0
    return text[:limit], len(text) - limit


def non_finite_paths(data: Any, path: str = "") -> list[str]:
    """Where ``data`` holds a NaN or an infinity, as dotted paths (``results.all.NE``, ``stl.0.step``)."""
    if isinstance(data, float):
        return [] if math.isfinite(data) else [path or "(the value)"]
    if isinstance(data, dict):
        return [p for k, v in data.items() for p in non_finite_paths(v, f"{path}.{k}" if path else str(k))]
    if isinstance(data, (list, tuple)):
        return [p for i, v in enumerate(data) for p in non_finite_paths(v, f"{path}.{i}" if path else str(i))]
    return []


def finite(data: Any) -> Any:
    """``data`` with every NaN or infinite float replaced by None (JSON's null); what else it holds, as it is."""
    if isinstance(data, float):
        return data if math.isfinite(data) else None
    if isinstance(data, dict):
        return {k: finite(v) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        return [finite(v) for v in data]
    return data


def dumps(data: Any, **kwargs: Any) -> str:
    """``json.dumps`` as readable UTF-8 when it can be, with JSON escapes for what UTF-8 cannot hold (a lone
    surrogate from a dataset file): the text always writes, and reading it back gives the same data.

    Never the bare tokens ``NaN`` / ``Infinity``, which ``json.dumps`` writes by default and JSON has not
    (JavaScript's ``JSON.parse`` refuses the file, ``jq`` reads 1.8e308): a NaN or infinite float is written as
    ``null`` (:func:`finite`). Every number a user gives is refused before a run starts when it is not finite
    (:mod:`taravln_local.config.ranges`), so in a run's files this only meets what a model wrote (a subtask
    list's ``"step": NaN``, read as the authors' ``json.loads`` reads it) or a library computed."""
    kwargs["allow_nan"] = False
    try:
        text = json.dumps(data, ensure_ascii=False, **kwargs)
    except ValueError:  # "Out of range float values are not JSON compliant" (or a cycle: raised again below)
        data = finite(data)
        text = json.dumps(data, ensure_ascii=False, **kwargs)
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        text = json.dumps(data, ensure_ascii=True, **kwargs)
    return text
