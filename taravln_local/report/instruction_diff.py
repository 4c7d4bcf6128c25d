"""What the translator changed: the original and the translated instruction, word by word (difflib).

Words are compared case- and punctuation-blind (``Left,`` equals ``left``) so the marks show edits of
content, not of commas; the words themselves are shown as written. Both the timeline PNG and
``index.html`` draw from the same two lists.

    before, after = diff_words("Right rotate, no, left rotate.", "Keep left rotating.")
    [w for w, changed in before if changed]   # ['Right', 'rotate,', 'no,', 'rotate.']  (removed)
    [w for w, changed in after if changed]    # ['Keep', 'rotating.']                   (added)
"""

from __future__ import annotations

import difflib
import re

_NORMAL = re.compile(r"[^\w']+")


def _norm(word: str) -> str:
    return _NORMAL.sub("", word.lower())


def diff_words(before: str, after: str) -> tuple[list[tuple[str, bool]], list[tuple[str, bool]]]:
    """``(original words, translated words)``, each word with True where it was removed / added."""
    a, b = before.split(), after.split()
    matcher = difflib.SequenceMatcher(None, [_norm(w) for w in a], [_norm(w) for w in b], autojunk=False)
    removed, added = [True] * len(a), [True] * len(b)
    for block in matcher.get_matching_blocks():
        for k in range(block.size):
            removed[block.a + k] = False
            added[block.b + k] = False
    return list(zip(a, removed)), list(zip(b, added))

