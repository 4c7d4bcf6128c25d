"""JSON found in a model's free text, decoded in bounded depth and time.

The corrected subtask-list parser looks for the first JSON list of objects anywhere in an answer, so it
must try many starting brackets; and ``json`` itself has two limits that untrusted text reaches easily:
nesting (the C decoder recurses, so ~1,000 ``[`` raise ``RecursionError``, at a depth that depends on
how deep the caller's stack already is) and integers (more than 4,300 digits raise ``ValueError``).
This module keeps all three bounded:

* :func:`checked` copies a decoded value with a fixed depth limit (:data:`MAX_JSON_DEPTH`) and with every
  lone surrogate that a JSON escape such as ``"\\ud800"`` produced replaced by U+FFFD -- the same repair the
  backend edge makes to raw text, because a surrogate in a prompt makes the HTTP client's UTF-8 encoding fail;
* :func:`too_deep` says, in one pass over the text, from which brackets a decoder would nest deeper than
  the limit, so those are never handed to ``json`` (no ``RecursionError``, whatever the stack depth);
* :func:`first_list_or_object` is the corrected parser's search: it tries only brackets that can start
  what it accepts, decodes each in place from its bracket (no copy of the rest of the text per candidate,
  nor the re-substitution over the whole rest of the text that took 30 s on 32,000 characters), removes
  trailing commas once for the whole text, and counts brackets once.

    >>> first_list_or_object('I pick [FORWARD], then [{"step": 1}]')
    ([{'step': 1}], 0)
    >>> checked(["\\ud800"])
    ['\\ufffd']
"""

from __future__ import annotations

import json
import re
from bisect import bisect_left
from collections import deque
from typing import Any, Iterable

from taravln_local.text_safety import sanitize

#: Deepest nesting of lists and objects kept from an answer. An honest subtask list nests two levels
#: (a list of objects), a few more with structured fields. Python's decoder gives up near 1,000 levels
#: (where exactly depends on the caller's stack), and a value it did decode can still crash later code
#: that recurses over it from a deeper stack: a list decoded 985 levels deep crashed a run while
#: ``json.dumps`` wrote it. The corrected search also costs time proportional to this limit.
MAX_JSON_DEPTH = 32


class NestingTooDeep(ValueError):
    """A decoded value nests lists/objects more than :data:`MAX_JSON_DEPTH` levels deep."""


def checked(value: Any, limit: int = MAX_JSON_DEPTH) -> Any:
    """A copy of a decoded JSON ``value`` with lone surrogates in its strings (keys too) replaced by U+FFFD;
    :class:`NestingTooDeep` when it nests more than ``limit`` lists/objects deep (``[]`` is one level)."""
    if isinstance(value, str):
        return sanitize(value)[0]
    if isinstance(value, list):
        if limit <= 0:
            raise NestingTooDeep(f"nested more than {MAX_JSON_DEPTH} levels deep")
        return [checked(v, limit - 1) for v in value]
    if isinstance(value, dict):
        if limit <= 0:
            raise NestingTooDeep(f"nested more than {MAX_JSON_DEPTH} levels deep")
        return {sanitize(k)[0]: checked(v, limit - 1) for k, v in value.items()}
    return value


# ----------------------------------------------------------------------------- depth, in one pass

_LEXEME = re.compile(r'[\\"\[\]{}]')
_OUT, _IN, _ESCAPED = 0, 1, 2


class _Lexing:
    """One way of reading the text's strings: a JSON decoder started at an opening bracket is outside
    a string there and toggles at every unescaped ``"``. Decoders started at different brackets share
    a lexing when they agree on being outside a string at the later start; two lexings that disagree
    never meet again before one reaches a backslash outside a string -- a syntax error, where it ends.
    So at most two are alive at once, each with the brackets opened in it and not yet closed."""

    __slots__ = ("state", "escape_at", "height", "pending")

    def __init__(self) -> None:
        self.state, self.escape_at, self.height = _OUT, -1, 0
        self.pending: deque[tuple[int, int]] = deque()  # (height before the bracket, its position)


