"""What a run is called in the tables and charts, made from its config when it has no ``--label``.

Table 1 names methods the way the paper does -- Random, Fixed, the AgriVLN baseline (the translator
off), T-araVLN with its translator LLM -- and Table 2 names rows by principle set. Both come from
``results.json`` ``config`` alone (a :class:`~taravln_local.outputs.results.ResultsConfig`),
deterministically, so the same folders give the same names on any machine. Models are shown by their
model card's hub name (``qwen2.5-7b-instruct`` -> ``Qwen2.5-7B-Instruct``), a hub id by its last part, a
local path by its folder or file name.

    method_name(ResultsConfig(model="random"))                            # 'Random'
    method_name(ResultsConfig(model="hf", translator="off", model_args="vlm=qwen2.5-vl-7b-instruct"))
                                                                          # 'AgriVLN-style'
    method_name(ResultsConfig(model="hf", model_args="llm=qwen2.5-7b-instruct,vlm=..."))
                                                                          # 'T-araVLN (Qwen2.5-7B-Instruct)'
    method_name(ResultsConfig(model="hf", translator="off", method="imac"))  # 'IMAC-AgriVLN-style'
    principle_set_name(ResultsConfig(model="hf", principles="RM"))        # '+ Representational Movement'
    method_name(ResultsConfig(model="hf", model_args="llm=qwen2.5-7b-instruct,vlm=qwen2.5-vl-7b-instruct",
                              translator_vision="first_frame"))  # 'T-araVLN + first frame (Qwen2.5-VL-7B-Instruct)'

Two runs that would get the same name are told apart by what differs between them (the navigator,
then the principle set, then the folder name), so a row is never ambiguous.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Callable

from taravln_local.cards import TINY_PREFIX, load_cards
from taravln_local.errors import BackendError
from taravln_local.config.model_args import POLICIES, parse_model_args
from taravln_local.outputs.results import ResultsConfig
from taravln_local.roles.prompt_set import PRINCIPLES

PRINCIPLE_TITLES = {"IR": "Inessential Removal", "ER": "Errors Revision", "HL": "High-Low Separation",
                    "RR": "Representational Rotation", "RM": "Representational Movement"}
BASELINE = "Baseline"  # Table 2's name for the translator-off row
ALL_PRINCIPLES = "T-araVLN (all five)"
_HUB_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*/[A-Za-z0-9_.][A-Za-z0-9_.-]*$")


def _args(text: str | None) -> dict[str, str]:
    try:
        return parse_model_args(text or "")
    except BackendError:
        return {}


def display_model(name: str | None) -> str | None:
    """A model name as a reader knows it: the card's hub name, a hub id's last part, a path's last part."""
    if not name:
        return None
    if name.startswith(TINY_PREFIX):
        return name
    try:
        card = load_cards().get(name.lower())
    except (OSError, ValueError):
        card = None
    if card is not None:
        return card.id.rsplit("/", 1)[-1]
    if _HUB_ID.fullmatch(name) and not name.startswith((".", "/", "~")):
        return name.rsplit("/", 1)[-1]
    p = Path(name)
    return (p.stem if p.suffix == ".gguf" else p.name) or name


def is_policy(config: ResultsConfig) -> bool:
    """Random / Fixed: no language model, no translator, whatever ``translator`` says."""
    return config.model in POLICIES


def translates(config: ResultsConfig) -> bool:
    return not is_policy(config) and config.translator not in ("off", False)


def _model_of(backend: str | None, args: dict[str, str], key: str) -> str | None:
    if backend == "replay":
        responses = args["responses"] if "responses" in args else None
        return f"replay:{Path(responses).stem}" if responses else "replay"
    return display_model(args.get(key)) or (str(backend) if backend else None)


def translator_sees(config: ResultsConfig) -> bool:
    """Whether the translator was shown frame 0'0 (``--translator_vision first_frame``, our extension)."""
    return translates(config) and config.translator_vision == "first_frame"


