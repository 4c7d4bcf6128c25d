"""What the episode loop is given to turn an episode into a record: backends, roles and the run's settings.

Built once per run (``commands/run_command.py``) and read by the loop (:mod:`.loop`) and by the stages before the
first frame (:mod:`.language_stages`); kept apart from both so that neither imports the other for it.

    stages = Stages(navigator_backend=backend, llm_backend=backend, translator=None, stl_builder=builder,
                    navigator=navigator, tracker_factory=make_tracker, check_frame=check, generation=budgets)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from taravln_local.backends.base import Backend, GenerationConfig
from taravln_local.bertscore import BertScorer
from taravln_local.roles.navigator import Navigator
from taravln_local.roles.subtask_state import SubtaskTracker
from taravln_local.roles.subtasks import SubtaskListBuilder
from taravln_local.roles.translator import Translator
from taravln_local.roles.verifier import Verifier


@dataclass
class Stages:
    """Everything the loop needs to turn an episode into a record."""

    navigator_backend: Backend
    llm_backend: Backend | None  # None for action policies (Random / Fixed)
    translator: Translator | None  # None with --translator off, or for a policy
    stl_builder: SubtaskListBuilder
    navigator: Navigator
    tracker_factory: Callable[[list[dict], str], SubtaskTracker]  # (subtask list, episode id) -> tracker
    check_frame: Callable[[Path], None]  # raises EpisodeAborted for a frame that cannot be sent
    generation: dict[str, GenerationConfig]  # per stage: budget, seed, and the answer grammar when guided
    protocol: str = "faithful"
    variant: str = "tara"
    early_stop: bool = True
    bertscorer: BertScorer | None = None
    complexity: str = "auto"
    stl_fallback: str = "abort"  # "single": an unparsable subtask list becomes one subtask
    verifier: Verifier | None = None  # --method imac: the repair before the subtask list, the check per frame
