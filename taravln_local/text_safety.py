"""Untrusted text from a model made safe to store: lone surrogates replaced, and counted.

A model (or a server, or a replay file written by hand) can emit a lone UTF-16 surrogate such as
``"\\ud800"``: Python keeps it in a ``str``, but it cannot be written as UTF-8, so one such answer would
make the samples file's append raise and every resume hit the same crash. The runner passes every
answer through :func:`sanitize` as it comes out of a backend; the number replaced is recorded with the
answer (``generation["replaced_code_points"]``). Every JSON file we write goes through :func:`dumps`,
which keeps any other such text (a dataset's) losslessly as JSON escapes.

    >>> sanitize("bad \\ud800 char")
    ('bad \\ufffd char', 1)
"""

from __future__ import annotations

import json
import re
from typing import Any

_SURROGATE = re.compile("[\ud800-\udfff]")
REPLACEMENT = "\ufffd"


def sanitize(text: str) -> tuple[str, int]:
    """``text`` with every lone surrogate replaced by U+FFFD, and how many there were."""
    if not isinstance(text, str):
        return text, 0
    return _SURROGATE.subn(REPLACEMENT, text)


def dumps(data: Any, **kwargs: Any) -> str:
    """``json.dumps`` as readable UTF-8 when it can be, with JSON escapes for what UTF-8 cannot hold (a lone
    surrogate from a dataset file): the text always writes, and reading it back gives the same data."""
    text = json.dumps(data, ensure_ascii=False, **kwargs)
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        text = json.dumps(data, ensure_ascii=True, **kwargs)
    return text
