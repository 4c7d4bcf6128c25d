"""The models of a sweep: each distinct backend built once and handed to every variant that needs it.

A backend is identified by its registry name and its ``--model_args`` without the keys that only say where
or how fast (``LOCATION_ARGS``: ``device_map``, ``batch_size``, a server's ``concurrency``...; the same split
as the config hash, :mod:`taravln_local.config.identity`) -- except where the model is served (``SERVED_AT_ARGS``:
a server's ``base_url``): two rows on two servers get two backends, though their config hashes agree. So the six rows of the principle ablation share one 7B
navigator and one translator LLM, loaded once.

A backend serves stages, and one built for fewer stages than a later variant needs (an ``hf`` backend
built for ``decide`` + ``stl`` by the AgriVLN row, then asked to ``translate`` by the T-araVLN row) would
have to be loaded again. So the pool is given every variant's config first and builds each backend, on
first use, for the union of the stages any variant asks of it -- with the models those stages need and
no others (an ``hf`` backend loads its ``llm=`` only for translate / stl, its ``vlm=`` only for decide).

Every backend is wrapped in a :class:`~taravln_local.backends.answer_cache.CachingBackend` over one
:class:`~taravln_local.backends.answer_cache.AnswerCache`, so a translation or subtask list that two
variants share is computed once. A backend is closed once the last variant that uses it has run (its
memory is free for the next model), and every one that is left when the sweep ends or is interrupted.

A backend that cannot be built fails every variant that needs it with the same one-line reason, without
trying to load it again. BERTScore encoders are pooled the same way, by (model, layers).

    pool = ModelPool([v.config for v in variants])  # backends_for(cfg): build_backends(cfg, make=pool.backend)
    for i, v in enumerate(variants):
        run_evaluation(v.config, backends=pool.backends_for, bertscorers=pool.bertscorer)
        pool.done_with(i)
    pool.close()

What this does not merge: one model named in two different backends. ``--model hf --model_args
llm=L,vlm=V`` and ``--model hf --model_args vlm=V`` + ``--llm_model hf --llm_model_args llm=X`` are two
``hf`` backends and each loads ``V``; write the navigator once (``model_args = "vlm=V"``) and the translator
as ``llm_model`` in every row, as the shipped experiment files do. The pool warns when it sees this.
"""

from __future__ import annotations

import logging

from taravln_local.backends.answer_cache import AnswerCache, CachingBackend
from taravln_local.backends.base import Backend, BackendError
from taravln_local.backends.registry import served_at_args
from taravln_local.bertscore import BertScorer, ScorerCache
from taravln_local.config.run_config import RunConfig
from taravln_local.config.identity import output_model_args
from taravln_local.stages import LANGUAGE_STAGES, VLM_STAGES
from taravln_local.runner.backend_pair import (BackendPair, BackendRequest, backend_requests, build_backends,
                                               create_requested)

log = logging.getLogger(__name__)

PoolKey = tuple[str, tuple[tuple[str, str], ...]]


def pool_key(request: BackendRequest) -> PoolKey:
    """What makes two backends the same backend: the registry name, the output-determining model_args, and
    where the model is served (``SERVED_AT_ARGS``: two servers are two backends, though they hash alike)."""
    args = output_model_args(request.name, request.args)
    args.update({k: request.args[k] for k in served_at_args(request.name) if k in request.args})
    return request.name, tuple(sorted(args.items()))


def _requests(cfg: RunConfig) -> list[BackendRequest]:
    nav, llm = backend_requests(cfg)
    return [nav] + ([llm] if llm is not None else [])


def _describe(key: PoolKey) -> str:
    return f"{key[0]} ({','.join(f'{k}={v}' for k, v in key[1]) or 'no model_args'})"


