"""A small, real OpenAI-compatible HTTP server for tests: ``/v1/chat/completions`` and ``/v1/models`` on
127.0.0.1 with a free port, in a background thread of the test process.

Why a real server and not a patched client: retries, timeouts, dropped connections, keep-alive and
concurrency are properties of the HTTP exchange, so the backend is tested over a socket exactly as it
talks to vLLM. Each request is answered by the next scripted :class:`Reply` (FIFO) or, when the script
is empty, by ``responder(body)`` (default: echo the user's text). Every request is recorded (headers,
JSON body, arrival time) and the server tracks how many requests were in flight at once.

Hostile modes, for the deadline and size-cap tests: :meth:`Reply.drip` sends a valid answer one byte at
a time (every byte well within any read timeout, the whole far beyond it), optionally dripping the
headers too; :meth:`Reply.huge` streams an answer of any size in 64 KiB writes, with or without a
``Content-Length`` (or with a lying one), and records in ``server.body_bytes_sent`` how much of it went
out before the client hung up; :meth:`Reply.raw_bytes` sends any body byte for byte (invalid UTF-8,
a gzip bomb, a gzip header over garbage).

    with ChatServer() as server:
        server.push(Reply.status(500), Reply.ok("fine"))        # first request fails, second answers
        backend = create({"base_url": server.base_url, "model": "m"}, frozenset({"stl"}))
        ...
        assert len(server.chat_requests) == 2 and server.max_in_flight == 1

The server stops itself: on leaving the ``with`` block, and at the latest after ``lifetime_s`` seconds
(a watchdog, so a failing test cannot leave a thread serving). Sleeping handlers wake up on stop.
"""

from __future__ import annotations

import json
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any, Callable


@dataclass
class Reply:
    """What the server does with one request. Build with the class methods."""

    kind: str = "ok"  # ok | status | drop | raw | bytes | drip | huge
    text: str = ""
    delay_s: float = 0.0
    status: int = 200
    headers: dict[str, str] = field(default_factory=dict)
    raw_body: str = ""
    usage: dict[str, int] | None = None
    interval_s: float = 0.0  # drip: pause between bytes
    drip_headers: bool = False  # drip: the status line and headers drip too, not only the body
    size: int = 0  # huge: bytes of answer text
    length: str | None = "exact"  # huge: "exact" Content-Length, None (close-delimited body), or a literal value
    data: bytes = b""  # bytes: the body exactly as sent (invalid UTF-8, a gzip stream, ...)

    @classmethod
    def ok(cls, text: str, delay_s: float = 0.0, usage: dict[str, int] | None = None) -> "Reply":
        return cls("ok", text=text, delay_s=delay_s, usage=usage)

    @classmethod
    def slow(cls, delay_s: float, text: str = "slow answer") -> "Reply":
        return cls("ok", text=text, delay_s=delay_s)

    @classmethod
    def status_code(cls, status: int, body: str = "", headers: dict[str, str] | None = None) -> "Reply":
        return cls("status", status=status, raw_body=body or json.dumps({"error": {"message": f"HTTP {status}"}}),
                   headers=dict(headers or {}))

    @classmethod
    def rate_limited(cls, retry_after: str) -> "Reply":
        return cls.status_code(429, headers={"Retry-After": retry_after})

    @classmethod
    def drop(cls) -> "Reply":
        """Close the connection without answering (httpx: RemoteProtocolError)."""
        return cls("drop")

    @classmethod
    def drip(cls, interval_s: float, text: str = "dripped answer", headers: bool = False) -> "Reply":
        """A valid answer written one byte every ``interval_s`` -- a per-read timeout never fires."""
        return cls("drip", text=text, interval_s=interval_s, drip_headers=headers)

    @classmethod
    def huge(cls, size: int, length: str | None = "exact") -> "Reply":
        """A valid answer whose text is ``size`` bytes of ``a``, streamed; ``length`` None: no Content-Length
        (the body ends when the connection closes), any other string: sent as the Content-Length."""
        return cls("huge", size=size, length=length)

    @classmethod
    def raw_bytes(cls, data: bytes, headers: dict[str, str] | None = None) -> "Reply":
        """HTTP 200 with ``data`` as the body, byte for byte (e.g. ``Content-Encoding: gzip`` in ``headers``)."""
        return cls("bytes", data=data, headers=dict(headers or {}))

    @classmethod
    def malformed(cls) -> "Reply":
        return cls("raw", raw_body='{"choices": [{"message": {"content": "trunc')

    @classmethod
    def no_choices(cls) -> "Reply":
        return cls("raw", raw_body=json.dumps({"id": "chatcmpl-x", "object": "chat.completion", "model": "m"}))


@dataclass
class RecordedRequest:
    method: str
    path: str
    headers: dict[str, str]
    body: Any
    arrived_s: float


