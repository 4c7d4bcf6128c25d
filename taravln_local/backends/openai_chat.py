"""The ``openai`` backend: any OpenAI-compatible chat-completions server (vLLM, SGLang, Ollama,
llama.cpp, OpenAI itself), one HTTP request per conversation, many in flight at once.

Why it looks like this: a server batches concurrent requests itself (vLLM's continuous batching), so the
runner's step batch becomes ``concurrency`` requests in flight from a thread pool over one shared
``httpx.Client`` (keep-alive connections reused). One failed request never raises: after the retry budget
(see :mod:`taravln_local.backends.http_retry`) it comes back as ``Generation(text="", error=...)`` and the
runner aborts only that episode. Unusable ``model_args`` raise :class:`BackendError`.

Three kinds of failure are kept apart:

- the server is busy, flaky or away (connect errors, timeouts, HTTP 408/429/5xx, a broken body):
  retried within the budget, then an error Generation with ``error_transient=True`` -- a resumed run
  tries the episode again;
- the request or its answer is wrong and would be again (any other 4xx, an answer over the size cap,
  an unreadable frame): an error Generation at once, ``error_transient=False`` -- no resume repeats it;
- our code failed (a ``TypeError`` building a request, say): the exception propagates out of
  :meth:`~OpenAIChatBackend.chat` (the thread pool re-raises it in the caller), so the runner counts
  it as a bug rather than recording an episode the model never saw.

    python -m taravln_local.eval run --dataset demo --output_path out/vllm --model openai \\
        --model_args base_url=http://127.0.0.1:8000/v1,llm=Qwen/Qwen2.5-7B-Instruct,vlm=Qwen/Qwen2.5-VL-7B-Instruct,concurrency=16

    backend = create({"base_url": "http://127.0.0.1:8000/v1", "model": "smollm2"}, frozenset({"translate"}))
    [gen] = backend.chat([conversation], GenerationConfig(max_new_tokens=64))

``model_args``: ``base_url`` (default ``http://127.0.0.1:8000/v1``), ``llm`` (translator + STL), ``vlm``
(navigator, and a translation that sees frame 0'0 with ``--translator_vision first_frame``), ``model`` (fallback
for both), ``concurrency`` (8), ``timeout`` (120 s: the deadline of each HTTP request as a whole -- connect, send and the read of the entire answer, however the server paces its
bytes; see :mod:`.http_deadline`), ``max_retries`` (4, i.e. up to 5 tries, so a conversation takes at
most ``5 * timeout`` plus the capped back-off waits), ``backoff`` (0.5 s base), ``max_response_mb``
(4: a larger answer body is not read, see :mod:`.http_retry`), ``api_key_env`` (``OPENAI_API_KEY``;
unset variable -> no ``Authorization`` header), ``extra_body`` (a JSON object merged into every request, or
``@file.json`` -- model_args values cannot hold commas; server options only: a generation setting such as
``temperature``, ``top_k``, ``seed`` or ``max_tokens`` is refused, see :data:`SAMPLING_BODY_KEYS`),
``server`` (``vllm|sglang|llamacpp|openai``: which request field carries the answer grammar with
``--guided on``, see :mod:`.openai_guidance`; asked of the server when absent; a vLLM's ``GET /version``
picks ``structured_outputs`` or, below 0.12, ``guided_regex``). A guided answer outside its grammar (nor a
budget-cut start of one) was not constrained: it is recorded ``guided: false``, warned about once
(:mod:`.grammar_check`). ``<think>...</think>`` is stripped from answers (raw text kept in ``extra``).

The key comes from the environment only (see :mod:`.credentials`): a secret-looking model_arg
(``api_key=``, ``token=`` ...) or key-shaped value (``sk-...``), an ``extra_body`` (inline or ``@file``) with
a secret-looking field or a key-shaped string anywhere in it, or a ``base_url`` part (``user:pass@``, ``?key=``,
``?sig=``, a key-shaped path segment) is refused with one line, so it can never reach ``run_config.json``,
``results.json`` or ``first_requests.json``. A ``base_url`` with a ``#fragment`` is refused too: every request
would go to the URL before the ``#``. The key is read once and appears in no
log, ``describe()`` or error text; where a server echoes it (in an answer, its reasoning or an error body)
it is replaced by ``[REDACTED]`` before the Generation leaves the backend (``extra["redacted_secrets"]``
counts them). A key sent over plain ``http://`` to a host that is not loopback is warned about once.

Sampling (``temperature > 0`` in ``--gen_kwargs``): every request carries its own ``seed``, derived from the
run's seed and the request's episode, stage and step (:mod:`taravln_local.backends.sample_seeds`; recorded per answer
as ``sample_seed``), so a sampled answer does not depend on which requests share the server with it. ``top_k``
and ``repetition_penalty`` go out in the engine's spelling (llama.cpp: ``repeat_penalty``) and are refused for
``server=openai``, whose API has neither: before anything is written when ``server=openai`` is given
(:func:`check_args`, run while the run is planned), and when the server is detected as OpenAI's, as the run's
backends are built, before the folder is claimed (:meth:`OpenAIChatBackend.check_generation`) -- never as an
error per request. A greedy request carries the run's seed folded into 31 bits (the seed itself below 2**31;
:func:`~taravln_local.backends.sample_seeds.greedy_request_seed`), which every server takes.
``describe()["seed_support"]`` says how far the engine honours a seed.

``Generation.latency_s`` is the time of the try that answered (the model's speed, for tokens/s);
``extra["wall_s"]`` adds the failed tries and back-off waits, ``extra["tries"]`` counts the tries.

Importing this module does not import httpx; :func:`create` does.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import urllib.parse
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

from taravln_local.backends import http_deadline
from taravln_local.backends.base import BackendError, Generation, GenerationConfig
from taravln_local.backends.first_requests import RequestCapture, request_meta, without_image_bytes
from taravln_local.backends.credentials import (
    Redactor,
    check_env_name,
    check_key_value,
    is_loopback,
    refuse_secret_args,
    refuse_url_credentials,
    refuse_url_fragment,
    secret_fields,
    warn_if_plain_http,
)
from taravln_local.backends.grammar_check import under_grammar
from taravln_local.backends.http_retry import MAX_RESPONSE_BYTES, RetryPolicy, post_json, read_capped
from taravln_local.backends.image_models import names_a_vlm
from taravln_local.backends.openai_guidance import (
    SERVERS,
    field_name,
    guided_fields,
    server_from_models,
    tagged_answer,
    vllm_version,
)
from taravln_local.backends.routing import seeing_stages, slot_for
from taravln_local.backends.server_facts import ServerFacts
from taravln_local.messages import Conversation
from taravln_local.config.ranges import Span, read_arg
from taravln_local.reasoning import strip_think
from taravln_local.stages import ALL_STAGES, LANGUAGE_STAGES, VLM_STAGES
from taravln_local.text_safety import cap

NAME = "openai"
DEFAULT_BASE_URL = "http://127.0.0.1:8000/v1"
KNOWN_ARGS = ("base_url", "llm", "vlm", "model", "concurrency", "timeout", "max_retries", "backoff",
              "max_response_mb", "api_key_env", "extra_body", "server")
# extra_body may pass server options (chat_template_kwargs, priority, ...) but not what the backend itself owns.
RESERVED_BODY_KEYS = ("model", "messages", "stream", "n", "structured_outputs", "guided_regex", "regex", "grammar",
                      "response_format")
# Generation settings have one way in, GenerationConfig (the run's budgets and seed), which the answer cache and
# the config hash see. Merged after the body is built, these would override it unseen: a temperature the cache
# takes for greedy, a max_tokens that replaces the stage's budget. Server aliases included (llama.cpp
# n_predict, Ollama num_predict and its "options" block, vLLM/SGLang/llama.cpp samplers).
SAMPLING_BODY_KEYS = (
    "temperature", "top_p", "top_k", "min_p", "typical_p", "top_a", "tfs_z", "top_n_sigma", "seed", "n", "best_of",
    "use_beam_search", "length_penalty", "max_tokens", "max_completion_tokens", "max_new_tokens", "n_predict",
    "num_predict", "min_tokens", "ignore_eos", "mirostat", "mirostat_tau", "mirostat_eta", "dynatemp_range",
    "dynatemp_exponent", "xtc_probability", "xtc_threshold", "samplers")
# blocks some servers read sampling settings from (Ollama's native "options", SGLang's "sampling_params")
SAMPLING_BLOCKS = ("options", "sampling_params")
# where the server is and how patiently we talk to it: a new port or timeout is the same run
LOCATION_ARGS = ("base_url", "concurrency", "timeout", "max_retries", "backoff", "max_response_mb", "api_key_env",
                 "server")
# where the model is served: two rows that differ here are two servers (maybe two GGUFs under one model name),
# so a sweep builds a backend for each, though the config hash leaves the address out
SERVED_AT_ARGS = ("base_url",)

# the request field of a sampling knob where a server's name differs from ours
SAMPLER_FIELDS = {"llamacpp": {"repetition_penalty": "repeat_penalty"}}
# what a per-request seed is worth per engine (recorded with a sampled run's backend description)
SEED_SUPPORT = {"vllm": "per request", "sglang": "per request", "llamacpp": "per request",
                "openai": "best effort: OpenAI documents seed as not guaranteeing the same answer"}

# a /models listing of hundreds of models is some 50 KiB; a larger one is not worth reading to guess the engine
MAX_MODELS_BYTES = 1024 * 1024

log = logging.getLogger(__name__)


# ------------------------------------------------------------------------------------------ settings
@dataclass(frozen=True)
class OpenAISettings:
    """Validated ``model_args``. ``models`` maps each served stage to the model name sent for it."""

    base_url: str
    models: dict[str, str]
    # stages that also come with an image beyond decide (translate with --translator_vision) -> the model sent
    image_models: dict[str, str] = field(default_factory=dict)
    concurrency: int = 8
    timeout_s: float = 120.0
    retry: RetryPolicy = field(default_factory=RetryPolicy)
    max_response_bytes: int = MAX_RESPONSE_BYTES
    api_key_env: str = "OPENAI_API_KEY"
    extra_body: dict[str, Any] = field(default_factory=dict)
    server: str | None = None  # vllm | sglang | llamacpp | openai; None: ask the server when guided

    @classmethod
    def from_args(cls, args: dict[str, str], stages: frozenset[str],
                  vision_stages: frozenset[str] = VLM_STAGES) -> "OpenAISettings":
        refuse_secret_args(NAME, args, KNOWN_ARGS)
        unknown = sorted(set(args) - set(KNOWN_ARGS))
        if unknown:
            raise BackendError(f"openai: unknown model_args {unknown}; known: {', '.join(KNOWN_ARGS)}")
        bad = sorted(set(stages) - set(ALL_STAGES))
        if bad:
            raise BackendError(f"openai: unknown stages {bad}; known: {', '.join(ALL_STAGES)}")

        base_url = args.get("base_url", DEFAULT_BASE_URL).rstrip("/")
        parsed = urllib.parse.urlsplit(base_url)
        refuse_url_credentials(NAME, base_url)
        refuse_url_fragment(NAME, base_url)
        if parsed.scheme not in ("http", "https") or not parsed.netloc:
            raise BackendError(f"openai: base_url {base_url!r} is not an http(s) URL")

        models: dict[str, str] = {}
        for stage in sorted(stages):
            own = slot_for(stage, False, True)
            name = args.get(own) or args.get("model")
            if not name:
                raise BackendError(f"openai: no model for stage {stage!r}: give {own}=NAME or model=NAME")
            models[stage] = name
        # a language stage that sees an image: vlm= (or model=), else llm= (the run checked it names a VLM)
        image_models = {stage: args.get("vlm") or args.get("model") or models[stage]
                        for stage in sorted(seeing_stages(stages, vision_stages) & LANGUAGE_STAGES)}

        server = args.get("server") or None
        if server is not None and server not in SERVERS:
            raise BackendError(f"openai: server={server!r}; expected one of {', '.join(SERVERS)}")
        retry = RetryPolicy(max_retries=_int(args, "max_retries", 4), backoff_s=_float(args, "backoff", 0.5))
        max_mb = _float(args, "max_response_mb", MAX_RESPONSE_BYTES / 2**20)
        return cls(base_url=base_url, models=models, image_models=image_models,
                   concurrency=_int(args, "concurrency", 8),
                   timeout_s=_float(args, "timeout", 120.0), retry=retry,
                   max_response_bytes=int(max_mb * 2**20),
                   api_key_env=check_env_name(NAME, args.get("api_key_env", "OPENAI_API_KEY")),
                   extra_body=_extra_body(args.get("extra_body")), server=server)


#: each number of the model_args, its documented range: NaN, infinities and 20-digit integers are outside all
SPANS: dict[str, Span] = {
    "concurrency": Span(1, 1024, integer=True),
    "timeout": Span(1e-3, 86400.0),  # seconds: a day per request
    "max_retries": Span(0, 100, integer=True),
    "backoff": Span(0.0, 3600.0),  # seconds before the first retry
    "max_response_mb": Span(0.001, 4096.0),  # 1 KiB to 4 GiB
}


def _number(args: dict[str, str], key: str, default: float) -> Any:
    """``args[key]`` (``default`` when not given) as a number within :data:`SPANS`; one line otherwise."""
    value = read_arg(NAME, args, key, SPANS[key])
    return default if value is None else value


def _int(args: dict[str, str], key: str, default: int) -> int:
    return int(_number(args, key, default))


def _float(args: dict[str, str], key: str, default: float) -> float:
    return float(_number(args, key, default))


def engine_knobs(generation: GenerationConfig) -> dict[str, Any]:
    """The settings of ``generation`` only an engine's own API takes (top_k, the repetition penalty), neutral
    values (top_k 0, a penalty of 1) left out: they change nothing and are not sent."""
    wanted = {"top_k": generation.top_k or None, "repetition_penalty": generation.repetition_penalty}
    return {k: v for k, v in wanted.items() if v is not None and v != 1.0}


def no_such_knob(wanted: Mapping[str, Any], stage: str | None = None, detected: bool = False) -> str:
    """The one line refusing ``wanted`` on the OpenAI API (the flag named by the stage's role)."""
    flag = ("--llm_gen_kwargs" if stage in LANGUAGE_STAGES else "--gen_kwargs") if stage else \
        "--gen_kwargs / --llm_gen_kwargs"
    given = ", ".join(f"{k}={v}" for k, v in wanted.items())
    server = "the server answers as OpenAI's API (GET /models)" if detected else "server=openai"
    return (f"openai: {flag} {given}: {server}, and the OpenAI API has no {' or '.join(wanted)}; drop it, or name "
            f"the engine with --model_args server=vllm|sglang|llamacpp")


def check_args(args: dict[str, str], generation: Mapping[str, GenerationConfig] | None = None) -> None:
    """``--model_args`` checked as :func:`create` checks them, with nothing built or sent, before a run writes
    anything (:func:`taravln_local.backends.registry.check_args`); with ``server=openai``, also each stage's
    settings in ``generation`` that the OpenAI API has no knob for."""
    settings = OpenAISettings.from_args(dict(args), frozenset())
    if settings.server != "openai":
        return
    for stage, gen in sorted((generation or {}).items()):
        wanted = engine_knobs(gen)
        if wanted:
            raise BackendError(no_such_knob(wanted, stage))


def _extra_body(text: str | None) -> dict[str, Any]:
    if not text:
        return {}
    source = "extra_body"
    if text.startswith("@"):
        source = text[1:]
        try:
            text = Path(source).read_text(encoding="utf-8")
        except OSError as exc:
            raise BackendError(f"openai: cannot read extra_body file {source!r}: {exc}") from None
    try:
        body = json.loads(text)
    except ValueError as exc:
        raise BackendError(f"openai: {source} is not JSON: {exc}") from None
    except RecursionError:
        raise BackendError(f"openai: {source} is nested deeper than Python's stack; not a request body") from None
    if not isinstance(body, dict):
        raise BackendError(f"openai: {source} must be a JSON object")
    clash = sorted(set(body) & set(RESERVED_BODY_KEYS))
    if clash:
        raise BackendError(f"openai: extra_body may not set {clash}")
    _refuse_sampling(body, source)
    secret = secret_fields(body)
    if secret:
        raise BackendError(f"openai: extra_body may not carry credentials ({', '.join(secret)}); "
                           f"give the key through api_key_env=NAME (an environment variable)")
    return body


def _refuse_sampling(body: dict[str, Any], source: str) -> None:
    """One line naming the first generation setting in ``body`` (or in one of its :data:`SAMPLING_BLOCKS`)."""
    blocks = [("", body)] + [(f"{name}.", body[name]) for name in SAMPLING_BLOCKS if isinstance(body.get(name), dict)]
    for prefix, block in blocks:
        key = next((k for k in block if k in SAMPLING_BODY_KEYS), None)
        if key is not None:
            raise BackendError(
                f"openai: {source} may not set {prefix}{key}: generation settings come from the run (token "
                f"budgets and sampling in --gen_kwargs / --llm_gen_kwargs, --seed), where the answer cache and "
                f"the config hash see them")


# ----------------------------------------------------------------------------------- answer parsing
def parse_completion(payload: Any) -> tuple[str, int, int, dict[str, Any]] | str:
    """A chat-completions JSON -> (text, prompt_tokens, completion_tokens, extra), or a reason string.

    Every fact besides the text is checked and capped here (:mod:`.server_facts`): what the server sent in
    the wrong type or size is unknown, and named in ``extra["refused_facts"]``."""
    if not isinstance(payload, dict):
        return f"malformed response (a JSON {type(payload).__name__}, not an object)"
    choices = payload.get("choices")
    if not isinstance(choices, list) or not choices:
        detail = payload.get("error")
        return "malformed response (no choices" + (f"; error: {str(detail)[:160]}" if detail else "") + ")"
    choice = choices[0]
    message = choice.get("message") if isinstance(choice, dict) else None
    if not isinstance(message, dict) or "content" not in message:
        return "malformed response (choices[0] has no message.content)"
    raw = message.get("content")
    if raw is None:  # e.g. a reasoning model that spent every token thinking
        raw = ""
    if not isinstance(raw, str):
        return f"malformed response (message.content is a {type(raw).__name__})"
    facts = ServerFacts()
    extra: dict[str, Any] = {"finish_reason": facts.text("finish_reason", choice.get("finish_reason"))}
    served = facts.text("served_model", payload.get("model"))
    if served is not None:
        extra["served_model"] = served
    reasoning = message.get("reasoning_content") or message.get("reasoning")
    if isinstance(reasoning, str) and reasoning:
        extra["reasoning"] = cap(reasoning)[0]  # never recorded; capped like the answer all the same
    text = strip_think(raw)
    if text != raw.strip():
        extra["raw_text"] = cap(raw)[0]
    usage = payload.get("usage")
    if not isinstance(usage, dict):
        if usage is not None:
            facts.text("usage", usage)  # refused: not an object
        usage = {}
    prompt_tokens = facts.tokens("prompt_tokens", usage.get("prompt_tokens"))
    completion_tokens = facts.tokens("completion_tokens", usage.get("completion_tokens"))
    if facts.refused:
        extra["refused_facts"] = facts.refused
    return text, prompt_tokens, completion_tokens, extra


# ------------------------------------------------------------------------------------------ backend
class OpenAIChatBackend:
    """See the module docstring. Use :func:`create`; ``close()`` (or ``with``) releases threads and sockets."""

    name = NAME
    needs_language = True

    def __init__(self, settings: OpenAISettings, api_key: str | None):
        import httpx  # lazy: importing taravln_local must not import an HTTP client

        refuse_url_credentials(NAME, settings.base_url)  # settings made by hand too: the URLs we print stay clean
        refuse_url_fragment(NAME, settings.base_url)
        self.settings = settings
        self._api_key = api_key or None
        if self._api_key:
            check_key_value(NAME, settings.api_key_env, self._api_key)
            warn_if_plain_http(NAME, settings.base_url, settings.api_key_env)
        self._redact_answer = Redactor(self._api_key)  # a placeholder key (EMPTY) is left in answers
        self._redact_error = Redactor(self._api_key, min_chars=1)  # our own text: always
        self._url = settings.base_url + "/chat/completions"
        headers = {"Authorization": f"Bearer {self._api_key}"} if self._api_key else {}
        n = settings.concurrency
        self._client = httpx.Client(
            headers=headers,
            timeout=httpx.Timeout(settings.timeout_s, connect=min(settings.timeout_s, 10.0)),
            limits=httpx.Limits(max_connections=n, max_keepalive_connections=n),
            # An HTTP(S)_PROXY from the environment is right for a remote API, wrong for a local server.
            trust_env=not is_loopback(settings.base_url),
        )
        if not http_deadline.install(self._client):
            log.warning("openai: httpx %s is laid out differently than expected: the %g s request deadline is "
                        "checked between reads only", httpx.__version__, settings.timeout_s)
        self._pool = ThreadPoolExecutor(max_workers=n, thread_name_prefix="openai-chat")
        self._server: str | None = None
        self._vllm_version: tuple[int, ...] | None = None  # GET /version of a vLLM: which guided field it reads
        self._server_lock = threading.Lock()
        self._unguided_warned = False
        self._refused_seen: set[str] = set()
        self._sampled = False  # a sampled request went out: describe() says how far its seed holds
        self._capture = RequestCapture()  # a stage's first request, when a run asks (first_requests.py)

    # -- protocol
    def chat(self, conversations: list[Conversation], generation: GenerationConfig) -> list[Generation]:
        for conv in conversations:  # a stage we do not serve is a wiring bug: fail loudly, before sending
            stage = conv.meta.get("stage")
            if stage not in self.settings.models:
                raise BackendError(f"openai: conversation stage {stage!r} is not served by this backend "
                                   f"(serves {sorted(self.settings.models)})")
        if conversations:  # the batch's first request, body built once more (only while a run's watch asks)
            self._capture.offer(lambda: self._request_entry(conversations[0], generation))
        return list(self._pool.map(lambda conv: self._one(conv, generation), conversations))

    def request_capture(self, stage: str, carries_image: bool | None = None) -> RequestCapture:
        """Where this backend keeps a first request (``backends/first_requests.py``): one for every stage."""
        return self._capture

    def model_for(self, conv: Conversation) -> str:
        """The model name sent for ``conv``: its stage's, or the image model's when it carries an image
        (``routing.py``)."""
        stage = conv.meta["stage"]
        if conv.images and stage in self.settings.image_models:
            return self.settings.image_models[stage]
        return self.settings.models[stage]

    def _request_entry(self, conv: Conversation, generation: GenerationConfig) -> dict[str, Any]:
        """The request body as sent, each image as ``<image WxH jpeg, N bytes>``, never the key or the bytes."""
        try:
            body = without_image_bytes(self._body(conv, generation))
        except OSError as exc:  # the frame is unreadable: the request itself fails the same way
            return {"form": "request body", "backend": NAME, "error": f"{type(exc).__name__}: {exc}"}
        return {**request_meta(conv), "form": "request body", "backend": NAME, "url": self._url, "body": body}

    def describe(self) -> dict[str, Any]:
        s = self.settings
        return {"backend": NAME, "base_url": s.base_url, "models": dict(s.models),
                **({"image_models": dict(s.image_models)} if s.image_models else {}),
                "concurrency": s.concurrency, "timeout_s": s.timeout_s, "max_retries": s.retry.max_retries,
                "backoff_s": s.retry.backoff_s, "max_response_bytes": s.max_response_bytes,
                "extra_body": dict(s.extra_body), "server": self._server or s.server,
                **({"seed_support": self.seed_support()} if self._sampled else {})}

    def close(self) -> None:
        self._pool.shutdown(wait=True)
        self._client.close()

    def __enter__(self) -> "OpenAIChatBackend":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- one request
    def _body(self, conv: Conversation, generation: GenerationConfig) -> dict[str, Any]:
        body: dict[str, Any] = {
            "model": self.model_for(conv),
            "messages": conv.to_openai_messages(),
            "max_tokens": generation.max_new_tokens,
            "temperature": generation.temperature,
            "top_p": generation.top_p,
        }
        seed = generation.request_seed(conv.meta)  # sampling: this request's own seed (sample_seeds.py)
        if seed is not None:
            body["seed"] = seed
        body.update(self.sampler_fields(generation))
        body.update(self.settings.extra_body)
        if generation.answer_format is not None:
            body.update(guided_fields(self.server_kind(), generation.answer_format, self._vllm_version))
        return body

    # -- sampling
    def sampler_fields(self, generation: GenerationConfig) -> dict[str, Any]:
        """top_k and the repetition penalty in the server's spelling; a neutral value is not sent (the chat
        completions API has neither knob, and no engine changes anything for top_k 0 or a penalty of 1)."""
        wanted = engine_knobs(generation)
        if not wanted:
            return {}
        kind = self.server_kind()
        if kind == "openai":
            raise BackendError(no_such_knob(wanted))
        return {SAMPLER_FIELDS.get(kind, {}).get(k, k): v for k, v in wanted.items()}

    def check_generation(self, generation: Mapping[str, GenerationConfig]) -> None:
        """Refuse, before a run claims its folder, settings this server cannot take (``generation``: each stage's);
        asks the server what it is (``GET /models``, once) only when a stage sets top_k or a repetition penalty."""
        for stage in sorted(set(generation) & set(self.settings.models)):
            wanted = engine_knobs(generation[stage])
            if wanted and self.server_kind() == "openai":
                raise BackendError(no_such_knob(wanted, stage, detected=self.settings.server is None))

    def seed_support(self) -> str:
        """How far a per-request seed fixes a sampled answer on this server (written into results.json)."""
        return SEED_SUPPORT.get(self.server_kind(), SEED_SUPPORT["vllm"])

    # -- guided decoding
    def server_kind(self) -> str:
        """``server=`` as given, else what ``GET /models`` says (asked once), else vLLM."""
        with self._server_lock:
            return self._server or self._detect_server()

    def _detect_server(self) -> str:
        import httpx

        kind = self.settings.server
        if kind is None:
            try:
                with http_deadline.deadline(self.settings.timeout_s) as budget:
                    with self._client.stream("GET", self.settings.base_url + "/models") as response:
                        data, over = read_capped(response, MAX_MODELS_BYTES, budget)
                ok = response.status_code == 200 and not over
                kind = server_from_models(json.loads(data)) if ok else None
            except (httpx.HTTPError, ValueError, RecursionError):  # no /models, not JSON, ...: vLLM's field
                kind = None
        kind = kind or "vllm"
        if kind == "vllm":
            self._vllm_version = vllm_version(self._get_json("/version"))
        self._server = kind
        return self._server

    def _get_json(self, path: str) -> object:
        """``GET`` a small JSON document at the server's root (``/version`` is not under ``/v1``); None if absent."""
        import httpx

        root = self.settings.base_url.removesuffix("/v1")
        try:
            with http_deadline.deadline(self.settings.timeout_s) as budget:
                with self._client.stream("GET", root + path) as response:
                    data, over = read_capped(response, MAX_MODELS_BYTES, budget)
            return json.loads(data) if response.status_code == 200 and not over else None
        except (httpx.HTTPError, ValueError, RecursionError):
            return None

    def _check_guided(self, gen: Generation) -> None:
        """A server that refuses the guided field is a setup problem: one clear line, not an abort per episode."""
        status = gen.extra.get("status")
        if gen.error and status in (400, 422):
            kind = self._server
            raise BackendError(
                f"openai: the server refused guided decoding ({field_name(kind, self._vllm_version)} for "
                f"server={kind}): "
                f"{gen.error}; set --model_args server=vllm|sglang|llamacpp|openai to the engine at "
                f"{self.settings.base_url}, or run with --guided off")

    def _one(self, conv: Conversation, generation: GenerationConfig) -> Generation:
        """One conversation's answer. Only failures of the exchange become error Generations; anything
        else (a bug) propagates -- see the module docstring."""
        try:
            body = self._body(conv, generation)
        except OSError as exc:  # an unreadable frame fails its conversation, not the batch; it will again
            return self._redacted(Generation(text="", error=f"openai: cannot read image: {type(exc).__name__}: {exc}",
                                             error_transient=False))
        gen = self._redacted(self._request(body))
        if generation.sampled:
            gen.extra["sample_seed"] = body["seed"]
            self._sampled = True
        if generation.answer_format is not None:
            self._check_guided(gen)
            raw, gen.text = gen.text, tagged_answer(self.server_kind(), generation.answer_format, gen.text)
            gen.extra["guided"] = self._was_guided(gen, generation.answer_format, raw)
        return gen

    def _was_guided(self, gen: Generation, answer_format: Any, raw: str) -> bool:
        """False for an answer the grammar does not allow (see :mod:`.grammar_check`); warned about once.
        OpenAI's JSON schema bounds no text length, so there the test is that the object had the schema's shape
        (``tagged_answer`` rewrote it) or was cut by the budget."""
        finish, kind = gen.extra.get("finish_reason"), self.server_kind()
        if kind == "openai":
            allowed = gen.text != raw or finish == "length"
        else:
            allowed = under_grammar(answer_format, gen.text, finish)
        if gen.error is not None or allowed:
            return True
        if not self._unguided_warned:  # a race here costs at most a second identical line
            self._unguided_warned = True
            version = self._vllm_version
            said = f" {'.'.join(map(str, version))}" if kind == "vllm" and version else ""
            log.warning("openai: a %s answer from %s is outside its grammar (finish_reason=%s): the server (%s%s) "
                        "did not apply %s; such answers are recorded guided: false", answer_format.stage,
                        self.settings.base_url, finish, kind, said, field_name(kind, version))
        return False

    def _request(self, body: dict[str, Any]) -> Generation:
        s = self.settings
        outcome = post_json(self._client, self._url, body, s.retry, deadline_s=s.timeout_s,
                            max_bytes=s.max_response_bytes)
        extra: dict[str, Any] = {"tries": outcome.tries, "wall_s": outcome.total_s, "status": outcome.status}
        if outcome.retry_reasons:
            extra["retry_reasons"] = list(outcome.retry_reasons)
        where = self._url
        if not outcome.ok:
            tries = f"{outcome.tries} {'try' if outcome.tries == 1 else 'tries'}"
            return Generation(text="", latency_s=outcome.last_try_s, extra=extra, error_transient=outcome.transient,
                              error=f"openai: {outcome.error} after {tries} at {where}")
        parsed = parse_completion(outcome.payload)
        if isinstance(parsed, str):
            return Generation(text="", latency_s=outcome.last_try_s, extra=extra, error=f"openai: {parsed} at {where}")
        text, prompt_tokens, completion_tokens, more = parsed
        extra.update(more)
        self._warn_refused(more.get("refused_facts", ()))
        return Generation(text=text, prompt_tokens=prompt_tokens, completion_tokens=completion_tokens,
                          latency_s=outcome.last_try_s, extra=extra)

    def _warn_refused(self, names: Iterable[str]) -> None:
        """Each kind of unusable fact is logged once per backend; every answer still records its own."""
        new = [name for name in names if name not in self._refused_seen]
        if new:
            self._refused_seen.update(new)
            log.warning("openai: the server at %s sent %s of the wrong type or size: recorded as unknown "
                        "(generation.refused_facts)", self._url, ", ".join(new))

    def _redacted(self, gen: Generation) -> Generation:
        """The key's value out of everything a server sent back (answer, reasoning, error bodies)."""
        gen.text, n = self._redact_answer.text(gen.text)
        reasons = gen.extra.pop("retry_reasons", None)
        gen.extra, n_extra = self._redact_answer.value(gen.extra)
        n += n_extra
        if reasons is not None:
            gen.extra["retry_reasons"], n_reasons = self._redact_error.value(reasons)
            n += n_reasons
        if gen.error is not None:
            gen.error, n_error = self._redact_error.text(gen.error)
            n += n_error
        if n:
            gen.extra["redacted_secrets"] = n
        return gen


def create(args: dict[str, str], stages: frozenset[str],
           vision_stages: frozenset[str] = VLM_STAGES) -> OpenAIChatBackend:
    """Registry entry point: validate ``model_args`` (BackendError if unusable) and build the backend;
    ``vision_stages``: the stages whose conversations carry an image (``routing.py``)."""
    settings = OpenAISettings.from_args(dict(args), frozenset(stages), frozenset(vision_stages))
    try:
        import httpx  # noqa: F401
    except ImportError:
        raise BackendError("openai: needs httpx (pip install 'taravln_local[openai]')") from None
    return OpenAIChatBackend(settings, os.environ.get(settings.api_key_env))


def sees_images(args: dict[str, str]) -> bool:
    """Whether these model_args see images in the language stages: a ``vlm=``, or a ``model=`` (else ``llm=``)
    that a model card names a VLM (``image_models.py``): the model such a translation is sent to."""
    return bool(args.get("vlm")) or names_a_vlm(args.get("model") or args.get("llm"))
