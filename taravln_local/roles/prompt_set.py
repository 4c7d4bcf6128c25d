"""The prompt files under ``prompts/`` loaded as one object, with the translator's assembly rule.

Prompts are data: the texts live in files (shipped in the wheel), this module only reads them and
concatenates the translator's parts as the paper defines it, τ_sys = τ_base ⊕ principles ⊕ τ_fmt,
with each of the five principles its own file so that any subset can be switched on (ablation).
Every file and every assembled prompt is hashed for ``results.json`` (``prompt_hashes``), so a
result always says which prompt texts produced it. See ``prompts/README.md`` for the layout.

    prompts = PromptSet()                           # the shipped prompts/ folder
    prompts.translator_system(["RM"])               # base + "Principle 1: Representational Movement" + format
    prompts.translator_system([])                   # base + format (no principles)
    prompts.navigator_system, prompts.stl_system
    prompts.hashes(["IR", "RM"])                    # {"translator/base.md": "ab12...", ..., "translator_system[IR,RM]": ...}
    prompts.translator_system(["RM"], vision=True)  # ... + the grounding rules (translator sees frame 0'0) + format
    prompts.verifier_system                         # IMAC's repair / check prompt (--method imac)
    prompts.hashes(["IR", "RM"], imac=True)         # ... plus "imac/system.md" and "verifier_system"

The IMAC prompt is hashed only for a run that uses it (``imac=True``), so adding it left every other run's
``prompt_hashes`` -- and with them its config hash -- as they were.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Sequence

from taravln_local.resources import resource_dir

#: The five translation principles in the paper's order (P1..P5).
PRINCIPLES = ("IR", "ER", "HL", "RR", "RM")

_BASE = "translator/base.md"
_INTRO = "translator/principles_intro.md"
_FORMAT = "translator/format.md"
_GROUNDING = "translator/grounding.md"
_STL = "stl/system.md"
_NAVIGATOR = "navigator/system.md"
_VERIFIER = "imac/system.md"
FILES = (_BASE, _INTRO, *(f"translator/principles/{p}.md" for p in PRINCIPLES), _FORMAT, _STL, _NAVIGATOR)
#: read like FILES, hashed only for a run whose translator sees frame 0'0 (so every other run keeps its hash)
VISION_FILES = (_GROUNDING,)
IMAC_FILES = (_VERIFIER,)  # read always, hashed only for --method imac


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def normalize_principles(principles: Sequence[str]) -> tuple[str, ...]:
    """Validate a subset of principle names (case-insensitive) and return it in paper order.

    ``"RM,IR"``-style strings must be split by the caller; duplicates and unknown names are errors,
    because an ablation that silently runs another subset would be mislabelled.
    """
    if isinstance(principles, str):
        raise TypeError("principles must be a sequence of names, e.g. ['IR', 'RM'], not a string")
    names = [p.strip().upper() for p in principles]
    unknown = [p for p in names if p not in PRINCIPLES]
    if unknown:
        raise ValueError(f"unknown translation principle(s) {unknown}; expected a subset of {PRINCIPLES}")
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate translation principle in {list(principles)}")
    return tuple(p for p in PRINCIPLES if p in names)


class PromptSet:
    """All prompt texts of one prompt folder (default: the shipped ``prompts/``), read once."""

    def __init__(self, root: str | Path | None = None):
        self.root = Path(root) if root is not None else resource_dir("prompts")
        self._raw: dict[str, bytes] = {}
        for rel in FILES + VISION_FILES + IMAC_FILES:
            path = self.root / rel
            if not path.is_file():
                raise FileNotFoundError(f"prompt file missing: {path}")
            self._raw[rel] = path.read_bytes()
        self.stl_system: str = self._text(_STL)
        self.navigator_system: str = self._text(_NAVIGATOR)
        self.verifier_system: str = self._text(_VERIFIER)

    def _text(self, rel: str) -> str:
        return self._raw[rel].decode("utf-8").strip()

    def principle(self, name: str) -> tuple[str, str]:
        """``(title, body)`` of one principle file: the first line is the title, the rest the body."""
        title, _, body = self._text(f"translator/principles/{name}.md").partition("\n")
        return title.strip(), body.strip()

    def translator_system(self, principles: Sequence[str], vision: bool = False) -> str:
        """τ_base ⊕ the enabled principles (paper order, numbered 1..k) ⊕ τ_fmt; ``vision`` (the translator
        sees frame 0'0, our extension) puts the grounding rules between the principles and τ_fmt."""
        blocks = [self._text(_BASE)]
        enabled = normalize_principles(principles)
        if enabled:
            blocks.append(self._text(_INTRO))
            for number, name in enumerate(enabled, start=1):
                title, body = self.principle(name)
                blocks.append(f"Principle {number}: {title}\n{body}")
        if vision:
            blocks.append(self._text(_GROUNDING))
        blocks.append(self._text(_FORMAT))
        return "\n\n".join(blocks)

    def hashes(self, principles: Sequence[str] | None = None, vision: bool = False, *,
               imac: bool = False) -> dict[str, str]:
        """SHA-256 of every prompt file (raw bytes) and of the assembled system prompts.

        ``principles`` picks the translator subset whose assembled prompt is hashed (default: all
        five); its key is ``translator_system[IR,ER,...]`` (``translator_system[]`` for none). ``vision``
        (``--translator_vision first_frame``) adds the grounding file and the assembled prompt the translator
        then reads, ``translator_vision_system[IR,...]``; without it neither is hashed, so a run whose
        translator reads text only keeps the hash it had before the vision translator existed.
        ``imac`` adds the IMAC verifier's file and prompt (``verifier_system``), last.
        """
        enabled = normalize_principles(PRINCIPLES if principles is None else principles)
        out = {rel: _sha256(self._raw[rel]) for rel in FILES + (VISION_FILES if vision else ())}
        out[f"translator_system[{','.join(enabled)}]"] = _sha256(self.translator_system(enabled).encode("utf-8"))
        if vision:
            out[f"translator_vision_system[{','.join(enabled)}]"] = _sha256(
                self.translator_system(enabled, vision=True).encode("utf-8"))
        out["stl_system"] = _sha256(self.stl_system.encode("utf-8"))
        out["navigator_system"] = _sha256(self.navigator_system.encode("utf-8"))
        if imac:
            out.update({rel: _sha256(self._raw[rel]) for rel in IMAC_FILES})
            out["verifier_system"] = _sha256(self.verifier_system.encode("utf-8"))
        return out