def echo_user(body: dict[str, Any]) -> Reply:
    """Default responder: ``echo: <all user text parts joined>``, so answers can be matched to questions."""
    content = body["messages"][-1]["content"]
    if isinstance(content, list):
        content = " ".join(p["text"] for p in content if p.get("type") == "text")
    return Reply.ok(f"echo: {content}")


class ChatServer:
    """See the module docstring. ``api_key`` set -> requests without ``Bearer <api_key>`` get HTTP 401."""

    def __init__(self, responder: Callable[[dict[str, Any]], Reply] = echo_user, model: str = "test-model",
                 api_key: str | None = None, lifetime_s: float = 60.0, owned_by: str | None = None,
                 version: str | None = None):
        self.responder = responder
        self.model = model
        self.owned_by = owned_by  # what /v1/models says owns the model (vLLM: "vllm", SGLang: "sglang", ...)
        self.version = version  # what GET /version says, as vLLM does at its root (None: no such route)
        self.api_key = api_key
        self.lifetime_s = lifetime_s
        self.requests: list[RecordedRequest] = []
        self.in_flight = 0
        self.max_in_flight = 0
        self.body_bytes_sent: list[int] = []  # per drip/huge reply: body bytes written before the end or a hang-up
        self._script: deque[Reply] = deque()
        self._lock = threading.Lock()
        self._stopped = threading.Event()
        self._httpd: ThreadingHTTPServer | None = None
        self._threads: list[threading.Thread] = []
        self._t0 = time.monotonic()

    # -- scripting and inspection
    def push(self, *replies: Reply) -> None:
        with self._lock:
            self._script.extend(replies)

    @property
    def chat_requests(self) -> list[RecordedRequest]:
        with self._lock:
            return [r for r in self.requests if r.path.endswith("/chat/completions")]

    @property
    def base_url(self) -> str:
        assert self._httpd is not None, "server not started"
        return f"http://127.0.0.1:{self._httpd.server_address[1]}/v1"

    # -- lifecycle
    def start(self) -> "ChatServer":
        server = self

        class Handler(_ChatHandler):
            owner = server

        self._httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._httpd.daemon_threads = True
        self._httpd.block_on_close = False  # stop() must not wait for a handler sleeping out a "slow" reply
        serve = threading.Thread(target=self._httpd.serve_forever, kwargs={"poll_interval": 0.05},
                                 name="chat-server", daemon=True)
        watchdog = threading.Thread(target=self._watchdog, name="chat-server-watchdog", daemon=True)
        self._threads = [serve, watchdog]
        for t in self._threads:
            t.start()
        return self

    def stop(self) -> None:
        if self._stopped.is_set():
            return
        self._stopped.set()
        if self._httpd is not None:
            self._httpd.shutdown()
            self._httpd.server_close()
        for t in self._threads:
            if t is not threading.current_thread():
                t.join(timeout=5)

    def _watchdog(self) -> None:
        if not self._stopped.wait(self.lifetime_s):
            threading.Thread(target=self.stop, daemon=True).start()

    def __enter__(self) -> "ChatServer":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- used by the handler
    def _next_reply(self, body: dict[str, Any]) -> Reply:
        with self._lock:
            if self._script:
                return self._script.popleft()
        return self.responder(body)

    def _completion(self, body: dict[str, Any], reply: Reply) -> dict[str, Any]:
        usage = reply.usage or {"prompt_tokens": 7 + 3 * len(body.get("messages", [])),
                                "completion_tokens": max(1, len(reply.text.split()))}
        usage = {**usage, "total_tokens": sum(v for k, v in usage.items() if k != "total_tokens")}
        return {"id": f"chatcmpl-{len(self.requests)}", "object": "chat.completion", "created": int(time.time()),
                "model": body.get("model", self.model),
                "choices": [{"index": 0, "finish_reason": "stop",
                             "message": {"role": "assistant", "content": reply.text}}],
                "usage": usage}


