"""A deadline for one whole HTTP request: connect, send, and the read of every byte of the answer.

Why: httpx's timeouts bound each socket operation, not the request. A server that drips one byte every
0.1 s never trips a 1 s read timeout, so a 277-byte answer took 27.8 s with ``timeout=1`` -- and a
server that drips its headers is never cut at all until h11 gives up on them. A stalled engine, a
misbehaving proxy or a hostile endpoint would hold a runner thread for as long as it liked.

How: :func:`install` gives the client's connection pools a network backend whose connect, TLS
handshake, read and write each wait at most the time left to the request running on that thread,
set with :func:`deadline`. Past it, the operation raises httpcore's own timeout, which httpx turns into
``httpx.ReadTimeout`` (or ``ConnectTimeout``/``WriteTimeout``) -- the retry policy treats it like any
other timeout. The clock starts at the request's first socket operation, i.e. once it holds a
connection: waiting for a free connection of the pool is bounded separately, by httpx's pool timeout.
Only name resolution (``getaddrinfo``) is outside it; nothing in the standard library can bound that.

    client = httpx.Client(timeout=httpx.Timeout(5.0))
    install(client)                       # once; False if this httpx is laid out differently
    with deadline(5.0) as budget:
        response = client.post(url, json=body)   # about 5 s at most, however the server paces its bytes
    budget.spent()                        # True when its time is up, i.e. the deadline is what ended it

Why thread-local: a sync httpx request does all its socket work on the thread that made it, and one
connection serves one request at a time, so "the request on this thread" is exactly the request
that owns the socket. Requests made outside any ``deadline`` block keep httpx's per-operation timeouts.

Importing this module does not import httpx or httpcore.
"""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager
from typing import Any, Iterator

_local = threading.local()


class Budget:
    """The time one request may take; the clock starts on the first :meth:`left`."""

    def __init__(self, seconds: float):
        self.seconds = seconds
        self.ends: float | None = None

    def left(self) -> float:
        now = time.monotonic()
        if self.ends is None:
            self.ends = now + self.seconds
        return self.ends - now

    def spent(self, margin: float = 0.0) -> bool:
        """True once at most ``margin`` seconds are left (like :meth:`left`, this starts the clock)."""
        return self.left() <= margin


@contextmanager
def deadline(seconds: float) -> Iterator[Budget]:
    """Every socket operation of requests made on this thread inside the block shares ``seconds``."""
    previous = getattr(_local, "budget", None)
    _local.budget = budget = Budget(seconds)
    try:
        yield budget
    finally:
        _local.budget = previous


def current() -> Budget | None:
    return getattr(_local, "budget", None)


def _bounded(timeout: float | None, kind: str) -> float | None:
    """``timeout`` capped at what is left of this thread's deadline; raises once nothing is left."""
    budget = current()
    if budget is None:
        return timeout
    left = budget.left()
    if left <= 0:
        import httpcore

        raise getattr(httpcore, kind)(f"the request's {budget.seconds:g} s deadline passed")
    return left if timeout is None else min(timeout, left)


class _Stream:
    """An httpcore network stream whose every wait is bounded by the deadline."""

    def __init__(self, inner: Any):
        self._inner = inner

    def read(self, max_bytes: int, timeout: float | None = None) -> bytes:
        return self._inner.read(max_bytes, _bounded(timeout, "ReadTimeout"))

    def write(self, buffer: bytes, timeout: float | None = None) -> None:
        self._inner.write(buffer, _bounded(timeout, "WriteTimeout"))

    def close(self) -> None:
        self._inner.close()

    def start_tls(self, ssl_context: Any, server_hostname: str | None = None, timeout: float | None = None) -> "_Stream":
        return _Stream(self._inner.start_tls(ssl_context, server_hostname, _bounded(timeout, "ConnectTimeout")))

    def get_extra_info(self, info: str) -> Any:
        return self._inner.get_extra_info(info)


class _Backend:
    """An httpcore network backend handing out :class:`_Stream` s."""

    def __init__(self, inner: Any):
        self.inner = inner

    def connect_tcp(self, host: str, port: int, timeout: float | None = None, **kwargs: Any) -> _Stream:
        return _Stream(self.inner.connect_tcp(host, port, timeout=_bounded(timeout, "ConnectTimeout"), **kwargs))

    def connect_unix_socket(self, path: str, timeout: float | None = None, **kwargs: Any) -> _Stream:
        return _Stream(self.inner.connect_unix_socket(path, timeout=_bounded(timeout, "ConnectTimeout"), **kwargs))

    def sleep(self, seconds: float) -> None:
        self.inner.sleep(seconds)


def install(client: Any) -> bool:
    """Bound every connection of ``client`` (an ``httpx.Client``) by :func:`deadline`. True when done.

    httpx does not let a caller choose httpcore's network backend, so this reaches into the client's
    transports (the direct one and any proxy mounts). A layout it does not recognise is left alone and
    reported with False; the caller then still checks the deadline between reads of the body."""
    transports = [getattr(client, "_transport", None)]
    transports += [t for t in (getattr(client, "_mounts", None) or {}).values() if t is not None]
    pools = [getattr(t, "_pool", None) for t in transports]
    if any(getattr(p, "_network_backend", None) is None for p in pools):
        return False
    for pool in pools:
        if not isinstance(pool._network_backend, _Backend):
            pool._network_backend = _Backend(pool._network_backend)
    return True
