"""Retrying one JSON POST to a model server: which failures are worth another try, how long to wait,
and how long and how large one try may be.

Why a module of its own: the retry policy is the part of a server backend that decides whether a run
survives a busy or flaky server, so it is written once, tested directly (no server needed), and kept
free of the HTTP client -- ``httpx`` is imported only inside :func:`post_json`, so importing this module
(and ``taravln_local``) stays light.

Policy (what vLLM, SGLang, Ollama and OpenAI need in practice):

- retry on HTTP 408, 429 and 5xx, on timeouts and on transport errors (refused or dropped connections,
  a truncated body): the server is busy, flaky or away now and may be fine later -- such a failure is
  *transient* (``outcome.transient``: a resumed run tries the episode again);
- a 2xx whose body is not JSON or cannot be decoded is not retried now (the server answered, badly)
  but stays transient;
- never retry any other 4xx (or a 3xx: redirects are not followed): a bad request stays bad, so the
  caller gets the status and the server's reason at once, marked not transient;
- wait ``backoff * 2**k`` (k = 0, 1, ...), capped, times a jitter in [0.5, 1] so that many concurrent
  requests that failed together do not come back together; a ``Retry-After`` / ``retry-after-ms``
  header raises the wait to what the server asked for (itself capped, so one header cannot stall a run).

Limits of one try:

- ``deadline_s``: the whole try -- connect, send, and the read of the entire answer -- ends by then,
  however the server paces its bytes (see :mod:`.http_deadline`); it counts as a timeout;
- ``max_bytes`` (default :data:`MAX_RESPONSE_BYTES`, 4 MiB): the body is streamed and reading stops at
  the cap (a ``Content-Length`` above it is refused before reading), so a 1 GB answer never lands in
  memory. Decompression happens per network read, so at most one read's worth of inflated data (64 KiB
  times the compression ratio) comes on top. An answer over the cap is an error, not retried and not
  transient: the same request would get the same answer. A chat completion is a few KiB; only many
  logprobs (``top_logprobs=20`` over thousands of tokens, which we never ask for) come near 4 MiB.
  Error bodies are read up to 64 KiB: only a 200-character reason is kept from them.

A failure the HTTP exchange cannot explain -- a ``TypeError`` building the request, say -- is a bug,
not a server's fault: it propagates.

    policy = RetryPolicy(max_retries=4, backoff_s=0.5)
    outcome = post_json(client, "http://127.0.0.1:8000/v1/chat/completions", body, policy, deadline_s=120)
    outcome.ok, outcome.status, outcome.tries, outcome.payload, outcome.error, outcome.transient
"""

from __future__ import annotations

import email.utils
import json
import random
import time
from contextlib import nullcontext
from dataclasses import dataclass, field
from typing import Any, Callable

from taravln_local.backends.http_deadline import Budget, deadline


@dataclass(frozen=True)
class RetryPolicy:
    """``max_retries`` counts the tries *after* the first, so a request is sent at most ``1 + max_retries`` times."""

    max_retries: int = 4
    backoff_s: float = 0.5
    max_backoff_s: float = 30.0
    max_retry_after_s: float = 60.0

    def __post_init__(self) -> None:
        if self.max_retries < 0:
            raise ValueError(f"max_retries must be >= 0, got {self.max_retries}")
        if self.backoff_s < 0 or self.max_backoff_s < 0 or self.max_retry_after_s < 0:
            raise ValueError("backoff times must be >= 0")

    @property
    def max_tries(self) -> int:
        return 1 + self.max_retries

    def delay(self, retry_index: int, retry_after_s: float | None = None, rng: Callable[[], float] = random.random) -> float:
        """Seconds to wait before retry number ``retry_index`` (0 for the first retry)."""
        base = min(self.max_backoff_s, self.backoff_s * (2.0**retry_index))
        wait = base * (0.5 + 0.5 * rng())
        if retry_after_s is not None:
            wait = max(wait, min(retry_after_s, self.max_retry_after_s))
        return wait


def is_retryable_status(status: int) -> bool:
    """408 (the server timed the request out), 429 (too many requests) and 5xx: worth another try."""
    return status in (408, 429) or 500 <= status <= 599


def parse_retry_after(headers: Any, now: float | None = None) -> float | None:
    """Seconds from ``retry-after-ms`` (OpenAI) or ``Retry-After`` (seconds or an HTTP date); None if absent or bad."""
    ms = headers.get("retry-after-ms")
    if ms is not None:
        try:
            return max(0.0, float(ms) / 1000.0)
        except ValueError:
            pass
    value = headers.get("retry-after")
    if value is None:
        return None
    value = value.strip()
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    if when is None:
        return None
    return max(0.0, when.timestamp() - (time.time() if now is None else now))


#: Largest response body read; a larger one is refused (see the module docstring).
MAX_RESPONSE_BYTES = 4 * 1024 * 1024
#: Largest error body read: only a short reason is kept from it.
MAX_ERROR_BYTES = 64 * 1024


@dataclass
class PostOutcome:
    """What one logical request came to. ``error`` is one line (the caller redacts credentials);
    ``payload`` is the decoded JSON of a 2xx answer (or None when the body was not JSON -- see
    ``error``); ``transient`` says whether the same request may succeed later (see the module docstring)."""

    ok: bool
    tries: int
    status: int | None = None
    payload: Any = None
    error: str | None = None
    last_try_s: float = 0.0
    total_s: float = 0.0
    retry_reasons: list[str] = field(default_factory=list)
    transient: bool = True


def _short(text: str, limit: int = 200) -> str:
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _mib(n: int) -> str:
    return f"{n / 2**20:g} MiB"


