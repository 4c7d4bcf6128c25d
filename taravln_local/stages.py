"""The stages of an episode, by the one name every part of the package uses for them.

``translate`` (the LLM rewrites the instruction), ``stl`` (the LLM builds the subtask list) and
``decide`` (the VLM picks one action per frame); with ``--method imac`` two more, both served by the VLM:
``repair`` (the instruction checked against frame 0'0 before the subtask list) and ``check`` (the current
subtask checked against each decided frame, before the decision; :mod:`taravln_local.roles.verifier`). The same names key the latency profile
(``results.json`` ``profile``), tag every :class:`~taravln_local.messages.Conversation`
(``meta["stage"]``), tell a backend which models to load, and say where an episode was aborted
(``EpisodeRecord.abort_stage``, which adds ``load`` and ``score`` before and after them).

The *roles* are the objects that play the stages (``Translator``, ``SubtaskListBuilder``,
``Navigator`` in :mod:`taravln_local.roles`); model cards say which role a model is made for.

    >>> STAGES, sorted(LANGUAGE_STAGES), IMAC_STAGES
    (('translate', 'stl', 'decide'), ['stl', 'translate'], ('repair', 'check'))

``STAGES`` are the three every run has (and every profile lists); ``IMAC_STAGES`` appear in a run's profile,
calls and records only when the run makes them, so the files of every other run stay as they were.
"""

from __future__ import annotations

TRANSLATE = "translate"
STL = "stl"
DECIDE = "decide"
REPAIR = "repair"
CHECK = "check"
STAGES = (TRANSLATE, STL, DECIDE)
IMAC_STAGES = (REPAIR, CHECK)  # IMAC-AgriVLN's instruction and subtask checks (--method imac)
ALL_STAGES = STAGES + IMAC_STAGES
LANGUAGE_STAGES = frozenset({TRANSLATE, STL})  # served by the LLM (``llm=``, or ``--llm_model``)
# stages whose every conversation carries a frame: always served by the VLM (``vlm=``, the navigator's model);
# translate joins them per run with --translator_vision first_frame (``backends/routing.py``)
VLM_STAGES = frozenset({DECIDE, REPAIR, CHECK})

# --stl_fallback: an unusable subtask list drops the episode (as upstream), or becomes one subtask
STL_FALLBACKS = ("abort", "single")

# where an episode can be aborted: before its stages, in one of them, or when it is scored
LOAD = "load"
SCORE = "score"
ABORT_STAGES = (LOAD,) + STAGES + (SCORE,) + IMAC_STAGES
