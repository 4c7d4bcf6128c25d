"""Prefix reuse for in-process models: text every prompt (or every step of an episode) repeats is
prefilled once, not once per call.

Two kinds of prefix are kept, both as KV caches of batch 1:

* the **shared prefix** of a batch -- the system turn, ~900 of the ~960 tokens of a translation prompt
  and ~1,350 of a navigator prompt with the tiny test tokenizer. Prefilled once per (model, prefix), kept
  for the run;
* a **row prefix** -- a navigator prompt up to its frame: the system turn plus the episode's subtask list.
  The list changes only when a subtask's state does, so most steps of an episode start with the same
  ~2,000 tokens and only the frame (~70 tokens at ``max_pixels=57600``) is new. A row prefix that is not
  cached yet is built on top of the shared one, for all missing rows of the batch in one right-padded
  forward pass (no padding mask: each real token only sees the real ones before it). Row prefixes live
  in a least-recently-used store bounded by ``prefix_cache_mb``; the shared ones are never evicted.
  Running out of memory drops them all and halves their budget (``release_rows``, via ``oom.py``).

Left padding would shift the prefix to a different position in every row, so a reused batch is laid
out *prefix, padding, suffix*: row ``i``'s cached ``P_i`` tokens sit at positions 0..P_i-1, the padding
is masked out, and the model numbers positions from the attention mask, so each suffix continues at
``P_i``. The batch's cache is assembled once into buffers that already hold room for the suffix and the
answer (``kv_reserve.py``), so no step copies it again. Greedy outputs are the same as without reuse
(tests check it token for token); ``prefix_cache=off`` turns it off. Qwen-VL navigators get their
multimodal rotary positions computed for the whole reused layout. The first reused batch of each model
is checked against a plain one (``HFModel._check_reuse``): a transformers version that numbers positions
otherwise turns reuse off instead of changing answers.

    cache = PrefixCache(model, enabled=True)
    plan = cache.plan(rows, prefix_ids, pad_id, reserve=32, row_ends=ends)   # None: prefill everything
    model.generate(input_ids=plan.input_ids, attention_mask=plan.attention_mask, cache=plan.cache)
"""

from __future__ import annotations

import copy
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from taravln_local.backends.hf.kv_reserve import reserve_in_place, seated_layer

if TYPE_CHECKING:  # annotations only: torch and transformers load when a model does
    import torch
    from transformers import DynamicCache, PreTrainedModel
    from transformers.cache_utils import Cache
    from transformers.utils import ModelOutput

MIN_PREFIX_TOKENS = 16  # below this a copy of the cache costs more than the prefill it saves
CPU_ROW_BUDGET_MB = 2048  # row prefixes kept in host memory
GPU_ROW_BUDGET_SHARE = 0.2  # on a GPU: this share of its memory (80 GB: ~350 navigator episodes of a 7B model)


def default_row_budget(model: PreTrainedModel) -> int:
    """Bytes of row prefixes kept when ``prefix_cache_mb`` is not given. A 7B navigator in bf16 holds
    ~57 KB per token, ~46-90 MB per episode: the budget must hold every live episode of a step, or the
    least-recently-used order evicts each prefix just before it is needed again."""
    import torch

    device = model.get_input_embeddings().weight.device
    if device.type == "cuda":
        return int(torch.cuda.get_device_properties(device).total_memory * GPU_ROW_BUDGET_SHARE)
    return CPU_ROW_BUDGET_MB * 2 ** 20


def cache_kwarg(model: PreTrainedModel) -> str:
    """What ``generate`` calls a ready KV cache: ``cache`` in newer transformers 5.x, ``past_key_values`` before."""
    import inspect

    return "cache" if "cache" in inspect.signature(type(model).forward).parameters else "past_key_values"


def output_cache(out: ModelOutput) -> Cache:
    """A forward pass's KV cache: ``out.cache`` in newer transformers 5.x, ``out.past_key_values`` before."""
    cache = getattr(out, "cache", None)
    return cache if cache is not None else out.past_key_values