def too_deep(text: str, starts: Iterable[int], limit: int = MAX_JSON_DEPTH) -> set[int]:
    """Those of ``starts`` (positions of ``[`` or ``{`` in ``text``) from which a JSON decoder would
    reach more than ``limit`` nested lists/objects before the value there closes.

    Exact while the text there is valid JSON; past a syntax error it keeps counting, so it may also name
    a start whose decoding would fail anyway -- never the reverse. A start it does not name decodes
    (or fails) within ``limit`` levels, so ``json`` never raises ``RecursionError`` on it.
    """
    wanted = set(starts)
    flagged: set[int] = set()
    lexings: list[_Lexing] = []
    for match in _LEXEME.finditer(text):
        at, char = match.start(), match.group()
        outside = None
        for lexing in list(lexings):
            if lexing.state == _ESCAPED:
                lexing.state = _IN
                if at == lexing.escape_at + 1:
                    continue  # this character is the escaped one
            if lexing.state == _IN:
                if char == '"':
                    lexing.state = _OUT
                elif char == "\\":
                    lexing.state, lexing.escape_at = _ESCAPED, at
            elif char == "\\":
                lexings.remove(lexing)  # a backslash outside a string: every decoder reading it this way fails here
            else:
                outside = lexing
        if outside is None:
            if char not in "[{" or at not in wanted:
                continue
            outside = _Lexing()
            lexings.append(outside)
        if char == '"':
            outside.state = _IN
        elif char in "[{":
            if at in wanted:
                outside.pending.append((outside.height, at))
            outside.height += 1
            while outside.pending and outside.height - outside.pending[0][0] > limit:
                flagged.add(outside.pending.popleft()[1])
        else:  # a closing bracket
            outside.height -= 1
            while outside.pending and outside.pending[-1][0] >= outside.height:
                outside.pending.pop()
        if not outside.pending:
            lexings.remove(outside)  # nothing open in it: a later start opens a fresh one in the same state
    return flagged


# ----------------------------------------------------------------------------- the corrected search

_LIST_OF_OBJECTS = re.compile(r"\[[ \t\n\r]*\{")  # what a non-empty list of objects starts with
_OBJECT = re.compile(r"\{[ \t\n\r]*[\",}]")  # an object's start (',' : a trailing comma may be dropped)
_BRACKET = re.compile(r"[\[\]{]")
_TRAILING_COMMA = re.compile(r",(\s*[\]}])")


def _int_or_none(digits: str) -> int | None:
    try:
        return int(digits)
    except ValueError:  # longer than Python's int limit (4,300 digits)
        return None


_DECODER = json.JSONDecoder(parse_int=_int_or_none)


def first_list_or_object(body: str, limit: int = MAX_JSON_DEPTH) -> tuple[Any, int]:
    """The first non-empty JSON list of objects in ``body``, else its first object that is not inside a
    list; ``None`` when there is neither. Also returns how many candidates were skipped for nesting
    deeper than ``limit``.

    Each candidate is decoded as written, then with trailing commas (``,]`` ``,}``) removed. Other
    bracketed text (``[FORWARD]``, ``[1]``) is skipped, so brackets in an untagged thought do not hide
    the list that follows, and a malformed list never degrades into its first element. "Not inside a
    list" counts the ``[`` and ``]`` before the object, strings included. An integer too long for Python
    decodes as ``None``. Equal, candidate for candidate, to trying every bracket of the answer in turn
    (a test compares the two), without the cost of that.
    """
    lists = [m.start() for m in _LIST_OF_OBJECTS.finditer(body)]
    objects, opened, closed = [], 0, 0
    for m in _BRACKET.finditer(body):
        char = m.group()
        if char == "[":
            opened += 1
        elif char == "]":
            closed += 1
        elif opened <= closed and _OBJECT.match(body, m.start()):
            objects.append(m.start())
    deep = too_deep(body, lists + objects, limit)
    removed = [m.start() for m in _TRAILING_COMMA.finditer(body)]
    without_commas = _TRAILING_COMMA.sub(r"\1", body) if removed else body

    def decode(start: int) -> Any:
        try:
            return _DECODER.raw_decode(body, start)[0]
        except json.JSONDecodeError:
            pass
        before = bisect_left(removed, start)  # commas removed before ``start``
        if before == len(removed):
            return None  # nothing removed from here on: the same text, the same failure
        try:
            return _DECODER.raw_decode(without_commas, start - before)[0]
        except json.JSONDecodeError:
            return None

    skipped = 0
    for start in lists:
        if start in deep:
            skipped += 1
            continue
        value = decode(start)
        if isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            return value, skipped
    for start in objects:
        if start in deep:
            skipped += 1
            continue
        value = decode(start)
        if isinstance(value, dict):
            return value, skipped
    return None, skipped
