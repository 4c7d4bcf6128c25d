"""Named sets of sampling values (``--gen_kwargs preset=...``), resolved into explicit settings before hashing.

Why resolve early: the config hash, ``results.json`` and the answer cache should see the values a run
sampled with, not a name whose meaning lives elsewhere (a card edited later, a preset table changed). So
``preset=authors`` on a T-araVLN run and ``temperature=1.0,top_p=1.0,top_k=0,repetition_penalty=1.0`` are one
config, with one hash. Settings given beside a preset win over the preset's values.

- ``greedy``: no sampling (the default; today's behaviour, hashes unchanged).
- ``card``: the role's model card's ``recommended_sampling`` (model_cards/*.md), looked up by card name or
  hub id from ``--model_args`` (``vlm=`` for the navigator, ``llm=`` for the translator and subtask list,
  ``model=`` for either).
- ``authors``: what the authors' client used when they set nothing: the OpenAI chat-completions defaults for
  the T-araVLN code, ollama's documented defaults for the AgriVLN, IMAC- and MDE-AgriVLN code, chosen by
  ``--protocol_variant``. Sources in docs/evaluator.md, "Sampling presets".

Every resolved preset sets all four knobs (a knob the source has none of gets its neutral value: top_k 0,
top_p 1.0, repetition_penalty 1.0), so no backend default fills a gap.

    resolve_role(GenKwargs(256, preset="authors"), "agrivln", card=None)
    # GenKwargs(max_new_tokens=256, temperature=0.8, top_p=0.9, top_k=40, repetition_penalty=1.1, ...)
"""

from __future__ import annotations

from dataclasses import replace
from typing import Mapping, Protocol

from taravln_local.cards import ModelCard, load_cards
from taravln_local.errors import UsageError
from taravln_local.config.gen_kwargs import GenKwargs
from taravln_local.config.model_args import parse_model_args



class RunSettings(Protocol):
    """What presets read of a run's config (``RunConfig`` has it; typed here so this module, which the config
    calls, never imports the config back)."""

    model_args: str
    llm_model: str | None
    llm_model_args: str
    protocol_variant: str
    gen_kwargs: GenKwargs
    llm_gen_kwargs: GenKwargs

SamplingValues = Mapping[str, float | int]

#: a knob's value that changes nothing (what a preset writes where its source has no such knob)
NEUTRAL: dict[str, float | int] = {"top_p": 1.0, "top_k": 0, "repetition_penalty": 1.0}
#: OpenAI chat completions, nothing set: temperature 1, top_p 1; the API has no top-k or repetition penalty
OPENAI_DEFAULTS: dict[str, float | int] = {"temperature": 1.0, **NEUTRAL}
#: ollama, no options (docs/modelfile.md, PARAMETER table): temperature 0.8, top_k 40, top_p 0.9,
#: repeat_penalty 1.1 (over the last 64 tokens, repeat_last_n; transformers penalizes the whole sequence)
OLLAMA_DEFAULTS: dict[str, float | int] = {"temperature": 0.8, "top_p": 0.9, "top_k": 40, "repetition_penalty": 1.1}
#: which client each evaluator revision's code calls (docs/evaluator.md)
AUTHORS_CLIENT = {"tara": OPENAI_DEFAULTS, "agrivln": OLLAMA_DEFAULTS, "imac": OLLAMA_DEFAULTS,
                  "agrivln-2025": OLLAMA_DEFAULTS}
SAMPLING_KEYS = ("temperature", "top_p", "top_k", "repetition_penalty")


def card_values(card: ModelCard) -> dict[str, float | int]:
    """A card's ``recommended_sampling`` with every knob set (neutral where the card names none)."""
    given = {k: v for k, v in card.recommended_sampling.items() if k in SAMPLING_KEYS}
    return {**NEUTRAL, **given}


def resolve_role(gen: GenKwargs, variant: str, card: ModelCard | None, role: str = "--gen_kwargs",
                 model: str | None = None) -> GenKwargs:
    """``gen`` with its preset replaced by explicit values (settings given beside it win), in canonical form."""
    if gen.preset is None or gen.preset == "greedy":
        return replace(gen, preset=None).canonical()
    if gen.preset == "authors":
        values: SamplingValues = AUTHORS_CLIENT[variant]
    else:
        if card is None or not card.recommended_sampling:
            what = f"the card {card.name!r} recommends no sampling" if card else f"no model card names {model!r}"
            raise UsageError(f"{role} preset=card: {what}; give the settings (temperature=...) or another preset")
        values = card_values(card)
    filled = {k: v for k, v in values.items() if getattr(gen, k) is None}
    return replace(gen, preset=None, **filled).canonical()


def find_card(name: str | None) -> ModelCard | None:
    """The card a ``--model_args`` model name means: by card name, else by hub id (case-insensitive)."""
    if not name:
        return None
    cards = load_cards()
    card = cards.get(name) or cards.get(name.lower())
    return card or next((c for c in cards.values() if c.id.lower() == name.lower()), None)


def role_models(cfg: RunSettings) -> tuple[str | None, str | None]:
    """(the navigator's model name, the translator/subtask-list model name) as ``--model_args`` give them."""
    nav = parse_model_args(cfg.model_args)
    llm = parse_model_args(cfg.llm_model_args) if cfg.llm_model else nav
    return nav.get("vlm") or nav.get("model"), llm.get("llm") or llm.get("model")


def resolve_presets(cfg: RunSettings) -> tuple[GenKwargs, GenKwargs]:
    """(gen_kwargs, llm_gen_kwargs) of ``cfg`` with presets resolved: what the config block writes."""
    nav_model, llm_model = role_models(cfg)
    pick = (lambda gen, model: find_card(model) if gen.preset == "card" else None)
    return (resolve_role(cfg.gen_kwargs, cfg.protocol_variant, pick(cfg.gen_kwargs, nav_model), "--gen_kwargs",
                         nav_model),
            resolve_role(cfg.llm_gen_kwargs, cfg.protocol_variant, pick(cfg.llm_gen_kwargs, llm_model),
                         "--llm_gen_kwargs", llm_model))
