"""Our :class:`~taravln_local.backends.base.GenerationConfig` as vLLM ``SamplingParams``, one per request.

Decoding as ``hf`` decodes: greedy (``temperature 0``) unless the run samples; a sampled request carries its
own seed (``GenerationConfig.request_seed``: from the run's seed and the conversation's episode, stage and
step), so its answer does not depend on which requests share the engine's batch with it; ``top_k`` None or 0
and ``top_p`` 1.0 filter nothing; an unset ``repetition_penalty`` is the checkpoint's (its
``generation_config.json``, as ``hf`` keeps it), else none. With ``--guided on`` the answer is held to its
stage's grammar through ``StructuredOutputsParams(regex=...)`` (:mod:`taravln_local.answer_grammar`), the
regex a vLLM server gets in ``structured_outputs``.

    params = sampling_params(GenerationConfig(max_new_tokens=64, answer_format=ANSWER_FORMATS["decide"]),
                             seed=None, checkpoint_repetition_penalty=None)
    params.structured_outputs.regex     # '(<thought>[^<>]{1,120}</thought>\\n)?<action>...'

``settings(...)`` is the same thing as a plain dict (no vllm import): what the tests and first_requests.json read.
"""

from __future__ import annotations

from typing import Any

from taravln_local.backends.base import GenerationConfig


def settings(gen: GenerationConfig, seed: int | None, checkpoint_repetition_penalty: float | None) -> dict[str, Any]:
    """The ``SamplingParams`` keyword arguments of one request (``structured_outputs`` as its regex)."""
    kw: dict[str, Any] = {"max_tokens": gen.max_new_tokens, "temperature": 0.0}
    if gen.sampled:
        kw.update(temperature=gen.temperature, top_p=gen.top_p, top_k=gen.top_k or 0, seed=seed)
    penalty = gen.repetition_penalty if gen.repetition_penalty is not None else checkpoint_repetition_penalty
    if penalty is not None:
        kw["repetition_penalty"] = float(penalty)
    if gen.answer_format is not None:
        kw["structured_outputs"] = {"regex": gen.answer_format.regex()}
    return kw


def sampling_params(gen: GenerationConfig, seed: int | None, checkpoint_repetition_penalty: float | None) -> Any:
    """``vllm.SamplingParams`` for one request (see :func:`settings`)."""
    from vllm import SamplingParams
    from vllm.sampling_params import StructuredOutputsParams

    kw = settings(gen, seed, checkpoint_repetition_penalty)
    if "structured_outputs" in kw:
        kw["structured_outputs"] = StructuredOutputsParams(**kw["structured_outputs"])
    return SamplingParams(**kw)
