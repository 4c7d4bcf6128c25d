"""The in-place KV cache (backends/hf/kv_reserve.py): answers as with transformers' own cache, token for token, and
no re-copy of the cache while an answer fits its reserve."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")

from taravln_local.backends.hf.kv_reserve import reserved_cache, reserved_layer_class  # noqa: E402
from taravln_local.backends.hf.prefix import cache_kwarg  # noqa: E402


@pytest.fixture(scope="module")
def tiny_lm():
    from transformers import AutoModelForCausalLM

    from taravln_local.testing import tiny_model_path

    return AutoModelForCausalLM.from_pretrained(tiny_model_path("qwen2")).eval()


def _generate(model, ids, mask, new, cache=None):
    kwargs = {} if cache is None else {cache_kwarg(model): cache}
    with torch.inference_mode():
        out = model.generate(input_ids=ids, attention_mask=mask, max_new_tokens=new, min_new_tokens=new,
                             do_sample=False, pad_token_id=0, **kwargs)
    return out[:, ids.shape[1]:].tolist()


def _batch(n=3, length=40):
    ids = torch.randint(5, 300, (n, length), generator=torch.Generator().manual_seed(1))
    mask = torch.ones_like(ids)
    mask[1:, :7] = 0  # left padding in all rows but the first
    return ids, mask


@pytest.mark.parametrize("reserve", [12, 3])  # 3: the answer outgrows the reserve and the buffer regrows
def test_greedy_answers_are_those_of_the_stock_cache(tiny_lm, reserve):
    ids, mask = _batch()
    stock = _generate(tiny_lm, ids, mask, 12)
    cache = reserved_cache(tiny_lm, reserve)
    assert _generate(tiny_lm, ids, mask, 12, cache) == stock
    layer = cache.layers[0]
    assert layer.keys.shape[-2] == ids.shape[1] + 11  # the last token's keys are never computed
    assert layer.keys.data_ptr() == layer._kbuf.data_ptr()


def test_an_answer_within_the_reserve_never_moves_the_cache(tiny_lm):
    ids, mask = _batch()
    cache = reserved_cache(tiny_lm, 16)
    seen = set()
    original = reserved_layer_class()._reseat

    def counting(self, extra):
        seen.add(id(self))
        return original(self, extra)

    reserved_layer_class()._reseat = counting
    try:
        _generate(tiny_lm, ids, mask, 16, cache)
    finally:
        reserved_layer_class()._reseat = original
    # one allocation per layer, at the prompt; every decoded token was written in place
    assert len(seen) == len(cache.layers) == tiny_lm.config.num_hidden_layers
    assert all(layer._kbuf.shape[-2] == ids.shape[1] + 16 for layer in cache.layers)


def test_a_layer_whose_keys_were_replaced_reseats_before_writing():
    layer = reserved_layer_class()(reserve=4)
    k = torch.arange(2 * 1 * 3 * 2, dtype=torch.float32).reshape(2, 1, 3, 2)
    layer.update(k, k + 100)
    layer.batch_select_indices(torch.tensor([1]))  # replaces keys with a copy of row 1
    new = torch.full((1, 1, 1, 2), -1.0)
    keys, values = layer.update(new, new)
    assert keys.shape == (1, 1, 4, 2) and keys[0, 0, :3].tolist() == k[1, 0].tolist()
    assert keys[0, 0, 3].tolist() == [-1.0, -1.0] and values[0, 0, :3].tolist() == (k[1, 0] + 100).tolist()


def test_models_that_ask_for_another_cache_get_their_own(tiny_lm):
    import copy

    static = copy.deepcopy(tiny_lm)
    static.generation_config.cache_implementation = "static"
    assert reserved_cache(static, 8) is None
    assert reserved_cache(tiny_lm, 8) is not None