def common_prefix(a: list[int], b: list[int]) -> int:
    n = min(len(a), len(b))
    k = 0
    while k < n and a[k] == b[k]:
        k += 1
    return k


@dataclass
class ReusePlan:
    input_ids: torch.Tensor  # [batch, P + longest suffix]: each row's prefix, padding, its suffix
    attention_mask: torch.Tensor
    cache: Cache  # the KV cache of the cached prefixes, laid out for the batch, with room to grow
    prefix_tokens: int  # tokens of the shared prefix (the system turn)
    cached_per_row: list[int] = field(default_factory=list)  # per row: prompt tokens not prefilled in this call
    built_tokens: int = 0  # tokens prefilled to build new row prefixes (their cost, paid once)
    build_s: float = 0.0  # wall time of that building: prefill work done before ``generate``
    extra_inputs: dict[str, Any] = field(default_factory=dict)  # vision models: pixels, grids, 3D positions


def _plain_layers(cache: Cache) -> bool:
    from transformers.cache_utils import DynamicLayer

    return bool(cache.layers) and all(type(layer) is DynamicLayer for layer in cache.layers)


def _last_logits_only(model: PreTrainedModel) -> dict[str, Any]:
    """``logits_to_keep=1`` where the model takes it: a prefix pass needs its cache, not a vocabulary-wide
    logit per token (64 rows x 650 tokens x 152k entries would be 12 GB in bf16)."""
    import inspect

    return {"logits_to_keep": 1} if "logits_to_keep" in inspect.signature(type(model).forward).parameters else {}


def _kv_bytes(layers: list[tuple[torch.Tensor, torch.Tensor]]) -> int:
    return sum(k.numel() * k.element_size() + v.numel() * v.element_size() for k, v in layers)


