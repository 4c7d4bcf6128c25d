"""Which of a backend's two models answers a conversation: its language model or its vision model.

A backend may hold two models, ``llm=`` (translator and subtask list) and ``vlm=`` (navigator). Which one answers
is decided per conversation, not per backend: a conversation that carries an image goes to the vision model, one
without goes by its stage (the language stages to the LLM, every other stage to the VLM). So the same backend can
answer a text-only translation for one variant of a sweep and a translation that sees frame 0'0 for the next
(``--translator_vision first_frame``), each by the right model.

Which models a backend *loads* follows from the stages it is created for and its ``vision_stages``: the stages
whose conversations carry an image, :data:`~taravln_local.stages.VLM_STAGES` always (decide) and the ones a run
adds (translate with ``--translator_vision first_frame``). A stage that carries an image and is also a language
stage is served by ``vlm=`` when the backend has one, else by its ``llm=``, which must then be an
image-text-to-text model itself (the backend checks that when it loads).

    seeing_stages(frozenset({"translate", "stl", "decide"}), frozenset({"decide", "translate"}))
    # frozenset({'decide', 'translate'})
    slot_for("translate", carries_image=True, has_vlm=False)    # 'llm' (an image-text-to-text llm=)
    slot_for("translate", carries_image=False, has_vlm=True)    # 'llm'
    slot_for("decide", carries_image=True, has_vlm=True)        # 'vlm'
"""

from __future__ import annotations

from taravln_local.stages import LANGUAGE_STAGES, VLM_STAGES

LLM, VLM = "llm", "vlm"


def seeing_stages(stages: frozenset[str], vision_stages: frozenset[str]) -> frozenset[str]:
    """The stages of ``stages`` whose conversations carry an image: the VLM stages and ``vision_stages``."""
    return frozenset(stages) & (VLM_STAGES | frozenset(vision_stages))


def slot_for(stage: str, carries_image: bool, has_vlm: bool) -> str:
    """``"llm"`` or ``"vlm"``: the model that answers one conversation of ``stage`` (module docstring)."""
    if carries_image and (has_vlm or stage not in LANGUAGE_STAGES):
        return VLM
    return LLM if stage in LANGUAGE_STAGES else VLM
