"""The ``openai`` backend against servers that misbehave on purpose (tests/chat_server.py's hostile modes).

Each test reproduces a defect of the code before issue 7 over a real loopback socket:

- a server that drips its answer one byte at a time held a ``timeout=1`` request for 27.8 s (277 bytes at
  0.1 s each): ``timeout`` is now the deadline of the whole request;
- a 64 MiB answer was read whole (192 MiB of peak memory, 67,108,864 characters of text): bodies are now
  streamed and refused past ``max_response_mb``;
- every failure was ``error_transient`` and a bug inside the backend (a ``TypeError``) became an error
  Generation: a 400 is now final, a 503 retried, and a bug propagates;
- a key echoed by the server was stored verbatim, ``base_url=http://user:pw@...`` was accepted, and a key
  sent in clear to another machine went unmentioned.

Times are asserted only as generous "no hang" bounds (seconds where the old code took tens of seconds);
the byte counts the server records are the sharper evidence.
"""

from __future__ import annotations

import json
import logging
import time

import pytest

from chat_server import ChatServer, Reply
from taravln_local.backends import openai_chat
from taravln_local.backends.base import BackendError, GenerationConfig
from taravln_local.backends.credentials import Redactor, looks_secret
from taravln_local.backends.http_retry import RetryPolicy, post_json
from taravln_local.backends.openai_chat import create
from taravln_local.messages import Conversation

httpx = pytest.importorskip("httpx")

GEN = GenerationConfig(max_new_tokens=16)
SECRET = "sk-hostile-0123456789abcdef"


def conv(text: str = "hello") -> Conversation:
    return Conversation(system="s", user=text, meta={"stage": "translate"})


def backend_for(server: ChatServer, **args: str):
    return create({"base_url": server.base_url, "model": "m", "backoff": "0.01", "max_retries": "0", **args},
                  frozenset({"translate"}))


def drip_total(server: ChatServer) -> int:
    """Bytes of the body a drip reply would have sent in full (the server's own rendering)."""
    return len(json.dumps(server._completion({"messages": [{}], "model": "m"}, Reply.ok("dripped answer"))))


def wait_for_sent(server: ChatServer, n: int, timeout_s: float = 10.0) -> list[int]:
    """The server's handler notices the hang-up at its next byte; wait for it to record what it sent."""
    end = time.monotonic() + timeout_s
    while len(server.body_bytes_sent) < n and time.monotonic() < end:
        time.sleep(0.02)
    return list(server.body_bytes_sent)


# ------------------------------------------------------------------------------------------ item 12: deadline
@pytest.mark.parametrize("headers", [False, True], ids=["body-drips", "headers-drip-too"])
def test_a_dripping_server_is_cut_at_the_whole_request_deadline(headers):
    with ChatServer() as server, backend_for(server, timeout="0.3", max_retries="1") as backend:
        server.push(Reply.drip(0.03, headers=headers), Reply.drip(0.03, headers=headers))
        t0 = time.monotonic()
        [gen] = backend.chat([conv()], GEN)
        wall = time.monotonic() - t0
        sent = wait_for_sent(server, 2)
        total = drip_total(server)
    assert gen.text == "" and "deadline passed" in gen.error and "after 2 tries" in gen.error
    assert gen.error_transient is True  # a slow server may be fast tomorrow
    assert len(sent) == 2 and all(n < total for n in sent)  # both tries were cut short of the full answer
    assert wall < 6  # each try stops at 0.3 s; the old code took 2 x 8 s here (16 s)


def test_a_slow_but_steady_answer_within_the_deadline_still_arrives():
    with ChatServer() as server, backend_for(server, timeout="20") as backend:
        server.push(Reply.drip(0.001))
        [gen] = backend.chat([conv()], GEN)
    assert gen.error is None and gen.text == "dripped answer"


def test_the_deadline_holds_between_reads_without_the_network_hook():
    """post_json with a plain httpx client (the fallback when http_deadline.install cannot hook in)."""
    with ChatServer() as server, httpx.Client(timeout=5) as client:
        server.push(Reply.drip(0.05))
        outcome = post_json(client, server.base_url + "/chat/completions", {"messages": [{"content": "x"}]},
                            RetryPolicy(max_retries=0), deadline_s=0.3)
        sent = wait_for_sent(server, 1)
    assert not outcome.ok and outcome.transient and "deadline passed" in outcome.error
    assert sent[0] < drip_total(server)


def test_a_budget_is_spent_once_its_time_is_up():
    from taravln_local.backends.http_deadline import Budget

    budget = Budget(0.05)
    assert budget.ends is None and not budget.spent() and budget.ends is not None  # the first ask starts it
    assert budget.spent(1.0)  # within the margin
    time.sleep(0.06)
    assert budget.spent() and budget.left() <= 0


