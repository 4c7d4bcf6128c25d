"""Answer-tag extraction shared by the three roles, in the authors' way and in the corrected way.

Every role answers in XML-like tags (``<thought>``, ``<after_instruction>``, ``<subtask_list>``,
``<action>``, ``<state>``). The authors read them with ``re.search`` -- the *first* occurrence wins,
a missing tag is ``None`` -- and the exact pattern differs per role (the translator's has no ``\\s*``
padding and ignores case; the navigator's is padded and case-sensitive), so the pattern shape is a
parameter here rather than a guess. ``corrected`` mode additionally removes the reasoning block of
"thinking" models first, so that a tag drafted inside ``<think>`` is never taken for the answer.

    >>> first_tag("<action> [STOP] </action>", "action", padded=True)
    '[STOP]'
    >>> first_tag("<Action>[STOP]</Action>", "action", padded=True) is None   # case-sensitive
    True
    >>> strip_think("<think>maybe <action>[STOP]</action></think><action>[FORWARD]</action>")
    '<action>[FORWARD]</action>'
"""

from __future__ import annotations

import re

from taravln_local.reasoning import strip_think  # noqa: F401  (re-exported for the roles)

MODES = ("faithful", "corrected")



def check_mode(mode: str) -> str:
    """``faithful`` (the authors' parsing, quirks included) or ``corrected``; anything else is an error."""
    if mode not in MODES:
        raise ValueError(f"unknown parsing mode {mode!r}; expected one of {MODES}")
    return mode


def first_tag(text: str, name: str, *, padded: bool, ignore_case: bool = False) -> str | None:
    """What group 1 of the authors' first ``<name>(.*?)</name>`` (DOTALL) holds, or ``None`` when absent.

    ``padded=True`` is the navigator's ``<name>\\s*(.*?)\\s*</name>``; ``padded=False`` the translator's
    bare ``<name>(.*?)</name>``. The caller strips (or not) exactly as the authors do.

    Computed in linear time rather than with that pattern, which backtracks cubically over a run of
    whitespace (2,000 spaces after an unclosed tag: 2.7 s a call). The result is the same: the match
    starts at the first opening tag -- a later one cannot have a closing tag when the first has none --
    and ends at the first closing tag after it; the padded form's ``\\s*`` on both sides strip exactly the
    characters ``str.strip()`` does (both use Python's Unicode whitespace). A test compares the two on
    random answers.
    """
    flags = re.IGNORECASE if ignore_case else 0
    opening = re.compile(re.escape(f"<{name}>"), flags).search(text)
    if opening is None:
        return None
    closing = re.compile(re.escape(f"</{name}>"), flags).search(text, opening.end())
    if closing is None:
        return None
    content = text[opening.end():closing.start()]
    return content.strip() if padded else content
