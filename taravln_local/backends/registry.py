"""Backend registry: a dict of lazy import strings (lm-eval's MODEL_MAPPING idea).

Nothing heavy is imported until a backend is created, so ``import taravln_local`` never pulls in
torch, transformers, bitsandbytes or an HTTP client (the backend modules import those inside
``create``; the modules themselves are light, so their declarations can be read cheaply).

    backend = create_backend("random", {"seed": "3"}, stages=frozenset({"decide"}))
    location_args("openai")      # ('base_url', 'concurrency', ...): never part of the config hash

Every target is ``module:function`` with the signature
``create(args: dict[str, str], stages: frozenset[str], vision_stages: frozenset[str]) -> Backend``
(``vision_stages``: the stages whose conversations carry an image, see :mod:`.routing`); the module may declare
``sees_images(args) -> bool`` (whether those model_args name a model that reads images, for
``--translator_vision`` on ``--llm_model``), ``LOCATION_ARGS``, the ``--model_args`` keys that only say where or
how fast, ``SERVED_AT_ARGS``, those of them that say where the model is served (a sweep never shares a
backend across them), and ``check_args(args, generation)``, the model_args checked as ``create`` checks them --
every number within its range -- with nothing loaded, started or sent (``generation``: each served stage's
:class:`~taravln_local.backends.base.GenerationConfig`, for settings the backend can already tell it cannot
take), which a run calls before it writes anything.
"""

from __future__ import annotations

import importlib
from typing import Mapping

from taravln_local.backends.base import Backend, BackendError, GenerationConfig
from taravln_local.config.model_args import POLICIES
from taravln_local.stages import VLM_STAGES

MODEL_MAPPING: dict[str, str] = {
    "hf": "taravln_local.backends.hf.backend:create",
    "openai": "taravln_local.backends.openai_chat:create",
    "vllm": "taravln_local.backends.vllm_engine.inprocess:create",
    "replay": "taravln_local.backends.replay:create",
    "random": "taravln_local.backends.baselines:create_random",
    "fixed": "taravln_local.backends.baselines:create_fixed",
}
LANGUAGE_BACKENDS = tuple(name for name in MODEL_MAPPING if name not in POLICIES)  # --llm_model choices
_EXTRAS = {"hf": "hf", "openai": "openai"}  # pip extra that installs a backend's dependencies


def _module(name: str):
    if name not in MODEL_MAPPING:
        raise BackendError(f"unknown --model {name!r}; choose one of {', '.join(MODEL_MAPPING)}")
    module_name = MODEL_MAPPING[name].split(":")[0]
    try:
        return importlib.import_module(module_name)
    except ImportError as exc:
        raise BackendError(
            f"--model {name} needs optional dependencies ({exc.name or exc}); "
            f'install them with: pip install -e ".[{_EXTRAS.get(name, "all")}]"'
        ) from exc


def create_backend(name: str, args: dict[str, str], stages: frozenset[str],
                   vision_stages: frozenset[str] = VLM_STAGES) -> Backend:
    """The backend ``name`` for ``stages``; ``vision_stages``: those whose conversations carry an image
    (``routing.py``: they need a model that sees)."""
    return getattr(_module(name), MODEL_MAPPING[name].split(":")[1])(args, stages, vision_stages)


def check_args(name: str, args: dict[str, str], generation: Mapping[str, GenerationConfig] | None = None) -> None:
    """Backend ``name``'s ``--model_args`` checked without building it (its ``check_args``; a backend that
    declares none is checked when it is created)."""
    check = getattr(_module(name), MODEL_MAPPING[name].split(":")[1].replace("create", "check_args"), None)
    if callable(check):  # create -> check_args, create_random -> check_args_random
        check(dict(args), dict(generation or {}))


def sees_images(name: str | None, args: dict[str, str]) -> bool:
    """Whether backend ``name`` with these ``model_args`` has a model that reads images for the language
    stages (its ``sees_images(args)``; a backend that declares none has not)."""
    if not name:
        return False
    check = getattr(_module(name), "sees_images", None)
    return bool(check(args)) if callable(check) else False


def location_args(name: str | None) -> tuple[str, ...]:
    """The backend's ``LOCATION_ARGS`` (empty for no backend or one that declares none)."""
    if not name:
        return ()
    return tuple(getattr(_module(name), "LOCATION_ARGS", ()))


def served_at_args(name: str | None) -> tuple[str, ...]:
    """The backend's ``SERVED_AT_ARGS``: the location args that say *where* a model is served (a server's
    ``base_url``), so two backends that differ in them are two backends even though they hash alike."""
    if not name:
        return ()
    return tuple(getattr(_module(name), "SERVED_AT_ARGS", ()))