def test_the_deadline_also_binds_requests_through_a_proxy(monkeypatch):
    """A remote base_url goes through HTTP(S)_PROXY; the proxy's connections are bounded as well.
    The chat server doubles as a forward proxy: it answers ``POST http://host/v1/chat/completions``."""
    for name in ("NO_PROXY", "no_proxy", "ALL_PROXY", "all_proxy", "HTTPS_PROXY", "https_proxy"):
        monkeypatch.delenv(name, raising=False)
    with ChatServer() as proxy:
        monkeypatch.setenv("HTTP_PROXY", proxy.base_url.rsplit("/v1", 1)[0])
        args = {"base_url": "http://192.0.2.1:9/v1", "model": "m", "timeout": "0.3", "max_retries": "0"}
        with create(args, frozenset({"translate"})) as backend:
            proxy.push(Reply.drip(0.05))
            [gen] = backend.chat([conv()], GEN)
        [req] = proxy.chat_requests
    assert req.path == "http://192.0.2.1:9/v1/chat/completions"  # it did go through the proxy
    assert "deadline passed" in gen.error


# -------------------------------------------------------------------------------- items 12, 3: response size
@pytest.mark.parametrize("length", ["exact", None, "99999999999"], ids=["content-length", "no-length", "lying-length"])
def test_an_answer_over_the_cap_is_refused_unread_and_not_retried(length):
    size = 64 * 2**20 if length != "99999999999" else 1000
    with ChatServer() as server, backend_for(server, max_response_mb="1", max_retries="3") as backend:
        server.push(Reply.huge(size, length=length))
        [gen] = backend.chat([conv()], GEN)
        sent = wait_for_sent(server, 1)
        n_requests = len(server.chat_requests)
    assert gen.text == "" and "response too large" in gen.error and "over the 1 MiB cap" in gen.error
    assert gen.error_transient is False and n_requests == 1  # the same request would get the same answer
    if length != "99999999999":
        assert sent[0] < 32 * 2**20  # reading stopped near the cap: the rest of the 64 MiB was never sent


def test_an_answer_under_the_cap_is_read_whole():
    with ChatServer() as server, backend_for(server, max_response_mb="1") as backend:
        server.push(Reply.huge(900_000))
        [gen] = backend.chat([conv()], GEN)
    assert gen.error is None and gen.text == "a" * 900_000  # the runner's 32,000-character cut comes later


def test_the_default_cap_is_4_mib():
    with ChatServer() as server, backend_for(server) as backend:
        server.push(Reply.huge(5 * 2**20))
        [gen] = backend.chat([conv()], GEN)
        assert backend.describe()["max_response_bytes"] == 4 * 2**20
    assert "over the 4 MiB cap" in gen.error


# ------------------------------------------------------------------------------- item 15: what is transient
def test_a_rejected_request_is_final_and_not_retried():
    with ChatServer() as server, backend_for(server, max_retries="3") as backend:
        server.push(Reply.status_code(400, json.dumps({"error": {"message": "bad field"}})))
        [gen] = backend.chat([conv()], GEN)
        n = len(server.chat_requests)
    assert n == 1 and gen.extra["tries"] == 1
    assert gen.error_transient is False and "HTTP 400" in gen.error and "bad field" in gen.error


@pytest.mark.parametrize("status", [503, 429, 408])
def test_a_busy_or_failing_server_is_retried_and_transient(status):
    with ChatServer() as server, backend_for(server, max_retries="2") as backend:
        server.push(*[Reply.status_code(status)] * 3)
        [gen] = backend.chat([conv()], GEN)
        n = len(server.chat_requests)
    assert n == 3 and gen.extra["tries"] == 3  # 1 + max_retries
    assert gen.error_transient is True and f"HTTP {status}" in gen.error


@pytest.mark.parametrize("where", ["build", "parse"])
def test_a_bug_inside_the_backend_propagates(monkeypatch, where):
    """Our code failing is not an episode's outcome: the exception leaves chat(), it is not an error Generation."""
    def bug(*args, **kwargs):
        raise TypeError(f"injected bug in {where}")

    if where == "build":
        monkeypatch.setattr(Conversation, "to_openai_messages", bug)
    else:
        monkeypatch.setattr(openai_chat, "parse_completion", bug)
    with ChatServer() as server:
        with backend_for(server, max_retries="3") as backend:
            with pytest.raises(TypeError, match=f"injected bug in {where}"):
                backend.chat([conv("a")], GEN)
        n = len(server.chat_requests)
    assert n == (0 if where == "build" else 1)  # nothing sent, or sent once: a bug is never retried


