"""Answers a sweep has already computed, reused instead of asked again: translations and subtask lists.

The rows of an experiment share much of their language work: the AgriVLN row and the "no translator" row of
the principle ablation build the same subtask lists from the same instructions; two rows that differ only in
the protocol variant translate every instruction the same way. :class:`CachingBackend` wraps a backend at the
protocol seam (``base.Backend``) so that such an answer is computed once per sweep.

What an answer is keyed on -- everything that decides it, and nothing else:

- the stage (``translate`` / ``stl``; ``decide`` is never cached: one decision per frame is never repeated),
- the whole conversation: system turn (it holds the principle prompt, so the principle set and the prompt
  version are in it), user turn, and ``meta`` (the episode id: a backend may answer by it, as ``replay`` does),
- the backend's ``describe()`` as it was when the wrapper was made (model ids, dtype, quantization, ...).
  Taken once: some figures in it change while it runs (the hf grammar compile time, a settled out-of-memory
  batch size), and a key that changes with them would never hit,
- the ``GenerationConfig``: token budget, answer grammar, and every sampling setting with the seed
  (``to_dict()`` holds each field, so a sampled answer is never served for a greedy request or another seed).
  A greedy request's seed is left out: it changes no greedy answer, and leaving it out lets the repeats of a
  sweep (``seeds``, one run per seed) share their greedy translations and subtask lists.

A sampled answer is cached too: its seed is derived from (seed, episode, stage, step)
(:mod:`taravln_local.backends.sample_seeds`), all in the key, so asking again would draw the same answer: reusing it
changes nothing but the time. An answer the backend gave up on (``error`` set) is not cached, so a later variant asks again.

A reused answer is a copy of the first one with ``extra["cached"] = True`` (recorded with the episode, see
``record.GENERATION_FACTS``) and ``latency_s = 0``; the profiler leaves it out of the stage's calls, tokens
and latencies and counts it as ``cached_calls`` (``profiling.py``), so a reused answer never looks like a
model call that took no time.

    cache = AnswerCache()
    llm = CachingBackend(create_backend("hf", {"llm": "qwen2.5-7b-instruct"}, LANGUAGE_STAGES), cache)
    llm.chat(translate_conversations, gen)      # asks the model
    llm.chat(translate_conversations, gen)      # the same answers, extra["cached"] == True, no model call

Within one ``chat`` call nothing is deduplicated: the first variant's batches are the batches a plain
``run`` sends. A greedy batched answer can differ in the last bits from the same prompt in another batch;
a reused answer is the one the first variant got, which is why the cache lives for one sweep only.
"""

from __future__ import annotations

import copy
import hashlib
import json
from typing import Any, Mapping

from taravln_local.backends.base import Backend, Generation, GenerationConfig
from taravln_local.messages import Conversation, ImagePart
from taravln_local.stages import LANGUAGE_STAGES

#: extra keys that describe how the first answer was *computed*, not the answer: not copied
_COMPUTATION_ONLY = ("timing", "latency_amortized", "engine_metrics")


class AnswerCache:
    """The answers of one sweep, by key; shared by every :class:`CachingBackend` of the sweep."""

    def __init__(self) -> None:
        self._answers: dict[str, Generation] = {}

    def get(self, key: str) -> Generation | None:
        return self._answers.get(key)

    def put(self, key: str, generation: Generation) -> None:
        # a snapshot: the runner cleans the text and the profiler fills in latencies on the object it got
        self._answers[key] = copy.deepcopy(generation)


def _part(part: Any) -> Any:
    return {"image": str(part.path)} if isinstance(part, ImagePart) else part.text


def conversation_key(stage: str, conv: Conversation, backend: Any, generation: GenerationConfig) -> str:
    """The cache key (a hex digest) of one conversation for one backend identity and one decoding setting."""
    decoding = generation.to_dict()
    if not generation.sampled:
        decoding.pop("seed")  # see the module docstring: no greedy answer depends on it
    blob = {"stage": stage, "system": conv.system, "user": [_part(p) for p in conv.user_parts],
            "meta": conv.meta, "backend": backend, "generation": decoding}
    return hashlib.sha256(json.dumps(blob, sort_keys=True, default=str).encode()).hexdigest()


def reused(generation: Generation) -> Generation:
    """A copy of a cached answer, marked as such; it took no model time."""
    out = copy.deepcopy(generation)
    for key in _COMPUTATION_ONLY:
        out.extra.pop(key, None)
    out.extra["cached"] = True
    out.latency_s = 0.0
    return out


class CachingBackend:
    """A backend whose translate / stl answers are reused within a sweep (see the module docstring).

    Everything else is the wrapped backend's: ``name``, ``needs_language``, ``describe()``, ``close()``.
    """

    def __init__(self, inner: Backend, cache: AnswerCache, stages: frozenset[str] = LANGUAGE_STAGES):
        self.inner = inner
        self.cache = cache
        self.stages = frozenset(stages)
        self.name = inner.name
        self.needs_language = inner.needs_language
        self._identity = inner.describe()  # see the module docstring: taken once

    def chat(self, conversations: list[Conversation], generation: GenerationConfig) -> list[Generation]:
        stage = conversations[0].meta.get("stage") if conversations else None
        if stage not in self.stages:
            return self.inner.chat(conversations, generation)
        keys = [conversation_key(stage, c, self._identity, generation) for c in conversations]
        out: list[Generation | None] = [None] * len(conversations)
        ask = []
        for i, key in enumerate(keys):
            hit = self.cache.get(key)
            if hit is None:
                ask.append(i)
            else:
                out[i] = reused(hit)
        if ask:
            answers = self.inner.chat([conversations[i] for i in ask], generation)
            for i, gen in zip(ask, answers):
                out[i] = gen
                if not gen.error:
                    self.cache.put(keys[i], gen)
        return out  # type: ignore[return-value]

    def describe(self) -> dict[str, Any]:
        return self.inner.describe()

    def check_generation(self, generation: Mapping[str, GenerationConfig]) -> None:
        """The wrapped backend's check of a run's settings (``runner/backend_pair.check_pair``), if it has one."""
        check = getattr(self.inner, "check_generation", None)
        if callable(check):
            check(generation)

    def close(self) -> None:
        self.inner.close()