class ModelPool:
    """Backends and BERTScore encoders for the configs of one sweep, in the order they will run."""

    def __init__(self, configs: list[RunConfig]):
        self.cache = AnswerCache()
        self._stages: dict[PoolKey, set[str]] = {}
        self._vision: dict[PoolKey, set[str]] = {}  # of those, the stages whose conversations may carry an image
        self._users: dict[PoolKey, int] = {}  # how many variants use each backend
        self._last: dict[PoolKey, int] = {}
        for i, cfg in enumerate(configs):
            for request in _requests(cfg):
                key = pool_key(request)
                self._stages.setdefault(key, set()).update(request.stages)
                self._vision.setdefault(key, set()).update(request.vision_stages)
                self._users[key] = self._users.get(key, 0) + 1
                self._last[key] = i
        self._built: dict[PoolKey, CachingBackend | BackendError] = {}
        self._built_args: dict[PoolKey, dict[str, str]] = {}
        self._scorers = ScorerCache()
        self._warn_shared_models()

    # ------------------------------------------------------------------ backends
    def backends_for(self, cfg: RunConfig) -> BackendPair:
        """``build_backends`` with the pool as the factory: each backend from the pool (the pool closes them)."""
        return build_backends(cfg, make=self.backend)

    def backend(self, request: BackendRequest) -> Backend:
        """The pool's backend for ``request``: built on first use for every stage any variant asks of it,
        wrapped in the shared answer cache; the pool closes it."""
        key = pool_key(request)
        built = self._built.get(key)
        if isinstance(built, BackendError):
            raise BackendError(f"{built} (as when an earlier variant tried to load it)")
        if built is not None:
            self._note_location(key, request.args)
            return built
        stages = frozenset(self._stages.get(key, set()) | request.stages)
        users = self._users.get(key, 0)
        log.info("building backend %s for %s (used by %d variant%s)", _describe(key), ", ".join(sorted(stages)),
                 users, "" if users == 1 else "s")
        try:
            vision = frozenset(self._vision.get(key, set()) | request.vision_stages)
            inner = create_requested(BackendRequest(request.name, request.args, stages, vision))
        except BackendError as exc:
            self._built[key] = exc
            raise
        self._built[key] = wrapped = CachingBackend(inner, self.cache)
        self._built_args[key] = dict(request.args)
        return wrapped

    def _note_location(self, key: PoolKey, args: dict[str, str]) -> None:
        built = self._built_args.get(key, {})
        differ = sorted(k for k in set(built) | set(args) if built.get(k) != args.get(k))
        if differ:
            log.info("%s is shared with an earlier variant and keeps the %s it was built with (%s)",
                     _describe(key), "/".join(differ), ", ".join(f"{k}={built.get(k)}" for k in differ))

    def _warn_shared_models(self) -> None:
        seen: dict[tuple[str, str], list[PoolKey]] = {}
        for key, stages in self._stages.items():
            if key[0] not in ("hf", "vllm"):  # the in-process backends, which load models by name
                continue
            args = dict(key[1])
            sees = bool(stages & (VLM_STAGES | self._vision.get(key, set())))  # a VLM is loaded
            loads = ([args["llm"]] if stages & LANGUAGE_STAGES and "llm" in args else []) + \
                    ([args["vlm"]] if sees and "vlm" in args else [])
            for name in set(loads):
                seen.setdefault((key[0], name), []).append(key)
        for (backend, name), keys in seen.items():
            if len(keys) > 1:
                log.warning("%s model %s is loaded by %d different backends of this sweep (%s); name it in one "
                            "(e.g. the navigator as model_args vlm=..., translators as llm_model_args) to load it once",
                            backend, name, len(keys), "; ".join(_describe(k) for k in keys))

    def done_with(self, index: int) -> None:
        """The variant at ``index`` has run: close the backends no later variant needs."""
        for key, last in self._last.items():
            if last == index:
                self._close(key)

    def _close(self, key: PoolKey) -> None:
        built = self._built.pop(key, None)
        if isinstance(built, CachingBackend):
            built.close()

    def close(self) -> None:
        for key in list(self._built):
            self._close(key)

    # ----------------------------------------------------------------- BERTScore
    def bertscorer(self, model: str | None, layers: int | None) -> tuple[BertScorer | None, str | None]:
        """``bertscore.load_bertscorer`` once per (model, layers); a failure's reason is kept too."""
        return self._scorers.load(model, layers)
