"""The ``openai`` backend: any OpenAI-compatible chat-completions server (vLLM, SGLang, Ollama,
llama.cpp, OpenAI itself), one HTTP request per conversation, many in flight at once.

Why it looks like this: a server batches concurrent requests itself (vLLM's continuous batching), so the
runner's step batch becomes ``concurrency`` requests in flight from a thread pool over one shared
``httpx.Client`` (keep-alive connections reused). One failed request never raises: after the retry budget
(see :mod:`taravln_local.backends.http_retry`) it comes back as ``Generation(text="", error=...)`` and the
runner aborts only that episode. Only unusable ``model_args`` raise :class:`BackendError`.

    python -m taravln_local.eval run --dataset demo --output_path out/vllm --model openai \\
        --model_args base_url=http://127.0.0.1:8000/v1,llm=Qwen/Qwen2.5-7B-Instruct,vlm=Qwen/Qwen2.5-VL-7B-Instruct,concurrency=16

    backend = create({"base_url": "http://127.0.0.1:8000/v1", "model": "smollm2"}, frozenset({"translate"}))
    [gen] = backend.chat([conversation], GenerationConfig(max_new_tokens=64))

``model_args``: ``base_url`` (default ``http://127.0.0.1:8000/v1``), ``llm`` (translator + STL), ``vlm``
(navigator), ``model`` (fallback for both), ``concurrency`` (8), ``timeout`` (seconds per try, 120),
``max_retries`` (4, i.e. up to 5 tries), ``backoff`` (0.5 s base), ``api_key_env`` (``OPENAI_API_KEY``;
unset variable -> no ``Authorization`` header), ``extra_body`` (a JSON object merged into every request, or
``@file.json`` -- model_args values cannot hold commas), ``server`` (``vllm|sglang|llamacpp|openai``: which
request field carries the answer grammar with ``--guided on``, see :mod:`.openai_guidance`; asked of the
server when absent). The key is read once and appears in no log, ``describe()`` or error text.
``<think>...</think>`` is stripped from answers (raw text kept in ``extra``).

``Generation.latency_s`` is the time of the try that answered (the model's speed, for tokens/s);
``extra["wall_s"]`` adds the failed tries and back-off waits, ``extra["tries"]`` counts the tries.

Importing this module does not import httpx; :func:`create` does.
"""

from __future__ import annotations

import json
import os
import threading
import urllib.parse
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from taravln_local.backends.base import BackendError, Generation, GenerationConfig
from taravln_local.backends.http_retry import RetryPolicy, post_json
from taravln_local.backends.openai_guidance import (
    FIELD_NAMES,
    SERVERS,
    guided_fields,
    server_from_models,
    tagged_answer,
)
from taravln_local.messages import Conversation
from taravln_local.reasoning import strip_think
from taravln_local.stages import LANGUAGE_STAGES, STAGES

NAME = "openai"
DEFAULT_BASE_URL = "http://127.0.0.1:8000/v1"
KNOWN_ARGS = ("base_url", "llm", "vlm", "model", "concurrency", "timeout", "max_retries", "backoff",
              "api_key_env", "extra_body", "server")
# extra_body may tune decoding (chat_template_kwargs, top_k, ...) but not what the backend itself owns.
RESERVED_BODY_KEYS = ("model", "messages", "stream", "n", "structured_outputs", "regex", "grammar", "response_format")
# where the server is and how patiently we talk to it: a new port or timeout is the same run
LOCATION_ARGS = ("base_url", "concurrency", "timeout", "max_retries", "backoff", "api_key_env", "server")


