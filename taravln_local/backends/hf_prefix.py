"""Prefix reuse for in-process text models: the shared system turn is prefilled once, not once per prompt.

Every translate (and every subtask-list) prompt of a run starts with the same system turn -- ~900 of the
~960 tokens of a translation prompt. :class:`PrefixCache` runs that prefix through the model once per
(model, prefix), keeps its KV cache, and for each batch hands ``generate`` a copy expanded to the batch
with only the per-prompt suffixes left to prefill.

Left padding would shift the shared prefix to a different position in every row, so a reused batch is
laid out *prefix, padding, suffix*: the prefix sits at positions 0..L-1 in every row, the padding is
masked out, and the model numbers positions from the attention mask, so each suffix continues at L.
Greedy outputs are the same as without reuse (a test checks it token for token); ``prefix_cache=off``
turns it off. Qwen-VL navigators reuse the text system turn before the frame too, with their
multimodal rotary positions computed for the whole reused layout. The first reused batch of each model
is checked against a plain one (``HFModel._check_reuse``): a transformers version that numbers positions
otherwise turns reuse off instead of changing answers.

    cache = PrefixCache(model, enabled=True)
    plan = cache.plan(rows, prefix_ids, pad_id)        # None: no usable shared prefix in this batch
    model.generate(input_ids=plan.input_ids, attention_mask=plan.attention_mask, past_key_values=plan.cache)
"""

from __future__ import annotations

import copy
import threading
from dataclasses import dataclass, field
from typing import Any

MIN_PREFIX_TOKENS = 16  # below this a copy of the cache costs more than the prefill it saves


def cache_kwarg(model: Any) -> str:
    """What ``generate`` calls a ready KV cache: ``cache`` in newer transformers 5.x, ``past_key_values`` before."""
    import inspect

    return "cache" if "cache" in inspect.signature(type(model).forward).parameters else "past_key_values"


def common_prefix(a: list[int], b: list[int]) -> int:
    n = min(len(a), len(b))
    k = 0
    while k < n and a[k] == b[k]:
        k += 1
    return k


@dataclass
class ReusePlan:
    input_ids: Any  # [batch, L + longest suffix]: prefix, padding, suffix
    attention_mask: Any
    cache: Any  # the KV cache of the L shared tokens, repeated for the batch
    prefix_tokens: int  # L: tokens per prompt not prefilled again
    extra_inputs: dict[str, Any] = field(default_factory=dict)  # vision models: pixels, grids, 3D positions


class PrefixCache:
    def __init__(self, model: Any, enabled: bool = True):
        self.model, self.enabled = model, enabled
        self._entries: dict[tuple[int, ...], Any] = {}
        self._lock = threading.Lock()

    def _prefix_kv(self, prefix: tuple[int, ...]) -> Any:
        import torch

        with self._lock:
            if prefix not in self._entries:
                device = self.model.get_input_embeddings().weight.device
                with torch.inference_mode():
                    out = self.model(input_ids=torch.tensor([list(prefix)], device=device), use_cache=True)
                self._entries[prefix] = out.past_key_values
            return self._entries[prefix]

    def plan(self, rows: list[list[int]], prefix_ids: list[int], pad_id: int) -> ReusePlan | None:
        """The batch laid out for reuse, or None (off, or fewer than MIN_PREFIX_TOKENS shared tokens).

        ``prefix_ids`` is the tokenized shared part (the system turn); the reused length L is the part of
        it every row really starts with, and one token is always left to prefill.
        """
        if not self.enabled or not rows or not prefix_ids:
            return None
        shared = min(common_prefix(row, prefix_ids) for row in rows)
        shared = min(shared, min(len(row) for row in rows) - 1)
        if shared < MIN_PREFIX_TOKENS:
            return None
        import torch

        cache = copy.deepcopy(self._prefix_kv(tuple(prefix_ids[:shared])))
        cache.batch_repeat_interleave(len(rows))
        suffixes = [row[shared:] for row in rows]
        width = max(len(s) for s in suffixes)
        head = list(prefix_ids[:shared])
        ids = [head + [pad_id] * (width - len(s)) + s for s in suffixes]
        mask = [[1] * shared + [0] * (width - len(s)) + [1] * len(s) for s in suffixes]
        return ReusePlan(torch.tensor(ids), torch.tensor(mask), cache, shared)
