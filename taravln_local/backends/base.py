"""The backend protocol: one batch of conversations in, one generation per conversation out.

Every way of producing model text -- transformers in-process, an OpenAI-compatible server, a
recorded responses file, the paper's Random/Fixed policies -- implements :class:`Backend`.
The runner and the roles only ever see this protocol, so none of them imports torch.

    backend = registry.create_backend("random", {"seed": "0"}, frozenset({"decide"}))
    [gen] = backend.chat([conversation], GenerationConfig(max_new_tokens=256))
    gen.text, gen.prompt_tokens, gen.latency_s

A backend is told which stage a conversation belongs to through ``Conversation.meta["stage"]``
(``translate``, ``stl`` or ``decide``, see :mod:`taravln_local.stages`); one call never mixes stages.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, Mapping, Protocol, runtime_checkable

from taravln_local.errors import BackendError
from taravln_local.answer_grammar import AnswerFormat
from taravln_local.messages import Conversation
from taravln_local.config.model_args import parse_model_args
from taravln_local.backends.sample_seeds import greedy_request_seed, request_seed

# re-exported: both live in neutral modules (report/ reads model_args without importing backends/)
__all__ = ["Backend", "BackendError", "Generation", "GenerationConfig", "parse_model_args"]


@dataclass(frozen=True)
class GenerationConfig:
    """Decoding settings; ``temperature == 0`` means greedy (the default, so runs repeat).

    Sampling (``temperature > 0``) is reproducible per request: each conversation samples with
    :meth:`request_seed`, derived from ``seed`` and the conversation's identity (:mod:`taravln_local.backends.sample_seeds`),
    so its answer never depends on the batch it came in. ``top_k`` None or 0 and ``top_p`` 1.0 filter
    nothing; ``repetition_penalty`` None leaves the backend's own (hf: the checkpoint's generation config).

    ``answer_format`` (an :class:`~taravln_local.answer_grammar.AnswerFormat`, with ``--guided on``)
    constrains the answer to its stage's grammar, in each backend's native form; None: free text.

        gen = GenerationConfig(max_new_tokens=64, temperature=0.7, top_p=0.8, seed=3)
        gen.request_seed(conversation.meta)      # the seed this conversation samples with
    """

    max_new_tokens: int = 256
    temperature: float = 0.0
    top_p: float = 1.0
    top_k: int | None = None
    repetition_penalty: float | None = None
    seed: int | None = None
    answer_format: AnswerFormat | None = None

    @property
    def sampled(self) -> bool:
        return self.temperature > 0

    def request_seed(self, meta: Mapping[str, object]) -> int | None:
        """The seed of one request: derived per conversation when sampling; else ``seed`` in the range every
        server takes (:func:`~taravln_local.backends.sample_seeds.greedy_request_seed`: the seed itself below 2**31)."""
        if not self.sampled:
            return greedy_request_seed(self.seed)
        return request_seed(self.seed or 0, meta)

    def to_dict(self) -> dict[str, Any]:
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["answer_format"] = self.answer_format.stage if self.answer_format is not None else None
        return out


@dataclass
class Generation:
    """One answer. ``error`` is set (and ``text`` empty) when the backend gave up on this request;
    the runner then aborts that episode with the error as its reason instead of crashing the run.

    ``error_transient`` says whether trying again later may succeed (a server down, a timeout: a resumed
    run retries the episode) or not (a request the server rejects as malformed, out of memory at batch
    size 1: retrying on every resume would only repeat it)."""

    text: str
    prompt_tokens: int = 0
    completion_tokens: int = 0
    latency_s: float = 0.0
    error: str | None = None
    error_transient: bool = True
    extra: dict[str, Any] = field(default_factory=dict)


@runtime_checkable
class Backend(Protocol):
    name: str
    #: False for action policies (Random, Fixed): they need no translator and no subtask list.
    needs_language: bool

    def chat(self, conversations: list[Conversation], generation: GenerationConfig) -> list[Generation]:
        """Answer every conversation; same length and order as the input."""
        ...

    def describe(self) -> dict[str, Any]:
        """What determines this backend's outputs (model ids, dtype, quantization, ...) for results.json."""
        ...

    def close(self) -> None:
        ...