class PrefixCache:
    def __init__(self, model: PreTrainedModel, enabled: bool = True, row_budget_mb: int | None = None):
        self.model, self.enabled = model, enabled
        self._entries: dict[tuple[int, ...], Cache] = {}  # shared prefixes: the cache object of each
        self._rows: OrderedDict[tuple[int, ...], list[tuple[torch.Tensor, torch.Tensor]]] = OrderedDict()  # row prefixes (LRU)
        self._row_budget = row_budget_mb * 2 ** 20 if row_budget_mb else None  # None: the default, found on use
        self.row_bytes = 0
        self.stats = {"row_hits": 0, "row_misses": 0, "row_evictions": 0}
        self._lock = threading.Lock()

    @property
    def row_budget(self) -> int:
        if self._row_budget is None:
            self._row_budget = default_row_budget(self.model)
        return self._row_budget

    @row_budget.setter
    def row_budget(self, value: int) -> None:
        self._row_budget = value

    def _prefix_kv(self, prefix: tuple[int, ...]) -> Cache:
        import torch

        if prefix not in self._entries:
            device = self.model.get_input_embeddings().weight.device
            with torch.inference_mode():
                out = self.model(input_ids=torch.tensor([list(prefix)], device=device), use_cache=True,
                                 **_last_logits_only(self.model))
            self._entries[prefix] = output_cache(out)
        return self._entries[prefix]

    def describe(self) -> dict[str, Any]:
        return {"shared_prefixes": len(self._entries), "row_prefixes": len(self._rows),
                "row_prefix_mb": round(self.row_bytes / 2 ** 20, 1),
                "row_budget_mb": round(self.row_budget / 2 ** 20, 1), **self.stats}

    def plan(self, rows: list[list[int]], prefix_ids: list[int], pad_id: int, reserve: int = 0,
             row_ends: list[int | None] | None = None,
             positions: Callable[[torch.Tensor], torch.Tensor | None] | None = None) -> ReusePlan | None:
        """The batch laid out for reuse, or None (off, or fewer than MIN_PREFIX_TOKENS shared tokens).

        ``prefix_ids`` is the tokenized shared part (the system turn); the reused length is the part of it
        every row really starts with, and one token is always left to prefill. ``row_ends[i]``, where
        given, marks how much of row ``i`` may be cached as its own row prefix (a navigator prompt: up to
        its frame). ``positions(ids)`` gives the position ids of text-only rows ``ids`` (Qwen-VL's 3D
        ones); None lets the model number them. ``reserve`` is the room kept for the answer.
        """
        if not self.enabled or not rows or not prefix_ids:
            return None
        shared = min(common_prefix(row, prefix_ids) for row in rows)
        shared = min(shared, min(len(row) for row in rows) - 1)
        if shared < MIN_PREFIX_TOKENS:
            return None
        with self._lock:
            base = self._prefix_kv(tuple(prefix_ids[:shared]))
            if not _plain_layers(base):  # sliding windows and other special layers: the simple layout
                return self._plan_shared_only(rows, prefix_ids[:shared], base, pad_id, reserve)
            t0 = time.perf_counter()
            keys, fresh = self._row_keys(rows, shared, row_ends)
            built = self._build_missing(keys, fresh, base, shared, pad_id, positions)
            build_s = time.perf_counter() - t0 if built else 0.0
            shared_layers = [(layer.keys, layer.values) for layer in base.layers]
            lengths = [len(k) if k is not None else shared for k in keys]
            kv = [self._rows[k] if k is not None else shared_layers for k in keys]
            ids, mask, cache = _assemble(rows, lengths, kv, pad_id, reserve)
            # A row whose prefix was built in this call paid for it: only the shared part counts as saved.
            cached = [shared if k is None or k in fresh else len(k) for k in keys]
            return ReusePlan(ids, mask, cache, shared, cached, built, build_s)

    def release_rows(self) -> None:
        """Out of memory: drop every row prefix and halve their budget, so they do not grow back to the
        same size (they are rebuilt as episodes need them; the shared ones stay)."""
        with self._lock:
            if self._rows:
                self.stats["row_evictions"] += len(self._rows)
            self._rows.clear()
            self.row_bytes = 0
            self.row_budget = self.row_budget // 2

    # -- row prefixes -----------------------------------------------------------------------------------
    def _row_keys(self, rows: list[list[int]], shared: int,
                  row_ends: list[int | None] | None) -> tuple[list[tuple[int, ...] | None], set[tuple[int, ...]]]:
        """Each row's own prefix to reuse (None: the shared one only) and those not cached yet; counts
        hits and misses."""
        keys: list[tuple[int, ...] | None] = []
        fresh: set[tuple[int, ...]] = set()
        for i, row in enumerate(rows):
            end = row_ends[i] if row_ends is not None else None
            if end is None or end > len(row) - 1 or end - shared < MIN_PREFIX_TOKENS:
                keys.append(None)
                continue
            key = tuple(row[:end])
            keys.append(key)
            if key in self._rows:
                self._rows.move_to_end(key)
                self.stats["row_hits"] += 1
            elif key not in fresh:
                fresh.add(key)
                self.stats["row_misses"] += 1
        return keys, fresh

    def _build_missing(self, keys: list[tuple[int, ...] | None], fresh: set[tuple[int, ...]], base: Cache,
                       shared: int, pad_id: int, positions: Callable[[torch.Tensor], torch.Tensor | None] | None) -> int:
        """Prefill the missing row prefixes on top of the shared one, all in one forward pass. Rows are
        right-padded: a real token only attends to the real tokens before it, so no mask is needed and
        each row's cache is exact up to its own length. Returns the tokens prefilled."""
        import torch

        missing = [k for k in dict.fromkeys(k for k in keys if k is not None) if k in fresh]
        if not missing:
            return 0
        width = max(len(k) for k in missing)
        ids = torch.tensor([list(k) + [pad_id] * (width - len(k)) for k in missing])
        device = self.model.get_input_embeddings().weight.device
        cache = copy.deepcopy(base)
        if len(missing) > 1:
            cache.batch_repeat_interleave(len(missing))
        kwargs: dict[str, Any] = {cache_kwarg(self.model): cache}
        if positions is not None:
            kwargs["position_ids"] = positions(ids)[..., shared:].to(device)
        with torch.inference_mode():
            out = self.model(input_ids=ids[:, shared:].to(device), use_cache=True, **kwargs,
                             **_last_logits_only(self.model))
        layers = [(layer.keys, layer.values) for layer in output_cache(out).layers]
        for j, key in enumerate(missing):
            entry = [(k[j:j + 1, :, :len(key)].clone(), v[j:j + 1, :, :len(key)].clone()) for k, v in layers]
            self._rows[key] = entry
            self.row_bytes += _kv_bytes(entry)
        self._evict(keep=set(keys))
        return sum(len(k) - shared for k in missing)

    def _evict(self, keep: set[tuple[int, ...]]) -> None:
        """Least recently used row prefixes go first, never one this batch uses."""
        for key in list(self._rows):
            if self.row_bytes <= self.row_budget:
                break
            if key in keep:
                continue
            self.row_bytes -= _kv_bytes(self._rows.pop(key))
            self.stats["row_evictions"] += 1

    def _plan_shared_only(self, rows: list[list[int]], head: list[int], base: Cache, pad_id: int,
                          reserve: int) -> ReusePlan:
        """The shared prefix repeated for the batch (caches with special layers are copied as they are)."""
        shared = len(head)
        cache = copy.deepcopy(base)
        cache.batch_repeat_interleave(len(rows))
        reserve_in_place(cache, reserve)
        ids, mask = _layout(rows, [shared] * len(rows), pad_id)
        return ReusePlan(ids, mask, cache, shared, [shared] * len(rows))