# ------------------------------------------------------------------------------------------ settings
@dataclass(frozen=True)
class OpenAISettings:
    """Validated ``model_args``. ``models`` maps each served stage to the model name sent for it."""

    base_url: str
    models: dict[str, str]
    concurrency: int = 8
    timeout_s: float = 120.0
    retry: RetryPolicy = field(default_factory=RetryPolicy)
    api_key_env: str = "OPENAI_API_KEY"
    extra_body: dict[str, Any] = field(default_factory=dict)
    server: str | None = None  # vllm | sglang | llamacpp | openai; None: ask the server when guided

    @classmethod
    def from_args(cls, args: dict[str, str], stages: frozenset[str]) -> "OpenAISettings":
        unknown = sorted(set(args) - set(KNOWN_ARGS))
        if unknown:
            raise BackendError(f"openai: unknown model_args {unknown}; known: {', '.join(KNOWN_ARGS)}")
        bad = sorted(set(stages) - set(STAGES))
        if bad:
            raise BackendError(f"openai: unknown stages {bad}; known: {', '.join(STAGES)}")

        base_url = args.get("base_url", DEFAULT_BASE_URL).rstrip("/")
        parsed = urllib.parse.urlsplit(base_url)
        if parsed.scheme not in ("http", "https") or not parsed.netloc:
            raise BackendError(f"openai: base_url {redact_url(base_url)!r} is not an http(s) URL")

        models: dict[str, str] = {}
        for stage in sorted(stages):
            own = "llm" if stage in LANGUAGE_STAGES else "vlm"
            name = args.get(own) or args.get("model")
            if not name:
                raise BackendError(f"openai: no model for stage {stage!r}: give {own}=NAME or model=NAME")
            models[stage] = name

        server = args.get("server") or None
        if server is not None and server not in SERVERS:
            raise BackendError(f"openai: server={server!r}; expected one of {', '.join(SERVERS)}")
        retry = RetryPolicy(max_retries=_int(args, "max_retries", 4, minimum=0),
                            backoff_s=_float(args, "backoff", 0.5, minimum=0.0))
        return cls(base_url=base_url, models=models, concurrency=_int(args, "concurrency", 8, minimum=1),
                   timeout_s=_float(args, "timeout", 120.0, minimum=1e-3), retry=retry,
                   api_key_env=args.get("api_key_env", "OPENAI_API_KEY"),
                   extra_body=_extra_body(args.get("extra_body")), server=server)


def _int(args: dict[str, str], key: str, default: int, minimum: int) -> int:
    try:
        value = int(args.get(key, default))
    except ValueError:
        raise BackendError(f"openai: {key}={args[key]!r} is not an integer") from None
    if value < minimum:
        raise BackendError(f"openai: {key} must be >= {minimum}, got {value}")
    return value


def _float(args: dict[str, str], key: str, default: float, minimum: float) -> float:
    try:
        value = float(args.get(key, default))
    except ValueError:
        raise BackendError(f"openai: {key}={args[key]!r} is not a number") from None
    if not value >= minimum:
        raise BackendError(f"openai: {key} must be >= {minimum}, got {value}")
    return value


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
    if not isinstance(body, dict):
        raise BackendError(f"openai: {source} must be a JSON object")
    clash = sorted(set(body) & set(RESERVED_BODY_KEYS))
    if clash:
        raise BackendError(f"openai: extra_body may not set {clash}")
    return body


def redact_url(url: str) -> str:
    """Drop ``user:password@`` from a URL so that it can be logged and put in results."""
    parts = urllib.parse.urlsplit(url)
    if "@" not in parts.netloc:
        return url
    return urllib.parse.urlunsplit(parts._replace(netloc="***@" + parts.netloc.rsplit("@", 1)[1]))


def is_loopback(url: str) -> bool:
    host = (urllib.parse.urlsplit(url).hostname or "").lower()
    return host in ("localhost", "::1") or host.startswith("127.")


# ----------------------------------------------------------------------------------- answer parsing
def parse_completion(payload: Any) -> tuple[str, int, int, dict[str, Any]] | str:
    """A chat-completions JSON -> (text, prompt_tokens, completion_tokens, extra), or a reason string."""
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
    extra: dict[str, Any] = {"finish_reason": choice.get("finish_reason")}
    if isinstance(payload.get("model"), str):
        extra["served_model"] = payload["model"]
    reasoning = message.get("reasoning_content") or message.get("reasoning")
    if isinstance(reasoning, str) and reasoning:
        extra["reasoning"] = reasoning
    text = strip_think(raw)
    if text != raw.strip():
        extra["raw_text"] = raw
    usage = payload.get("usage") if isinstance(payload.get("usage"), dict) else {}
    prompt_tokens = usage.get("prompt_tokens")
    completion_tokens = usage.get("completion_tokens")
    return (text, prompt_tokens if isinstance(prompt_tokens, int) else 0,
            completion_tokens if isinstance(completion_tokens, int) else 0, extra)


