"""The model roles -- translator, subtask-list builder, navigator, and IMAC's verifier -- and the subtask states.

Each role is a thin object: prompt files in (:class:`PromptSet`), a :class:`~taravln_local.messages.Conversation`
out, and a parser from the model's raw text to a small result. No role calls a model or imports
torch; the runner sends the conversations through a backend. ``mode`` is ``"faithful"`` (the
authors' parsing, quirks included) or ``"corrected"`` (see each module's docstring).

    prompts = PromptSet()
    translator = Translator(prompts, PRINCIPLES)
    stl = SubtaskListBuilder(prompts).parse(stl_answer)
    tracker = SubtaskTracker(stl)
    conv = Navigator(prompts).conversation("farm_1", "0'0", tracker.merged("0'0"), frame_path)
"""

from taravln_local.actions import ACTIONS, STATES
from taravln_local.roles.navigator import Decision, Navigator
from taravln_local.roles.prompt_set import PRINCIPLES, PromptSet
from taravln_local.roles.subtask_state import SubtaskTracker
from taravln_local.roles.subtasks import SubtaskListBuilder
from taravln_local.roles.tags import MODES
from taravln_local.roles.translator import Translation, Translator
from taravln_local.roles.verifier import Verdict, Verifier

__all__ = [
    "ACTIONS",
    "MODES",
    "PRINCIPLES",
    "STATES",
    "Decision",
    "Navigator",
    "PromptSet",
    "SubtaskListBuilder",
    "SubtaskTracker",
    "Translation",
    "Translator",
    "Verdict",
    "Verifier",
]