def test_an_unreadable_frame_is_final_for_its_conversation(tmp_path):
    from taravln_local.messages import ImagePart, TextPart

    missing = Conversation(system="s", user=[TextPart("t"), ImagePart(tmp_path / "gone.jpg")], meta={"stage": "translate"})
    with ChatServer() as server, backend_for(server) as backend:
        bad, good = backend.chat([missing, conv("fine")], GEN)
    assert "cannot read image" in bad.error and "FileNotFoundError" in bad.error and bad.error_transient is False
    assert good.text == "echo: fine"


def test_a_json_answer_of_the_wrong_shape_is_text_not_an_exception():
    from taravln_local.answer_grammar import ANSWER_FORMATS

    with ChatServer() as server:
        backend = create({"base_url": server.base_url, "model": "m", "server": "openai"}, frozenset({"stl"}))
        server.push(Reply.ok(json.dumps({"thought": "t", "subtask_list": "not a list"})))
        c = Conversation(system="s", user="u", meta={"stage": "stl"})
        with backend:
            [gen] = backend.chat([c], GenerationConfig(max_new_tokens=16, answer_format=ANSWER_FORMATS["stl"]))
    assert gen.error is None and gen.text == json.dumps({"thought": "t", "subtask_list": "not a list"})


# ---------------------------------------------------------------------------------------- item 11: secrets
@pytest.mark.parametrize("arg", ["api_key", "token", "Authorization", "access_token", "password", "x-api-key"])
def test_a_key_in_model_args_is_refused(arg):
    with pytest.raises(BackendError, match="may not carry credentials.*api_key_env") as info:
        create({"model": "m", arg: SECRET}, frozenset({"translate"}))
    assert SECRET not in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize("args", [
    {"base_url": f"http://user:{SECRET}@127.0.0.1:9/v1"},
    {"base_url": f"https://k:{SECRET}@api.example/v1"},
    {"base_url": f"https://{SECRET}@api.example/v1"},
    {"base_url": f"https://api.example/v1?api_key={SECRET}"},
    {"extra_body": json.dumps({"headers": {"Authorization": f"Bearer {SECRET}"}})},
    {"api_key_env": SECRET},
], ids=["url-userinfo", "url-userinfo-https", "url-user-only", "url-query", "extra-body", "key-as-env-name"])
def test_credentials_anywhere_in_model_args_are_refused_without_echo(args):
    with pytest.raises(BackendError) as info:
        create({"model": "m", **args}, frozenset({"translate"}))
    message = str(info.value)
    assert SECRET not in message and "\n" not in message
    assert "api_key_env" in message


@pytest.mark.parametrize("url", [f"https://k:{SECRET}@api.example/v1", f"https://api.example/v1?token={SECRET}"])
def test_settings_made_without_create_are_refused_credentials_in_the_url_too(url):
    """Every URL the backend prints is its base_url as given, so the backend itself refuses one with credentials."""
    settings = openai_chat.OpenAISettings(base_url=url, models={"translate": "m"})
    with pytest.raises(BackendError, match="may not carry credentials") as info:
        openai_chat.OpenAIChatBackend(settings, None)
    assert SECRET not in str(info.value)


def test_secret_names_and_honest_names():
    assert all(looks_secret(n) for n in ("api_key", "apiKey", "APIKey", "token", "Authorization", "x-api-key",
                                         "client_secret", "password", "auth"))
    assert not any(looks_secret(n) for n in ("max_tokens", "top_k", "skip_special_tokens", "author", "keys",
                                             "chat_template_kwargs", "model", "base_url"))


def test_a_key_echoed_in_an_answer_is_redacted_before_it_leaves_the_backend(monkeypatch):
    monkeypatch.setenv("TARAVLN_HOSTILE_KEY", SECRET)
    with ChatServer(api_key=SECRET) as server, backend_for(server, api_key_env="TARAVLN_HOSTILE_KEY") as backend:
        server.push(Reply.ok(f"<think>the header said {SECRET}</think>your key is {SECRET}, twice: {SECRET}"),
                    Reply.status_code(503, f"upstream refused Bearer {SECRET}"))
        [ok] = backend.chat([conv()], GEN)
        [failed] = backend.chat([conv()], GEN)
    assert ok.error is None and ok.text == "your key is [REDACTED], twice: [REDACTED]"
    assert SECRET not in json.dumps(ok.extra) and "[REDACTED]" in ok.extra["raw_text"]
    assert ok.extra["redacted_secrets"] == 5  # two in the answer, three in the raw text kept beside it
    assert SECRET not in failed.error and "Bearer [REDACTED]" in failed.error


