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

from typing import NamedTuple, Sequence

from taravln_local.errors import BackendError
from taravln_local.messages import Conversation
from taravln_local.stages import ALL_STAGES, LANGUAGE_STAGES, VLM_STAGES

LLM, VLM = "llm", "vlm"


def seeing_stages(stages: frozenset[str], vision_stages: frozenset[str]) -> frozenset[str]:
    """The stages of ``stages`` whose conversations carry an image: the VLM stages and ``vision_stages``."""
    return frozenset(stages) & (VLM_STAGES | frozenset(vision_stages))


def slot_for(stage: str, carries_image: bool, has_vlm: bool) -> str:
    """``"llm"`` or ``"vlm"``: the model that answers one conversation of ``stage`` (module docstring)."""
    if carries_image and (has_vlm or stage not in LANGUAGE_STAGES):
        return VLM
    return LLM if stage in LANGUAGE_STAGES else VLM


class SlotPlan(NamedTuple):
    """What a two-model backend (``hf``, ``vllm``) loads for its stages: which slot answers each stage that sees
    a frame, and whether ``llm=`` / ``vlm=`` are needed at all."""

    image_slots: dict[str, str]  # stage -> "llm" | "vlm", for the stages whose conversations carry an image
    need_llm: bool
    need_vlm: bool


def plan_slots(backend: str, args: dict[str, str], stages: frozenset[str],
               vision_stages: frozenset[str]) -> SlotPlan:
    """The slots ``stages`` need (``vision_stages``: the stages that see a frame); a stage that is not one of
    ours, or a needed model that ``args`` does not name, is one line."""
    unknown = set(stages) - set(ALL_STAGES)
    if unknown:
        raise BackendError(f"{backend}: unknown stages {sorted(unknown)}; stages are {', '.join(ALL_STAGES)}")
    image_slots = {stage: slot_for(stage, True, bool(args.get(VLM))) for stage in seeing_stages(stages,
                                                                                              vision_stages)}
    plan = SlotPlan(image_slots, bool(stages & LANGUAGE_STAGES),
                    VLM in image_slots.values() or bool(stages - LANGUAGE_STAGES))
    if plan.need_llm and not args.get(LLM):
        raise BackendError(f"{backend}: the translate / stl stages need llm=<model> (it may equal vlm=)")
    if plan.need_vlm and not args.get(VLM):
        raise BackendError(f"{backend}: the navigator (decide) needs vlm=<model>")
    return plan


def text_slots(stages: frozenset[str], has_vlm: bool) -> dict[str, str]:
    """stage -> the slot answering its conversations without an image."""
    return {stage: slot_for(stage, False, has_vlm) for stage in stages}


def batch_route(backend: str, conversations: Sequence[Conversation]) -> tuple[str, bool]:
    """``(stage, carries_image)`` of one ``chat()`` batch, which must not mix stages, nor conversations with and
    without an image (each batch goes to one model)."""
    stages = {c.meta.get("stage") for c in conversations}
    if len(stages) != 1:
        raise BackendError(f"{backend}: one chat() call must not mix stages, got {sorted(map(str, stages))}")
    seeing = {bool(c.images) for c in conversations}
    if len(seeing) != 1:
        raise BackendError(f"{backend}: one chat() call must not mix conversations with and without an image")
    return stages.pop(), seeing.pop()


def pick_slot(backend: str, stage: str, carries_image: bool | None, slots: dict[str, str],
              image_slots: dict[str, str]) -> str:
    """The slot answering ``stage`` (``carries_image`` None: the stage's image slot when the backend was made
    to see images for it, else its text slot); a stage the backend was not made for is one line."""
    if carries_image is None:
        carries_image = stage in image_slots
    slot = (image_slots if carries_image else slots).get(stage)
    if slot is None:
        served = sorted(image_slots if carries_image else slots)
        what = "with an image " if carries_image and stage in slots else ""
        raise BackendError(f"{backend}: stage {stage!r} {what}was not requested when the backend was created "
                           f"(serving {', '.join(served) or 'nothing'})")
    return slot
