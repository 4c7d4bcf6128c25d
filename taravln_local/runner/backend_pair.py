"""The backends a run needs, and the one function that builds them (``run`` and ``sweep`` alike).

A run has a navigator backend (``--model``) and, for the translator and the subtask list, either a separate
language backend (``--llm_model``) or the navigator's own -- unless the navigator is an action policy
(Random / Fixed), which needs no language at all. Which backends and for which stages is
:func:`backend_requests`; building them is :func:`build_backends`, whose ``make`` says how one request
becomes a backend: a plain run creates it from the registry, a sweep's ``ModelPool`` hands out the one it
already loaded for an earlier variant.

With ``--translator_vision first_frame`` the translate stage joins the request's ``vision_stages``, so the VLM of
the backend that translates answers it (``backends/routing.py``): the navigator's backend, or ``--llm_model`` when
that names a VLM; a text-only ``--llm_model`` is refused (:func:`refuse_blind_translator`) before anything runs.

    pair = build_backends(cfg)                     # BackendPair(navigator, llm or None), ours to close
    pair = build_backends(cfg, make=pool.backend)  # the pool's: the pool closes them
    pair.describe()                                # the ``backends`` block of results.json
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Mapping, NamedTuple

from taravln_local.backends.base import Backend, GenerationConfig, parse_model_args
from taravln_local.backends.registry import check_args, create_backend, sees_images
from taravln_local.config.run_config import RunConfig
from taravln_local.errors import UsageError
from taravln_local.config.methods import IMAC
from taravln_local.roles.translator import FIRST_FRAME
from taravln_local.stages import CHECK, DECIDE, LANGUAGE_STAGES, REPAIR, STL, TRANSLATE, VLM_STAGES


@dataclass(frozen=True)
class BackendRequest:
    """One backend a run needs: its registry name, its parsed ``--model_args``, the stages it serves and of
    those the ones whose conversations carry an image (``backends/routing.py``: the VLM answers them)."""

    name: str
    args: dict[str, str]
    stages: frozenset[str]
    vision_stages: frozenset[str] = VLM_STAGES


class BackendPair(NamedTuple):
    """(navigator backend, translator/STL backend or None for action policies); the llm may be the navigator."""

    navigator: Backend
    llm: Backend | None

    def close(self) -> None:
        """Close each backend once (the navigator may serve the language stages too)."""
        self.navigator.close()
        if self.llm is not None and self.llm is not self.navigator:
            self.llm.close()

    def describe(self) -> dict[str, Any]:
        return {"navigator": self.navigator.describe(), "llm": self.llm.describe() if self.llm is not None else None}


#: how a request becomes a backend (see the module docstring)
MakeBackend = Callable[[BackendRequest], Backend]


def translator_sees(cfg: RunConfig) -> bool:
    """Whether the run's translator is shown frame 0'0 (``--translator_vision first_frame``)."""
    return cfg.translator_vision == FIRST_FRAME and cfg.translator


def refuse_blind_translator(cfg: RunConfig) -> None:
    """A seeing translator runs on the navigator's backend (its VLM), or on ``--llm_model`` when that names a
    VLM; a text-only ``--llm_model`` is refused (one line, exit 2), never silently passed over."""
    if translator_sees(cfg) and cfg.llm_model and not sees_images(cfg.llm_model, parse_model_args(cfg.llm_model_args)):
        raise UsageError(f"--translator_vision {cfg.translator_vision}: --llm_model {cfg.llm_model} "
                         f"({cfg.llm_model_args or 'no model_args'}) names no VLM, so the translator could not see "
                         "the frame; give it vlm=<model> (or an image-text-to-text llm=), or drop --llm_model to "
                         "translate on the navigator's VLM")


def backend_requests(cfg: RunConfig) -> tuple[BackendRequest, BackendRequest | None]:
    """(the navigator's backend, a separate translator/STL backend or None: then the navigator's serves them,
    unless it is an action policy, which needs no language at all)."""
    nav_args = parse_model_args(cfg.model_args)
    if cfg.model == "random":
        nav_args.setdefault("seed", str(cfg.seed))
    seeing = VLM_STAGES | (frozenset({TRANSLATE}) if translator_sees(cfg) else frozenset())
    vlm = frozenset({DECIDE} | ({REPAIR, CHECK} if cfg.method == IMAC else set()))  # IMAC's checks see frames
    if cfg.llm_model:
        refuse_blind_translator(cfg)
        return (BackendRequest(cfg.model, nav_args, vlm),
                BackendRequest(cfg.llm_model, parse_model_args(cfg.llm_model_args), LANGUAGE_STAGES, seeing))
    stages = frozenset(vlm | {STL} | ({TRANSLATE} if cfg.translator else set()))
    return BackendRequest(cfg.model, nav_args, stages, seeing), None


def check_requests(cfg: RunConfig, generation: Mapping[str, GenerationConfig]) -> None:
    """Each backend's ``--model_args`` checked as its ``create`` checks them, with nothing built, loaded or sent
    (``registry.check_args``), and the settings it can already tell it cannot take (``server=openai`` with a
    top_k): one line before the run writes anything. ``generation``: each stage's settings (``wiring.py``)."""
    for request in backend_requests(cfg):
        if request is not None:
            check_args(request.name, request.args, {s: g for s, g in generation.items() if s in request.stages})


def check_pair(pair: BackendPair, generation: Mapping[str, GenerationConfig]) -> None:
    """What only a built backend can tell (a server detected as OpenAI's, with a top_k asked for): each backend's
    ``check_generation``, when it has one, after building and before the run claims its folder."""
    for backend in {id(b): b for b in pair if b is not None}.values():  # the navigator's may be the llm's too
        check = getattr(backend, "check_generation", None)
        if callable(check):
            check(generation)


def create_requested(request: BackendRequest) -> Backend:
    """A new backend from the registry (``model_args`` are validated here; a bad one raises BackendError)."""
    return create_backend(request.name, request.args, request.stages, request.vision_stages)


def build_backends(cfg: RunConfig, make: MakeBackend = create_requested) -> BackendPair:
    """The run's backends, each made by ``make``."""
    nav, llm = backend_requests(cfg)
    navigator = make(nav)
    if llm is not None:
        return BackendPair(navigator, make(llm))
    return BackendPair(navigator, navigator if navigator.needs_language else None)