# -- layouts ----------------------------------------------------------------------------------------------
def _layout(rows: list[list[int]], lengths: list[int], pad_id: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Ids and mask of rows whose first ``lengths[i]`` tokens are cached: each row's cached part, padding up
    to the longest cached part plus the longest rest, then the row's rest."""
    import torch

    width = max(lengths) + max(len(row) - n for row, n in zip(rows, lengths))
    ids = [row[:n] + [pad_id] * (width - len(row)) + row[n:] for row, n in zip(rows, lengths)]
    mask = [[1] * n + [0] * (width - len(row)) + [1] * (len(row) - n) for row, n in zip(rows, lengths)]
    return torch.tensor(ids), torch.tensor(mask)


def _assemble(rows: list[list[int]], lengths: list[int], kv: list[list[tuple[torch.Tensor, torch.Tensor]]], pad_id: int,
              reserve: int) -> tuple[torch.Tensor, torch.Tensor, DynamicCache]:
    """One batch cache: row ``i``'s ``lengths[i]`` cached tokens (``kv[i]``, per layer), zeros up to the
    longest, and room for the longest rest plus the answer; ids and mask laid out to match."""
    from transformers import DynamicCache

    ids, mask = _layout(rows, lengths, pad_id)
    width_p = max(lengths)
    room = ids.shape[1] + reserve
    cache = DynamicCache()
    for layer in range(len(kv[0])):
        k0, v0 = kv[0][layer]
        kbuf = k0.new_empty((len(rows), k0.shape[1], room, k0.shape[-1]))
        vbuf = v0.new_empty((len(rows), v0.shape[1], room, v0.shape[-1]))
        kbuf[:, :, :width_p].zero_()  # the padded part is masked out, but must not hold NaN garbage
        vbuf[:, :, :width_p].zero_()
        for i, entry in enumerate(kv):
            k, v = entry[layer]
            kbuf[i, :, :lengths[i]] = k[0, :, :lengths[i]]
            vbuf[i, :, :lengths[i]] = v[0, :, :lengths[i]]
        cache.layers.append(seated_layer(kbuf, vbuf, width_p, reserve))
    return ids, mask, cache
