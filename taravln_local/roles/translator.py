"""The instruction translator (T-araVLN's new module): spoken instruction in, formal instruction out.

The conversation is the authors' shape exactly -- system = τ_sys for the enabled principles, user =
``<before_instruction> {instruction} </before_instruction>`` -- and the answer is read the authors'
way in ``faithful`` mode (docs/evaluator.md §3.1), quirks included, because the cleaned text is what the
subtask-list builder receives and so changes every later number:

* the first ``<thought>`` / ``<after_instruction>`` wins (DOTALL, case-insensitive); a missing tag is ``''``;
* ``clean()`` then strips, joins lines, drops *every* leading non-letter (``'123'`` -> ``'.'``,
  ``'1. Walk.\\n2. Stop!'`` -> ``'Walk. 2. Stop!'``) and appends ``'.'`` unless the text ends in
  ``.!?`` -- so ``''`` becomes ``'.'`` and ``'"Reach her."'`` becomes ``'Reach her.".'``.

``corrected`` mode first removes ``<think>`` blocks, then cleans without those artefacts: only list
markers (``1.``, ``-``, ``*``, ``•``) are dropped at the start, a wrapping pair of quotes is removed, a
final ``.!?`` may be followed by closing quotes or brackets, and an empty translation stays ``''``
(``parsed`` is False; the caller decides what to fall back to).

    translator = Translator(PromptSet(), ["IR", "ER", "HL", "RR", "RM"])
    conv = translator.conversation("farm_1", "Hi! Go forward to the shed, thanks.")
    t = translator.parse("<thought>drop greeting</thought><after_instruction>Go forward to the shed.</after_instruction>")
    t.after_instruction, t.parsed     # ('Go forward to the shed.', True)

    seeing = Translator(PromptSet(), PRINCIPLES, vision=True)   # --translator_vision first_frame
    conv = seeing.conversation("farm_1", "Go to the blue gate.", episode.frame_path(TRANSLATOR_FRAME))
    [image] = conv.images                                       # the answer is parsed the same way
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from taravln_local.messages import Conversation, ImagePart, TextPart
from taravln_local.roles.prompt_set import PromptSet, normalize_principles
from taravln_local.roles.tags import check_mode, first_tag, strip_think
from taravln_local.stages import TRANSLATE


@dataclass
class Translation:
    after_instruction: str
    thought: str
    parsed: bool  # False when the <after_instruction> tag was missing
    raw: str


_SPACE_RUN = re.compile(r"\s+")


def join_lines(s: str) -> str:
    """``re.sub(r"\\s*\\n\\s*", " ", s)`` in linear time: every whitespace run that holds a newline becomes
    one space. (The pattern itself retries from every character of a run without a newline: quadratic,
    1.0 s for 32,000 spaces.) Equal because a match needs a newline inside a whitespace run, so none
    starts in a run without one, and one that starts at a run's first character covers it to its end
    (greedy ``\\s*``, back to the run's last newline, ``\\s*`` again). A test compares the two on random text.
    """
    return _SPACE_RUN.sub(lambda run: " " if "\n" in run.group() else run.group(), s)


def clean_faithful(s: str) -> str:
    """The authors' ``clean()``, step for step (docs/evaluator.md §3.1)."""
    s = s.strip()
    s = join_lines(s)
    s = re.sub(r"^[^a-zA-Z]+", "", s)
    if not re.match(r".*[\.\!\?]$", s):
        s += "."
    return s


_LIST_MARKER = re.compile(r"^(?:(?:\d+[.)]|[-*•])\s+)+")
_QUOTE_PAIRS = {'"': '"', "“": "”", "'": "'", "‘": "’", "`": "`"}
_ENDS_SENTENCE = re.compile(r"[.!?][\"'”’)\]]*$")


def clean_corrected(s: str) -> str:
    """``clean()`` without its artefacts: keeps leading numbers, unwraps quotes, '' stays ''."""
    s = join_lines(s.strip())
    s = _LIST_MARKER.sub("", s)
    start, end = 0, len(s)  # unwrap quotes by moving two ends: slicing each time was quadratic
    while end - start >= 2 and _QUOTE_PAIRS.get(s[start]) == s[end - 1]:
        start, end = start + 1, end - 1
        while start < end and s[start].isspace():  # what str.strip() removes
            start += 1
        while end > start and s[end - 1].isspace():
            end -= 1
    s = s[start:end]
    if s and not _ENDS_SENTENCE.search(s):
        s += "."
    return s


#: ``--translator_vision``: the translator reads text only (the paper's), or also the episode's first frame
OFF, FIRST_FRAME = "off", "first_frame"
VISION_MODES = (OFF, FIRST_FRAME)
#: the frame a seeing translator (and IMAC's repair, runner/language_stages.py) is shown: where the robot stands
#: before its first action
TRANSLATOR_FRAME = "0'0"


class Translator:
    """``vision``: the translator sees frame 0'0 (our extension, ``--translator_vision first_frame``): its system
    prompt adds the grounding rules and its user turn carries the frame after the same text."""

    def __init__(self, prompts: PromptSet, principles: Sequence[str], mode: str = "faithful", vision: bool = False):
        self.mode = check_mode(mode)
        self.principles = normalize_principles(principles)
        self.vision = vision
        self.system = prompts.translator_system(self.principles, vision=vision)

    def conversation(self, episode_id: str, instruction: str, frame_path: Path | None = None) -> Conversation:
        """The translation request; a seeing translator must be given its frame, a text one none."""
        if self.vision != (frame_path is not None):
            raise ValueError("a seeing translator needs frame 0'0, a text translator takes no image"
                             if self.vision else "this translator reads text only: no frame")
        text = f"<before_instruction> {instruction} </before_instruction>"
        return Conversation(
            system=self.system,
            # static text first, the image last (as the navigator's), so the system turn stays a shared prefix
            user=[TextPart(text), ImagePart(Path(frame_path))] if frame_path is not None else text,
            meta={"stage": TRANSLATE, "episode_id": episode_id},
        )

    def parse(self, text: str) -> Translation:
        if self.mode == "faithful":
            body, clean = text, clean_faithful
        else:
            body, clean = strip_think(text), clean_corrected
        thought = first_tag(body, "thought", padded=False, ignore_case=True)
        after = first_tag(body, "after_instruction", padded=False, ignore_case=True)
        return Translation(
            after_instruction=clean(after or ""),
            thought=clean(thought or ""),
            parsed=after is not None,
            raw=text,
        )