class _ChatHandler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"  # keep-alive, as real servers do; every answer sets Content-Length
    owner: ChatServer

    def log_message(self, format: str, *args: Any) -> None:  # quiet: pytest shows failures anyway
        pass

    def _record(self, body: Any) -> None:
        owner = self.owner
        with owner._lock:
            owner.requests.append(RecordedRequest(self.command, self.path, {k.lower(): v for k, v in self.headers.items()},
                                                  body, time.monotonic() - owner._t0))

    def _send(self, status: int, payload: str | bytes, headers: dict[str, str] | None = None) -> None:
        data = payload.encode("utf-8") if isinstance(payload, str) else payload
        try:
            self.send_response(status)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(data)))
            for k, v in (headers or {}).items():
                self.send_header(k, v)
            self.end_headers()
            self.wfile.write(data)
        except OSError:  # the client gave up (timeout) while we slept
            self.close_connection = True

    def _write_slowly(self, data: bytes, interval_s: float) -> int:
        """One byte per ``interval_s``; how many went out before the end, a hang-up or the server's stop."""
        for i in range(len(data)):
            if self.owner._stopped.wait(interval_s):
                return i
            try:
                self.wfile.write(data[i:i + 1])
                self.wfile.flush()
            except OSError:
                return i
        return len(data)

    def _drip(self, completion: dict[str, Any], reply: Reply) -> None:
        data = json.dumps(completion).encode("utf-8")
        head = (f"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\n"
                f"Content-Length: {len(data)}\r\n\r\n").encode("ascii")
        self.close_connection = True
        sent = 0
        if reply.drip_headers:
            complete = self._write_slowly(head, reply.interval_s) == len(head)
        else:
            try:
                self.wfile.write(head)
                complete = True
            except OSError:
                complete = False
        if complete:
            sent = self._write_slowly(data, reply.interval_s)
        with self.owner._lock:
            self.owner.body_bytes_sent.append(sent)

    def _huge(self, body: dict[str, Any], reply: Reply) -> None:
        # {"choices": [{"message": {"content": "aaaa..."}}]} streamed: the text never exists in one piece here
        prefix = json.dumps(self.owner._completion(body, Reply.ok("")))
        marker = '"content": ""'
        assert marker in prefix
        head, tail = prefix.split(marker, 1)
        head, tail = (head + '"content": "').encode(), ('"' + tail).encode()
        total = len(head) + reply.size + len(tail)
        self.close_connection = True
        sent = 0
        try:
            self.send_response(200)
            self.send_header("Content-Type", "application/json")
            if reply.length is not None:
                self.send_header("Content-Length", str(total) if reply.length == "exact" else reply.length)
            self.end_headers()
            self.wfile.write(head)
            sent += len(head)
            chunk = b"a" * 65536
            left = reply.size
            while left > 0 and not self.owner._stopped.is_set():
                piece = chunk if left >= len(chunk) else chunk[:left]
                self.wfile.write(piece)
                sent += len(piece)
                left -= len(piece)
            self.wfile.write(tail)
            sent += len(tail)
        except OSError:  # the client stopped reading and hung up: what we want to count
            pass
        with self.owner._lock:
            self.owner.body_bytes_sent.append(sent)

    def do_GET(self) -> None:
        self._record(None)
        if self.path.rstrip("/").endswith("/v1/models"):
            entry = {"id": self.owner.model, "object": "model"}
            if self.owner.owned_by is not None:
                entry["owned_by"] = self.owner.owned_by
            self._send(200, json.dumps({"object": "list", "data": [entry]}))
        elif self.path.rstrip("/") == "/version" and self.owner.version is not None:
            self._send(200, json.dumps({"version": self.owner.version}))
        else:
            self._send(404, json.dumps({"error": {"message": f"no route {self.path}"}}))

    def do_POST(self) -> None:
        length = int(self.headers.get("Content-Length", "0"))
        raw = self.rfile.read(length) if length else b""
        try:
            body = json.loads(raw)
        except ValueError:
            body = None
        self._record(body)
        if not self.path.rstrip("/").endswith("/v1/chat/completions"):
            self._send(404, json.dumps({"error": {"message": f"no route {self.path}"}}))
            return
        owner = self.owner
        if owner.api_key and self.headers.get("Authorization") != f"Bearer {owner.api_key}":
            self._send(401, json.dumps({"error": {"message": "invalid api key"}}))
            return
        if not isinstance(body, dict) or "messages" not in body:
            self._send(400, json.dumps({"error": {"message": "body must be a JSON object with messages"}}))
            return
        with owner._lock:
            owner.in_flight += 1
            owner.max_in_flight = max(owner.max_in_flight, owner.in_flight)
        try:
            reply = owner._next_reply(body)
            if reply.delay_s and owner._stopped.wait(reply.delay_s):
                self.close_connection = True
                return
            if reply.kind == "drop":
                self.close_connection = True
                self.connection.shutdown(socket.SHUT_RDWR)
            elif reply.kind == "status":
                self._send(reply.status, reply.raw_body, reply.headers)
            elif reply.kind == "raw":
                self._send(200, reply.raw_body, reply.headers)
            elif reply.kind == "bytes":
                self._send(200, reply.data, reply.headers)
            elif reply.kind == "drip":
                self._drip(owner._completion(body, reply), reply)
            elif reply.kind == "huge":
                self._huge(body, reply)
            else:
                self._send(200, json.dumps(owner._completion(body, reply)), reply.headers)
        finally:
            with owner._lock:
                owner.in_flight -= 1