# ------------------------------------------------------------------------------------------ backend
class OpenAIChatBackend:
    """See the module docstring. Use :func:`create`; ``close()`` (or ``with``) releases threads and sockets."""

    name = NAME
    needs_language = True

    def __init__(self, settings: OpenAISettings, api_key: str | None):
        import httpx  # lazy: importing taravln_local must not import an HTTP client

        self.settings = settings
        self._api_key = api_key or None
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
        self._pool = ThreadPoolExecutor(max_workers=n, thread_name_prefix="openai-chat")
        self._server: str | None = None
        self._server_lock = threading.Lock()

    # -- protocol
    def chat(self, conversations: list[Conversation], generation: GenerationConfig) -> list[Generation]:
        for conv in conversations:  # a stage we do not serve is a wiring bug: fail loudly, before sending
            stage = conv.meta.get("stage")
            if stage not in self.settings.models:
                raise BackendError(f"openai: conversation stage {stage!r} is not served by this backend "
                                   f"(serves {sorted(self.settings.models)})")
        return list(self._pool.map(lambda conv: self._one(conv, generation), conversations))

    def describe(self) -> dict[str, Any]:
        s = self.settings
        return {"backend": NAME, "base_url": redact_url(s.base_url), "models": dict(s.models),
                "concurrency": s.concurrency, "timeout_s": s.timeout_s, "max_retries": s.retry.max_retries,
                "backoff_s": s.retry.backoff_s, "extra_body": dict(s.extra_body),
                "server": self._server or s.server}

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
            "model": self.settings.models[conv.meta["stage"]],
            "messages": conv.to_openai_messages(),
            "max_tokens": generation.max_new_tokens,
            "temperature": generation.temperature,
            "top_p": generation.top_p,
        }
        if generation.seed is not None:
            body["seed"] = generation.seed
        body.update(self.settings.extra_body)
        if generation.answer_format is not None:
            body.update(guided_fields(self.server_kind(), generation.answer_format))
        return body

    # -- guided decoding
    def server_kind(self) -> str:
        """``server=`` as given, else what ``GET /models`` says (asked once), else vLLM."""
        with self._server_lock:
            return self._server or self._detect_server()

    def _detect_server(self) -> str:
        kind = self.settings.server
        if kind is None:
            try:
                response = self._client.get(self.settings.base_url + "/models")
                kind = server_from_models(response.json()) if response.status_code == 200 else None
            except Exception:  # no /models, not JSON, connection trouble: fall back to vLLM's field
                kind = None
        self._server = kind or "vllm"
        return self._server

    def _check_guided(self, gen: Generation) -> None:
        """A server that refuses the guided field is a setup problem: one clear line, not an abort per episode."""
        status = gen.extra.get("status")
        if gen.error and status in (400, 422):
            kind = self._server
            raise BackendError(
                f"openai: the server refused guided decoding ({FIELD_NAMES[kind]} for server={kind}): "
                f"{gen.error}; set --model_args server=vllm|sglang|llamacpp|openai to the engine at "
                f"{redact_url(self.settings.base_url)}, or run with --guided off")

    def _one(self, conv: Conversation, generation: GenerationConfig) -> Generation:
        try:
            gen = self._request(self._body(conv, generation))
            if generation.answer_format is not None:
                self._check_guided(gen)
                gen.extra["guided"] = True
                gen.text = tagged_answer(self.server_kind(), generation.answer_format, gen.text)
            return gen
        except BackendError:
            raise
        except Exception as exc:  # an unreadable frame, a bad gzip body, ...: that episode, not the batch
            return Generation(text="", error=self._redact(
                f"openai: unexpected {type(exc).__name__}: {exc} at {redact_url(self._url)}"))

    def _request(self, body: dict[str, Any]) -> Generation:
        outcome = post_json(self._client, self._url, body, self.settings.retry)
        extra: dict[str, Any] = {"tries": outcome.tries, "wall_s": outcome.total_s, "status": outcome.status}
        if outcome.retry_reasons:
            extra["retry_reasons"] = [self._redact(r) for r in outcome.retry_reasons]
        where = redact_url(self._url)
        if not outcome.ok:
            tries = f"{outcome.tries} {'try' if outcome.tries == 1 else 'tries'}"
            return Generation(text="", latency_s=outcome.last_try_s, extra=extra,
                              error=self._redact(f"openai: {outcome.error} after {tries} at {where}"))
        parsed = parse_completion(outcome.payload)
        if isinstance(parsed, str):
            return Generation(text="", latency_s=outcome.last_try_s, extra=extra,
                              error=self._redact(f"openai: {parsed} at {where}"))
        text, prompt_tokens, completion_tokens, more = parsed
        extra.update(more)
        return Generation(text=text, prompt_tokens=prompt_tokens, completion_tokens=completion_tokens,
                          latency_s=outcome.last_try_s, extra=extra)

    def _redact(self, text: str) -> str:
        # A server may echo request headers in an error body; the key must not travel into results.
        return text.replace(self._api_key, "***") if self._api_key else text


def create(args: dict[str, str], stages: frozenset[str]) -> OpenAIChatBackend:
    """Registry entry point: validate ``model_args`` (BackendError if unusable) and build the backend."""
    settings = OpenAISettings.from_args(dict(args), frozenset(stages))
    try:
        import httpx  # noqa: F401
    except ImportError:
        raise BackendError("openai: needs httpx (pip install 'taravln_local[openai]')") from None
    return OpenAIChatBackend(settings, os.environ.get(settings.api_key_env))