def translator_llm(config: ResultsConfig) -> str | None:
    """The LLM behind the translator ("LLM for T." in Table 1), or None when nothing translates; a translator that
    sees frame 0'0 names the VLM that answered it (``vlm=`` of its backend, else that backend's ``llm=``)."""
    if not translates(config):
        return None
    backend, args = (config.llm_model, _args(config.llm_model_args)) if config.llm_model else \
        (config.model, _args(config.model_args))
    key = "llm"
    if translator_sees(config):  # as backends/routing.py sends it (openai's model= before its llm=)
        key = next((k for k in ("vlm", "model") if k in args), "llm")
    return _model_of(backend, args, key)


def navigator_vlm(config: ResultsConfig) -> str | None:
    if is_policy(config):
        return None
    return _model_of(config.model, _args(config.model_args), "vlm")


def principle_list(config: ResultsConfig) -> list[str]:
    """The enabled principles in their canonical order ([] when the translator is off)."""
    if not translates(config):
        return []
    raw = config.principles  # run's default (all five) when the file has none
    items = raw if isinstance(raw, list) else str(raw or "").split(",")
    wanted = {str(p).strip().upper() for p in items if str(p).strip()}
    return [p for p in PRINCIPLES if p in wanted] + sorted(wanted - set(PRINCIPLES))


def principle_set_name(config: ResultsConfig) -> str:
    """Table 2's row name: Baseline, ``+ <principle>``, ``+ IR + ER`` ..., or all five."""
    if not translates(config):
        return BASELINE
    ps = principle_list(config)
    if len(ps) == len(PRINCIPLES) and set(ps) == set(PRINCIPLES):
        return ALL_PRINCIPLES
    if not ps:
        return "translator, no principle"
    if len(ps) == 1:
        return f"+ {PRINCIPLE_TITLES.get(ps[0], ps[0])}"
    return " ".join(f"+ {p}" for p in ps)


def principle_order(config: ResultsConfig) -> tuple[int, int, tuple[int, ...]]:
    """Table 2's row order: the baseline, single principles in the paper's order, larger sets, all five."""
    if not translates(config):
        return (0, 0, ())
    ps = principle_list(config)
    index = tuple(PRINCIPLES.index(p) if p in PRINCIPLES else len(PRINCIPLES) for p in ps)
    return (2, 0, ()) if len(ps) == len(PRINCIPLES) else (1, len(ps), index)


def method_name(config: ResultsConfig) -> str:
    """Table 1's row name from a run's config (``config.label`` wins when set)."""
    if config.label and config.label.strip():
        return config.label.strip()
    if is_policy(config):
        return str(config.model).capitalize()
    if not config.model:
        return "unknown method"
    if config.method == "imac":
        return "IMAC-AgriVLN-style"
    if not translates(config):
        return "AgriVLN-style"
    ps = principle_list(config)
    tag = "" if len(ps) == len(PRINCIPLES) else f"[{','.join(ps) or 'none'}]"
    if translator_sees(config):
        tag += " + first frame"
    return f"T-araVLN{tag} ({translator_llm(config)})"


def unique_names(configs: list[ResultsConfig], folders: list[str]) -> list[str]:
    """One name per run, made distinct by adding what differs (navigator, principles, then the folder)."""
    names = [method_name(c) for c in configs]
    extras: tuple[Callable[[ResultsConfig, str], str | None], ...] = (
        lambda c, f: f"nav {navigator_vlm(c)}" if navigator_vlm(c) else None,
        lambda c, f: principle_set_name(c) if translates(c) else None,
        lambda c, f: f)
    for extra in extras:
        groups: dict[str, list[int]] = {}
        for i, n in enumerate(names):
            groups.setdefault(n, []).append(i)
        for n, idx in groups.items():
            values = [extra(configs[i], folders[i]) for i in idx]
            if len(idx) > 1 and len(set(values)) > 1:
                for i, v in zip(idx, values):
                    if v:
                        names[i] = f"{n} / {v}"
    counts = {n: names.count(n) for n in names}
    seen: dict[str, int] = {}
    for i, n in enumerate(list(names)):  # still equal (the same folder name in two places): number them
        seen[n] = seen.get(n, 0) + 1
        if counts[n] > 1:
            names[i] = f"{n} #{seen[n]}"
    return names