def test_a_placeholder_key_is_not_redacted(monkeypatch):
    monkeypatch.setenv("TARAVLN_HOSTILE_KEY", "EMPTY")  # vLLM's convention for "no key"
    with ChatServer() as server, backend_for(server, api_key_env="TARAVLN_HOSTILE_KEY") as backend:
        server.push(Reply.ok("the box is EMPTY"))
        [gen] = backend.chat([conv()], GEN)
    assert gen.text == "the box is EMPTY" and "redacted_secrets" not in gen.extra
    with ChatServer() as server, backend_for(server, api_key_env="TARAVLN_HOSTILE_KEY") as backend:
        server.push(Reply.status_code(400, "you sent Bearer EMPTY"))
        [gen] = backend.chat([conv()], GEN)
    assert "Bearer [REDACTED]" in gen.error  # our own error text is redacted whatever the key's length
    assert Redactor(SECRET).text(f"a{SECRET}b") == ("a[REDACTED]b", 1)


def test_a_key_with_a_newline_is_refused_without_showing_it(monkeypatch):
    monkeypatch.setenv("TARAVLN_HOSTILE_KEY", SECRET + "\n")
    with pytest.raises(BackendError, match="whitespace or control characters") as info:
        create({"model": "m", "api_key_env": "TARAVLN_HOSTILE_KEY"}, frozenset({"translate"}))
    assert SECRET not in str(info.value)


class _Records(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def test_a_key_over_plain_http_to_another_host_is_warned_about_once(monkeypatch):
    monkeypatch.setenv("TARAVLN_HOSTILE_KEY", SECRET)
    records = _Records()
    logger = logging.getLogger("taravln_local.backends.credentials")
    logger.addHandler(records)
    try:
        for url in ("http://192.0.2.7:8000/v1", "http://192.0.2.7:8000/v1", "https://192.0.2.8/v1",
                    "http://127.0.0.2:8000/v1", "http://localhost:8000/v1", "http://[::1]:8000/v1"):
            create({"base_url": url, "model": "m", "api_key_env": "TARAVLN_HOSTILE_KEY"}, frozenset({"translate"})).close()
        monkeypatch.delenv("TARAVLN_HOSTILE_KEY")
        create({"base_url": "http://192.0.2.9:8000/v1", "model": "m", "api_key_env": "TARAVLN_HOSTILE_KEY"},
               frozenset({"translate"})).close()  # no key, nothing to warn about
    finally:
        logger.removeHandler(records)
    assert len(records.messages) == 1  # once for 192.0.2.7; https, loopback and keyless hosts say nothing
    assert "192.0.2.7" in records.messages[0] and "unencrypted" in records.messages[0]
    assert SECRET not in records.messages[0]


# ------------------------------------------------------------------------------- bodies that are not answers
def test_a_gzip_bomb_is_cut_at_the_cap_after_decompression():
    import gzip

    bomb = gzip.compress(b'{"choices": [{"message": {"content": "' + b"a" * (32 * 2**20) + b'"}}]}')
    assert len(bomb) < 2**20 // 4  # 32 MiB of answer in a quarter MiB on the wire
    with ChatServer() as server, backend_for(server, max_response_mb="1") as backend:
        server.push(Reply.raw_bytes(bomb, {"Content-Encoding": "gzip"}))
        [gen] = backend.chat([conv()], GEN)
    assert "response too large" in gen.error and gen.error_transient is False


@pytest.mark.parametrize("data, headers, reason", [
    (b"this is not a gzip stream", {"Content-Encoding": "gzip"}, "cannot be decoded"),
    (b"[" * 100_000 + b"]" * 100_000, {}, "body is not JSON"),
], ids=["bad-gzip", "nested-100k-deep"])
def test_a_body_that_cannot_be_read_is_an_error_not_an_exception(data, headers, reason):
    with ChatServer() as server, backend_for(server) as backend:
        server.push(Reply.raw_bytes(data, headers))
        [gen] = backend.chat([conv()], GEN)
    assert gen.text == "" and "malformed response" in gen.error and reason in gen.error


def test_invalid_utf8_in_an_answer_arrives_replaced_not_raised():
    body = b'{"choices": [{"message": {"content": "go \xff\xfe left"}}]}'
    with ChatServer() as server, backend_for(server) as backend:
        server.push(Reply.raw_bytes(body))
        [gen] = backend.chat([conv()], GEN)
    assert gen.error is None and gen.text == "go \ufffd\ufffd left"
