"""A2A-MI copies of the demo instructions: one injected mistake each, which frame 0'0 contradicts.

IMAC-AgriVLN's A2A-MI adds ``MIa``, ``MIn`` and ``MIv`` to each ``info.json``: the instruction with one
mistake injected. Its public README names the fields by letter only, so the class behind each letter is
this demo's own choice (docs/evaluator.md §5.2):

- ``MIa`` -- an *attribute* mistake: the landmark's colour is wrong ("the blue barrel" for the red one);
- ``MIn`` -- a *noun* mistake: the object named is not the one there ("the red tractor" for the barrel);
- ``MIv`` -- a *direction* mistake: the turn goes the wrong way ("turn left" where the landmark is right).

Every mistake is about a landmark the renderer draws in frame 0'0 (:mod:`.render`: each landmark is a
flat block in its own colour, placed where the script leads), so a model that looks at the first frame
can see it: the block has the true colour, no block looks like the object named, and the turn's
landmark stands on the side the clean instruction turns to (a test checks each on the drawn world).
The same substitution applied to the reference translation gives what a translator that reads only text
answers: it cannot see the mistake, so its translation keeps it.

    >>> m = demo_mistakes(DEMO_EPISODES[0])["MIa"]
    >>> m.wrong, m.clean, m.landmark
    ('blue barrel', 'red barrel', 'red barrel')
    >>> m.instruction[:62]
    'Uh, good morning! So, um, turn right to face the blue barrel, '
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from taravln_local.actions import LEFT_ROTATE, RIGHT_ROTATE
from taravln_local.data.instructions import DEMO_EPISODES, DemoEpisode

#: field -> the class of mistake it carries (our demo's choice; IMAC's README gives no classes)
MISTAKE_CLASSES = {"MIa": "attribute (colour)", "MIn": "noun (object)", "MIv": "direction (turn side)"}
MISTAKE_FIELDS = tuple(MISTAKE_CLASSES)

# episode -> (wrong colour of the first landmark, wrong noun for it, the words of the first turn's clause
# whose "left" / "right" are swapped). The wrong colour is none the episode shows or says; the wrong noun
# is nothing the scene holds and nothing shaped like the drawn block.
_CHOICES: dict[str, tuple[str, str, str]] = {
    "farm_1": ("blue", "tractor", "turn right to face the red barrel"),
    "farm_2": ("purple", "scarecrow", "Then left rotate... no, sorry, right rotate to face the yellow pump"),
    "greenhouse_1": ("cyan", "hose reel", "Right rotate to face the orange sprayer, no, no, left rotate"),
    "greenhouse_2": ("red", "ladder", "then turn left to face the purple crate"),
    "forest_1": ("purple", "log pile", "rotate left to face the orange marker post"),
    "forest_2": ("yellow", "tree stump", "First turn right to face the red flag"),
    "mountain_1": ("cyan", "bench", "Rotate right until you face the yellow sign board"),
    "mountain_2": ("purple", "hut", "then left rotate, no, right rotate to face the cyan weather station"),
    "garden_1": ("orange", "fountain", "Turn left to face the purple flower pot"),
    "garden_2": ("yellow", "wheelbarrow", "turn left to face the blue watering can"),
    "village_1": ("red", "bicycle", "Turn right to face the yellow... no, the cyan mailbox"),
    "village_2": ("purple", "fountain", "then turn left to face the blue door"),
}
_SIDES = {"left": "right", "right": "left", "Left": "Right", "Right": "Left"}


@dataclass(frozen=True)
class DemoMistake:
    """One mistake-injected copy of an episode's instruction, and what frame 0'0 shows instead."""

    field: str  # MIa | MIn | MIv
    landmark: str  # the landmark the mistake is about, as the clean instruction names it
    clean: str  # the clean words the mistake replaced ("red barrel", "barrel", "right")
    wrong: str  # what the mistaken copy says instead ("blue barrel", "tractor", "left")
    instruction: str  # the mistaken instruction (info.json's MIa / MIn / MIv)
    translation: str  # the reference translation with the same mistake (a text-only translator's answer)
    span: str  # the words of the mistaken instruction that carry the mistake (what a repair reports)
    side: str | None = None  # MIv: the side the landmark stands on in frame 0'0 ("left" / "right")


def _replace(text: str, old: str, new: str, what: str, whole_words: bool = True) -> str:
    """Every (whole-word) ``old`` in ``text`` by ``new``; a substitution that changes nothing is a bug here."""
    out = re.sub(rf"(?<![A-Za-z]){re.escape(old)}\b", new, text) if whole_words else text.replace(old, new)
    if out == text:
        raise ValueError(f"demo mistake: {old!r} not found in the {what}")
    return out


def _swap_sides(text: str) -> str:
    return re.sub(r"\b(left|right|Left|Right)\b", lambda m: _SIDES[m.group(1)], text)


def first_turn(ep: DemoEpisode) -> tuple[str, str]:
    """``(side, landmark name)`` of the episode's first rotation: the turn MIv gets wrong."""
    for st in ep.subtasks:
        for action, _ in st.script:
            if action in (LEFT_ROTATE, RIGHT_ROTATE):
                return ("left" if action == LEFT_ROTATE else "right"), st.target.name
    raise ValueError(f"{ep.episode_id}: no rotation to get wrong")


def demo_mistakes(ep: DemoEpisode) -> dict[str, DemoMistake]:
    """The three mistake-injected copies of one demo episode, by field."""
    colour, noun, clause = _CHOICES[ep.episode_id]
    name = ep.subtasks[0].target.name  # the first landmark: drawn in frame 0'0 in every episode
    true_colour, true_noun = name.split(" ", 1)
    wrong_name = f"{colour} {true_noun}"
    out = {"MIa": DemoMistake("MIa", name, name, wrong_name,
                              _replace(ep.instruction, name, wrong_name, "instruction"),
                              _replace(ep.translation, name, wrong_name, "translation"), wrong_name)}
    out["MIn"] = DemoMistake("MIn", name, true_noun, noun,
                             _replace(ep.instruction, true_noun, noun, "instruction"),
                             _replace(ep.translation, true_noun, noun, "translation"), f"{true_colour} {noun}")
    side, target = first_turn(ep)
    wrong_side = _SIDES[side]
    translation = _replace(ep.translation, f"eep {side} rotating until the {target}",  # Keep / keep
                           f"eep {wrong_side} rotating until the {target}", "translation", whole_words=False)
    out["MIv"] = DemoMistake("MIv", target, side, wrong_side,
                             _replace(ep.instruction, clause, _swap_sides(clause), "instruction"),
                             translation, _swap_sides(clause), side=side)
    return out


#: episode id -> field -> its mistake, for every demo episode
DEMO_MISTAKES: dict[str, dict[str, DemoMistake]] = {ep.episode_id: demo_mistakes(ep) for ep in DEMO_EPISODES}
