"""Every shipped card's chat template renders a first request the way the backend sends it (issue 20 item 6):
exactly one BOS where the tokenizer has one (lm-evaluation-harness PR #2797: a template that writes BOS and a
tokenizer that adds another), and the system turn first, with no default system prompt pushed before it.

The request is made by the hf backend's own ``render`` / ``encode`` on a model object without weights (only its
tokenizer or processor is loaded), so the test checks the code path a run takes. A card whose tokenizer cannot be
loaded here (no hub access, nothing in the local cache) is skipped with the reason; the tiny models' tokenizer
(``taravln_local.testing``) and the SmolLM2 GGUF installed from PyPI are always checked.
"""

from __future__ import annotations

import pytest

from taravln_local.backends.base import BackendError
from taravln_local.cards import load_cards
from taravln_local.messages import Conversation
from taravln_local.stages import TRANSLATE

pytest.importorskip("transformers")
from taravln_local.backends.hf import loading, text, vision  # noqa: E402  (torch and transformers present)

SYSTEM = "SYSTEM-MARK You translate navigation instructions."
USER = "USER-MARK Walk to the red tractor, then stop."
TINY = ("tiny:qwen2", "tiny:qwen2.5-vl", "tiny:qwen3-vl")
CARDS = load_cards()


def weightless_model(name: str) -> tuple[text.HFModel, str]:
    """The backend's model object for ``name`` with its tokenizer / processor and no weights, and its kind."""
    try:
        src = loading.resolve_source(name)
        opts = loading.LoadOptions()
        config = loading.read_config(src, opts.trust_remote_code)
        if loading.is_multimodal(config):
            model = object.__new__(vision.VisionModel)
            model.src, model.opts = src, opts
            model.processor = loading.load_processor(src, opts, config)
            model.tokenizer = model.processor.tokenizer
            model.budget, model.fetch_image, model.merge_size = None, None, 1
            model.image_token_id = getattr(model.processor, "image_token_id", None)
            return model, "vision"
        model = object.__new__(text.TextModel)
        model.src, model.opts = src, opts
        model.tokenizer = loading.load_tokenizer(src, opts)
        return model, "text"
    except (BackendError, OSError, ValueError) as exc:  # offline, not cached: say why and move on
        pytest.skip(f"{name}: tokenizer not loadable offline here ({str(exc).splitlines()[0][:160]})")


def leading(ids: list[int], token: int) -> int:
    n = 0
    while n < len(ids) and ids[n] == token:
        n += 1
    return n


def request_problems(name: str, rendered: str, ids: list[int], tok, system_avoided: bool) -> list[str]:
    """What is wrong with one rendered first request (empty: nothing)."""
    problems = []
    if tok.bos_token_id is not None:
        if leading(ids, tok.bos_token_id) != 1:
            problems.append(f"{name}: {leading(ids, tok.bos_token_id)} BOS at the start")
        if rendered.count(tok.bos_token) == 1 and ids.count(tok.bos_token_id) != 1:  # BOS is not a turn opener
            problems.append(f"{name}: BOS {ids.count(tok.bos_token_id)} times")
    elif len(ids) > 1 and ids[0] == ids[1]:  # no BOS (Qwen): never a doubled first token
        problems.append(f"{name}: the request starts with a repeated token")
    if SYSTEM not in rendered or USER not in rendered:
        return problems + [f"{name}: the system or user text is missing"]
    if rendered.index(SYSTEM) > rendered.index(USER):
        problems.append(f"{name}: the user turn comes before the system's")
    default = CARDS[name].chat_quirks.get("default_system_prompt") if name in CARDS else None
    if default and default in rendered:
        problems.append(f"{name}: the template's default system prompt is in the request")
    if not system_avoided and "system" not in rendered[:rendered.index(SYSTEM)]:
        problems.append(f"{name}: the first turn is not the system's")
    return problems


@pytest.mark.parametrize("name", sorted(CARDS) + list(TINY))
def test_first_request_has_one_bos_and_the_system_turn_first(name):
    model, _ = weightless_model(name)
    conv = Conversation(system=SYSTEM, user=USER, meta={"stage": TRANSLATE, "episode_id": "farm_1"})
    rendered = model.render(conv)
    inputs, _ = model.encode([conv])
    ids = inputs["input_ids"][0].tolist()
    # a card with system_prompt: avoid (DeepSeek-R1 distills) folds the system text into the user turn, first
    assert request_problems(name, rendered, ids, model.tokenizer, model.src.quirk("system_prompt") == "avoid") == []


def test_the_check_sees_a_doubled_bos_and_a_default_system_prompt():
    name = "smollm2-135m-instruct-gguf"
    model, _ = weightless_model(name)
    conv = Conversation(system=SYSTEM, user=USER, meta={"stage": TRANSLATE})
    rendered = model.render(conv)
    ids = model.encode([conv])[0]["input_ids"][0].tolist()
    tok = model.tokenizer
    assert request_problems(name, rendered, [tok.bos_token_id] + ids, tok, False) == [f"{name}: 2 BOS at the start"]
    pushed = CARDS[name].chat_quirks["default_system_prompt"] + rendered
    assert f"{name}: the template's default system prompt is in the request" in \
        request_problems(name, pushed, ids, tok, False)
