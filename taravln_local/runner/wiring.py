"""A run's config turned into what the episode loop needs: its :class:`~taravln_local.runner.loop.Stages`,
the function that loads an episode, and the BERTScore encoder (with the ``bertscore`` block of the results).

Everything that depends on the protocol, its variant (the evaluator revision: decide horizon, missing-state
rule, docs/evaluator.md section 5) and the stage switches is decided here, once, so the loop only runs:

    parts = wire_loop(cfg, plan.root, plan.prompts, backends)
    Runner(parts.stages, cfg.batch_size, on_record).run(episode_ids, load=parts.load)
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, Callable

from taravln_local.answer_grammar import ANSWER_FORMATS
from taravln_local.backends.base import GenerationConfig
from taravln_local.bertscore import ScorerSource, scorer_for_run
from taravln_local.config.run_config import RunConfig
from taravln_local.data.episode import Episode
from taravln_local.data.load import load_episode
from taravln_local.data.validate import check_frame_readable
from taravln_local.guided_budget import budget_line, over_budget
from taravln_local.protocol.revisions import revision
from taravln_local.roles.navigator import Navigator
from taravln_local.roles.prompt_set import PromptSet
from taravln_local.roles.subtask_state import SubtaskTracker
from taravln_local.roles.subtasks import SubtaskListBuilder
from taravln_local.roles.translator import FIRST_FRAME, Translator
from taravln_local.runner.backend_pair import BackendPair
from taravln_local.config.methods import IMAC
from taravln_local.roles.verifier import Verifier
from taravln_local.runner.episode_stages import Stages
from taravln_local.stages import CHECK, DECIDE, REPAIR, STL, TRANSLATE

log = logging.getLogger(__name__)


@dataclass
class LoopParts:
    """What :func:`wire_loop` gives: the loop's stages, its episode loader, and the results' bertscore block."""

    stages: Stages
    load: Callable[[str], Episode]
    bertscore: dict[str, Any]


def generation_configs(cfg: RunConfig) -> dict[str, GenerationConfig]:
    """Per stage: its role's ``--gen_kwargs`` (token budget, sampling), the seed (the role's, else the run's),
    and with ``--guided`` the stage's answer grammar. IMAC's repair and check are the VLM's calls: they take
    the navigator's ``--gen_kwargs``, budget included (docs/evaluator.md §5.4)."""
    settings = {TRANSLATE: cfg.llm_gen_kwargs, STL: cfg.llm_gen_kwargs, DECIDE: cfg.gen_kwargs}
    if cfg.method == IMAC:
        settings.update({REPAIR: cfg.gen_kwargs, CHECK: cfg.gen_kwargs})
    return {stage: GenerationConfig(**{**gen.settings(), "seed": cfg.seed if gen.seed is None else gen.seed},
                                    answer_format=ANSWER_FORMATS[stage] if cfg.guided else None)
            for stage, gen in settings.items()}


def wire_loop(cfg: RunConfig, root: Path, prompts: PromptSet, backends: BackendPair,
              bertscorers: ScorerSource | None = None) -> LoopParts:
    """The loop's parts for ``cfg`` over the dataset at ``root``; ``bertscorers`` loads the encoder (default:
    ``bertscore.load_bertscorer``; a sweep passes its shared cache)."""
    mode, rev = cfg.protocol, revision(cfg.protocol_variant)
    translator = Translator(prompts, cfg.principle_list, mode, vision=cfg.translator_vision == FIRST_FRAME) \
        if cfg.translator else None
    verifier = Verifier(prompts, mode) if cfg.method == IMAC and backends.llm is not None else None
    uses_translator = backends.llm is not None and translator is not None
    # the repaired instruction is scored as a translation is (after_instruction against the one read); an A2A-MI
    # run with neither still scores the mistaken instruction against the clean one (bertscore_f1_mistaken)
    scores_text = uses_translator or verifier is not None or (
        backends.llm is not None and cfg.instruction_field != "instruction")
    bertscorer, bertscore_info = scorer_for_run(scores_text, cfg.bertscore, cfg.bertscore_model,
                                                cfg.bertscore_layers, bertscorers)
    stages = Stages(
        navigator_backend=backends.navigator, llm_backend=backends.llm,
        translator=translator if backends.llm is not None else None,
        stl_builder=SubtaskListBuilder(prompts, mode), navigator=Navigator(prompts, mode),
        tracker_factory=lambda stl, eid: SubtaskTracker(stl, mode, episode_id=eid, none_keeps=rev.state_none_keeps),
        check_frame=partial(check_frame_readable, root=root, follow_links=cfg.follow_links),
        generation=generation_configs(cfg),
        protocol=cfg.protocol, variant=cfg.protocol_variant, early_stop=cfg.early_stop,
        bertscorer=bertscorer, complexity=cfg.complexity, stl_fallback=cfg.stl_fallback, verifier=verifier,
    )
    load = partial(load_episode, root, strict=mode == "corrected", follow_links=cfg.follow_links,
                   horizon=rev.horizon, instruction_field=cfg.instruction_field)
    if cfg.guided:
        used = ({DECIDE} | ({STL} if backends.llm is not None else set()) | ({TRANSLATE} if uses_translator else set())
                | ({REPAIR, CHECK} if verifier is not None else set()))
        _warn_over_budget(stages.generation, used)
    return LoopParts(stages, load, bertscore_info)


def _warn_over_budget(generation: dict[str, GenerationConfig], used: set[str]) -> None:
    """One warning per stage whose grammar's longest answer may not fit its token budget (:mod:`guided_budget`)."""
    over = over_budget({stage: generation[stage].max_new_tokens for stage in sorted(used)})
    for stage, numbers in over.items():
        log.warning(budget_line({stage: numbers}))
