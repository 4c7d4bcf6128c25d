"""A KV cache that grows in place: room for the answer is reserved once, not re-copied at every token.

transformers' ``DynamicLayer`` appends each decoded token with ``torch.cat``, which copies the whole cache:
for a batch of 8 navigator prompts of ~2,000 tokens that copy was 40% of a decode step on CPU
(profiled: 1.4 of 3.6 ms). :class:`ReservedLayer` keeps keys and values in a buffer with ``reserve``
free positions after the prompt, so a step writes one column and hands attention a view. The values
seen by attention are the same tensors a ``DynamicLayer`` would hold, so answers do not change (a test
checks greedy outputs token for token).

    cache = reserved_cache(model, reserve=gen.max_new_tokens)   # an empty cache for ``generate`` (or None)
    reserve_in_place(prefix_cache, reserve)                     # a filled one made to grow in place
    seated_layer(kbuf, vbuf, length, reserve)                   # one layer over buffers laid out already

Only plain ``DynamicLayer`` layers are swapped; sliding-window or other special layers stay as they are.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # annotations only: torch and transformers load when a model does
    import torch
    from transformers import DynamicCache, PreTrainedModel


class _GrowsInPlace:
    """What ``ReservedLayer`` adds to transformers' ``DynamicLayer``: ``keys``/``values`` are views of
    buffers with spare capacity. A mixin, so this module defines it without importing transformers;
    :func:`reserved_layer_class` puts it in front of ``DynamicLayer``."""

    def __init__(self, reserve: int) -> None:
        super().__init__()  # DynamicLayer's, next in the MRO
        self.reserve = max(0, int(reserve))
        self._kbuf: torch.Tensor | None = None
        self._vbuf: torch.Tensor | None = None
        self._length = 0

    def _seated(self) -> bool:
        """Whether ``keys`` is still our view (batch_select_indices, crop and friends replace it)."""
        return (self._kbuf is not None and self.keys is not None and self.keys.shape[-2] == self._length
                and self.keys.shape[0] == self._kbuf.shape[0] and self.keys.data_ptr() == self._kbuf.data_ptr())

    def _reseat(self, extra: int) -> None:
        import torch

        keys, values = self.keys, self.values
        have = keys.shape[-2] if keys is not None and keys.numel() else 0
        shape_k = (*keys.shape[:-2], have + extra + self.reserve, keys.shape[-1])
        shape_v = (*values.shape[:-2], have + extra + self.reserve, values.shape[-1])
        self._kbuf = torch.empty(shape_k, dtype=keys.dtype, device=keys.device)
        self._vbuf = torch.empty(shape_v, dtype=values.dtype, device=values.device)
        if have:
            self._kbuf[..., :have, :].copy_(keys)
            self._vbuf[..., :have, :].copy_(values)
        self._length = have
        self.keys, self.values = self._kbuf[..., :have, :], self._vbuf[..., :have, :]

    def lazy_initialization(self, key_states: torch.Tensor, value_states: torch.Tensor) -> None:
        import torch

        self.dtype, self.device = key_states.dtype, key_states.device  # as DynamicLayer sets them
        self.keys = torch.empty((*key_states.shape[:-2], 0, key_states.shape[-1]),
                                dtype=key_states.dtype, device=self.device)
        self.values = torch.empty((*value_states.shape[:-2], 0, value_states.shape[-1]),
                                  dtype=value_states.dtype, device=self.device)
        self.is_initialized = True

    def update(self, key_states: torch.Tensor, value_states: torch.Tensor, *args: Any,
               **kwargs: Any) -> tuple[torch.Tensor, torch.Tensor]:
        if not self.is_initialized:
            self.lazy_initialization(key_states, value_states)
        n = key_states.shape[-2]
        if not self._seated() or self._length + n > self._kbuf.shape[-2]:
            self._reseat(n)
        end = self._length + n
        self._kbuf[..., self._length:end, :].copy_(key_states)
        self._vbuf[..., self._length:end, :].copy_(value_states)
        self._length = end
        self.keys, self.values = self._kbuf[..., :end, :], self._vbuf[..., :end, :]
        return self.keys, self.values

    def reset(self) -> None:
        self._kbuf = self._vbuf = None
        self._length = 0
        super().reset()


_CLASS: type | None = None


def reserved_layer_class() -> type:
    """The ``ReservedLayer`` class, ``_GrowsInPlace`` over ``DynamicLayer`` (built on first use: transformers
    is imported lazily)."""
    global _CLASS
    if _CLASS is None:
        from transformers.cache_utils import DynamicLayer

        _CLASS = type("ReservedLayer", (_GrowsInPlace, DynamicLayer), {"__doc__": _GrowsInPlace.__doc__})
    return _CLASS


def seated_layer(kbuf: torch.Tensor, vbuf: torch.Tensor, length: int, reserve: int) -> _GrowsInPlace:
    """A reserved layer over ready buffers whose first ``length`` positions hold the cached tokens."""
    layer = reserved_layer_class()(reserve)
    layer.dtype, layer.device = kbuf.dtype, kbuf.device
    layer.is_initialized = True
    layer._kbuf, layer._vbuf, layer._length = kbuf, vbuf, length
    layer.keys, layer.values = kbuf[..., :length, :], vbuf[..., :length, :]
    return layer


def reserve_in_place(cache: DynamicCache, reserve: int) -> DynamicCache:
    """Swap ``cache``'s plain dynamic layers for reserved ones holding the same keys and values."""
    from transformers.cache_utils import DynamicLayer

    cls = reserved_layer_class()
    for i, layer in enumerate(cache.layers):
        if type(layer) is not DynamicLayer:
            continue
        new = cls(reserve)
        if layer.is_initialized and layer.keys is not None and layer.keys.numel():
            new.lazy_initialization(layer.keys, layer.values)
            new.keys, new.values = layer.keys, layer.values
            new._reseat(0)
        cache.layers[i] = new
    if getattr(cache, "layer_class_to_replicate", None) is DynamicLayer:
        cache.layer_class_to_replicate = lambda: cls(reserve)  # layers a lazy cache adds later
    return cache


def reserved_cache(model: PreTrainedModel, reserve: int) -> DynamicCache | None:
    """An empty ``DynamicCache`` for ``model`` whose layers grow in place (``reserve`` tokens spare), or
    None where ``generate`` should build its own (models without a default dynamic cache, encoder-decoders,
    a checkpoint asking for a static or quantized cache)."""
    from transformers import DynamicCache

    config = model.config
    supports = getattr(type(model), "_supports_default_dynamic_cache", None)
    if config.is_encoder_decoder or supports is None or not supports():
        return None
    if getattr(model.generation_config, "cache_implementation", None) not in (None, "dynamic"):
        return None
    return reserve_in_place(DynamicCache(config=config.get_text_config(decoder=True)), reserve)