def read_capped(response: Any, limit: int, budget: Budget | None = None) -> tuple[bytes, bool]:
    """The (decoded) body of a streamed ``httpx`` response, up to ``limit`` bytes; True if it was longer
    (then reading stopped there, or did not start when ``Content-Length`` already said so).

    ``budget`` is checked between reads as well: :func:`.http_deadline.install` bounds each read, but
    when it could not (an httpx laid out differently) this still stops a body dripped past the deadline."""
    import httpx

    declared = response.headers.get("content-length")
    if declared is not None and declared.strip().isdigit() and int(declared) > limit:
        return b"", True
    data = bytearray()
    for chunk in response.iter_bytes():
        data += chunk
        if len(data) > limit:
            return bytes(data[:limit]), True
        if budget is not None and budget.spent():
            raise httpx.ReadTimeout(f"the request's {budget.seconds:g} s deadline passed")
    return bytes(data), False


def _text(data: bytes, response: Any) -> str:
    try:
        return data.decode(response.charset_encoding or "utf-8", errors="replace")
    except LookupError:  # a charset Python does not know: JSON is UTF-8 anyway
        return data.decode("utf-8", errors="replace")


@dataclass
class _Answer:
    """A try that ends the request: ``ok`` with the decoded ``payload``, or ``error`` (``transient`` or not)."""

    ok: bool
    payload: Any = None
    error: str | None = None
    transient: bool = True


@dataclass
class _Retry:
    """A try worth repeating: why, and how long the server asked us to wait (None: it did not say)."""

    reason: str
    retry_after: float | None = None


def _verdict(status: int, data: bytes, over: bool, response: Any, max_bytes: int) -> _Answer | _Retry:
    """What a try that got an HTTP answer comes to (see the module docstring's policy)."""
    ok = 200 <= status < 300
    if ok and over:
        return _Answer(False, error=f"response too large (HTTP {status}, body over the {_mib(max_bytes)} cap; "
                                    f"not read further)", transient=False)
    text = _text(data, response)
    if ok:
        try:
            return _Answer(True, payload=json.loads(text))
        except (ValueError, RecursionError):  # not JSON, or nested deeper than Python's stack
            return _Answer(False, error=f"malformed response (HTTP {status}, body is not JSON: {_short(text, 120)!r})")
    reason = f"HTTP {status}" + (f" ({_short(text)})" if text.strip() else "")
    if not is_retryable_status(status):
        return _Answer(False, error=reason, transient=False)
    return _Retry(reason, parse_retry_after(response.headers))


def _one_try(client: Any, url: str, body: dict[str, Any], deadline_s: float | None,
             max_bytes: int) -> tuple[int | None, _Answer | _Retry, float]:
    """Send ``body`` once: ``(status, verdict, seconds the try took)``; raises only what is a bug."""
    import httpx  # lazy: see the module docstring

    t_try = time.perf_counter()
    status: int | None = None
    budget: Budget | None = None
    try:
        with nullcontext() if deadline_s is None else deadline(deadline_s) as budget:
            with client.stream("POST", url, json=body) as response:
                status = response.status_code
                limit = max_bytes if 200 <= status < 300 else MAX_ERROR_BYTES
                data, over = read_capped(response, limit, budget)
    except httpx.TimeoutException as exc:
        if budget is not None and budget.spent(1e-3):
            reason = f"timeout ({type(exc).__name__}: the request's {deadline_s:g} s deadline passed)"
        else:
            reason = f"timeout ({type(exc).__name__}: {_short(str(exc)) or 'timed out'})"
        return None, _Retry(reason), time.perf_counter() - t_try
    except httpx.TransportError as exc:  # refused, reset, dropped mid-body, ...
        return None, _Retry(f"{type(exc).__name__}: {_short(str(exc)) or 'connection error'}"), \
            time.perf_counter() - t_try
    except httpx.DecodingError as exc:  # a Content-Encoding the body does not match: a broken answer
        error = f"malformed response (HTTP {status}, body cannot be decoded: {_short(str(exc), 120)})"
        return status, _Answer(False, error=error), time.perf_counter() - t_try
    seconds = time.perf_counter() - t_try
    return status, _verdict(status, data, over, response, max_bytes), seconds


def post_json(
    client: Any,
    url: str,
    body: dict[str, Any],
    policy: RetryPolicy,
    sleep: Callable[[float], None] = time.sleep,
    rng: Callable[[], float] = random.random,
    deadline_s: float | None = None,
    max_bytes: int = MAX_RESPONSE_BYTES,
) -> PostOutcome:
    """POST ``body`` as JSON with ``client`` (an ``httpx.Client``) until it succeeds, fails for good, or
    the budget is spent; each try ends within ``deadline_s`` (None: httpx's per-operation timeouts only).
    Never raises for a failed request (the caller decides what an error means); raises what is not one."""
    t_start = time.perf_counter()
    reasons: list[str] = []
    status: int | None = None
    last_try_s = 0.0
    for attempt in range(policy.max_tries):
        status, verdict, last_try_s = _one_try(client, url, body, deadline_s, max_bytes)
        if isinstance(verdict, _Answer):
            return PostOutcome(verdict.ok, attempt + 1, status, verdict.payload, verdict.error, last_try_s,
                               time.perf_counter() - t_start, reasons, transient=verdict.transient)
        reasons.append(verdict.reason)
        if attempt + 1 < policy.max_tries:
            sleep(policy.delay(attempt, verdict.retry_after, rng))
    return PostOutcome(False, policy.max_tries, status, None, reasons[-1], last_try_s,
                       time.perf_counter() - t_start, reasons)
