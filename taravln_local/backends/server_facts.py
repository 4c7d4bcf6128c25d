"""What a server says about an answer besides its text -- ``finish_reason``, the model name, token counts --
type-checked and capped at the backend edge, as the answer text is.

Why: these facts go into every step of ``samples_a2a.jsonl`` and into the profile, and a server may put any
JSON in their place. A 3 MB ``finish_reason`` made one 12 KB record 69 MB; one nested 600 deep made the key
redaction recurse past Python's stack (an internal error, retried on every resume); ``1e30`` prompt tokens
made ``tokens_per_s`` 1.1e32. So each fact is kept only as the type it must be, within a bound, and with
lone surrogates replaced; anything else is *unknown* (``None``, or 0 tokens -- what a server that sends no
usage block gets) and its name is listed in ``refused_facts``, recorded with the step
(``record.GENERATION_FACTS``) so the odd server stays visible.

    facts = ServerFacts()
    facts.text("finish_reason", "x" * 3_000_000)    # 'xxx...' (MAX_FACT_CHARS); facts.refused == ['finish_reason']
    facts.tokens("prompt_tokens", 10**30)            # 0, refused
    facts.tokens("completion_tokens", 64)            # 64
"""

from __future__ import annotations

from taravln_local.text_safety import sanitize

#: Longest text fact kept ("stop", "length" and model ids are far shorter; a Hugging Face id is at most 96).
MAX_FACT_CHARS = 256
#: Largest token count believed: no model's context holds ten million tokens.
MAX_TOKEN_COUNT = 10_000_000


class ServerFacts:
    """Checks the facts of one answer; :attr:`refused` names those that were dropped, cut or cleaned."""

    def __init__(self) -> None:
        self.refused: list[str] = []

    def text(self, name: str, value: object) -> str | None:
        """A string fact cut to :data:`MAX_FACT_CHARS`, lone surrogates replaced; None when absent or not text."""
        if value is None:
            return None
        if not isinstance(value, str):
            self._refuse(name)
            return None
        clean, replaced = sanitize(value[:MAX_FACT_CHARS])
        if replaced or len(value) > MAX_FACT_CHARS:
            self._refuse(name)
        return clean

    def tokens(self, name: str, value: object) -> int:
        """A token count in ``0 .. MAX_TOKEN_COUNT``; 0 (unknown) for anything else: negative, huge, a float,
        a boolean (``True`` is an ``int`` to Python) or a string."""
        if value is None:
            return 0
        if isinstance(value, int) and not isinstance(value, bool) and 0 <= value <= MAX_TOKEN_COUNT:
            return value
        self._refuse(name)
        return 0

    def _refuse(self, name: str) -> None:
        if name not in self.refused:
            self.refused.append(name)
