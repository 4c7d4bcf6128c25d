"""Was a guided answer really generated under its stage's grammar? The check that keeps an unconstrained
answer from being recorded as a guided one.

Why: a server that does not read the field it was sent answers HTTP 200 all the same -- vLLM 0.12 and
later take the legacy ``guided_regex`` and ignore it; an older vLLM ignores ``structured_outputs``. Its
answers are then free text, and marking them ``guided`` would credit the grammar with what the model did.
Under a real constraint an answer is one the grammar allows, or -- cut at the token budget
(``finish_reason == "length"``) -- the start of one. Anything else was not constrained.

    fmt = ANSWER_FORMATS["decide"]
    under_grammar(fmt, "<action>[STOP]</action>\\n<state>Subtask NO.1 keeps state of done</state>", "stop")  # True
    under_grammar(fmt, "<action>[STO", "length")    # True: the start of an allowed answer, cut by the budget
    under_grammar(fmt, "I would go forward.", "stop")  # False

The prefix pattern is built from the same grammar tree the engines get (:mod:`taravln_local.answer_grammar`),
so it can never drift from the regex that was sent.
"""

from __future__ import annotations

import functools
import re

from taravln_local.answer_grammar import Alt, AnswerFormat, Lit, Node, Opt, Seq, Text
from taravln_local.answer_grammar import _regex as node_regex  # the one regex renderer of a grammar node


def under_grammar(answer_format: AnswerFormat, text: str, finish_reason: str | None) -> bool:
    """True when ``text`` is an answer the grammar allows, or (``finish_reason`` ``"length"``) the start of one."""
    full, prefix = _patterns(answer_format)
    pattern = prefix if finish_reason == "length" else full
    return pattern.fullmatch(text) is not None


@functools.lru_cache(maxsize=None)
def _patterns(answer_format: AnswerFormat) -> tuple[re.Pattern[str], re.Pattern[str]]:
    return re.compile(answer_format.regex()), re.compile(prefix_regex(answer_format.grammar))


def prefix_regex(node: Node) -> str:
    """A regex matching every prefix (the empty one included) of every string ``node`` matches."""
    if isinstance(node, Lit):
        return _literal_prefix(node.text)
    if isinstance(node, Text):
        return node_regex(Text(node.max_chars, node.json)).replace("{1,", "{0,")  # any shorter run of the class
    if isinstance(node, Opt):
        return prefix_regex(node.part)
    if isinstance(node, Alt):
        return "(" + "|".join(prefix_regex(o) for o in node.options) + ")"
    # Seq: the first k parts whole, then a prefix of part k+1
    branches = [node_regex(Seq(node.parts[:k])) + prefix_regex(part) for k, part in enumerate(node.parts)]
    return "(" + "|".join(branches) + ")"


def _literal_prefix(text: str) -> str:
    """``(a(b(c)?)?)?`` for ``abc``: any leading part of a literal, each character escaped as the renderer does."""
    out = ""
    for char in reversed(text):
        out = "(" + node_regex(Lit(char)) + out + ")?"
    return out
