"""The ``openai`` backend against a real HTTP server on loopback (tests/chat_server.py).

Nothing is patched: requests go over a socket, so retries, timeouts, dropped connections and
concurrency are exercised as they happen with vLLM. Concurrency is asserted through the server's
recorded maximum of requests in flight, never through wall time (the CPUs are shared).
"""

from __future__ import annotations

import base64
import json
import re
import socket
import subprocess
import sys
import threading

import pytest

from chat_server import ChatServer, Reply, echo_user
from taravln_local.backends.base import BackendError, GenerationConfig
from taravln_local.backends.http_retry import RetryPolicy, parse_retry_after
from taravln_local.backends.openai_chat import create
from taravln_local.reasoning import strip_think
from taravln_local.messages import Conversation, ImagePart, TextPart

pytest.importorskip("httpx")

FAST = {"backoff": "0.01", "timeout": "10"}  # tiny back-off: tests count tries, they do not wait them out
GEN = GenerationConfig(max_new_tokens=32)


def conv(text: str = "hello", role: str = "translate") -> Conversation:
    return Conversation(system="You are a careful assistant.", user=text, meta={"stage": role, "episode_id": "farm_1"})


def backend_for(server: ChatServer, roles=("translate", "stl"), **args: str):
    return create({"base_url": server.base_url, "llm": "llm-x", "vlm": "vlm-y", **FAST, **args}, frozenset(roles))


# ------------------------------------------------------------------------------------- request layout
def test_text_conversation_layout_and_answer():
    with ChatServer() as server, backend_for(server) as backend:
        [gen] = backend.chat([conv("Go to the tree.")], GEN)
        [req] = server.chat_requests
    assert gen.error is None
    assert gen.text == "echo: Go to the tree."
    assert gen.prompt_tokens == 13 and gen.completion_tokens == 5  # the server's usage block
    assert gen.latency_s > 0 and gen.extra["tries"] == 1
    body = req.body
    assert body["model"] == "llm-x"
    assert body["messages"] == [{"role": "system", "content": "You are a careful assistant."},
                                {"role": "user", "content": "Go to the tree."}]
    assert body["max_tokens"] == 32
    assert body["temperature"] == 0 and "temperature" in body  # greedy is sent, not left to the server
    assert "seed" not in body
    assert req.headers["content-type"] == "application/json"
    assert "authorization" not in req.headers


def test_image_conversation_sends_jpeg_data_url_last(tmp_path):
    from PIL import Image

    frame = tmp_path / "frame_0'0.jpg"
    Image.new("RGB", (640, 360), (40, 120, 30)).save(frame, format="JPEG")
    c = Conversation(system="You are a navigator.", user=[TextPart("<subtask_list>walk</subtask_list>"),
                                                          ImagePart(frame)], meta={"stage": "decide", "time": "0'0"})
    with ChatServer() as server, backend_for(server, roles=("decide",)) as backend:
        sampled = GenerationConfig(max_new_tokens=8, seed=7, temperature=0.3)
        [gen] = backend.chat([c], sampled)
        [req] = server.chat_requests
    assert gen.error is None and gen.text == "echo: <subtask_list>walk</subtask_list>"
    body = req.body
    # a sampled request carries its own seed, derived from the run's seed and the request (sample_seeds.py)
    seed = sampled.request_seed(c.meta)
    assert body["model"] == "vlm-y" and body["seed"] == seed != 7 and body["temperature"] == 0.3
    assert gen.extra["sample_seed"] == seed
    system, user = body["messages"]
    assert system == {"role": "system", "content": "You are a navigator."}
    assert user["role"] == "user"
    assert [p["type"] for p in user["content"]] == ["text", "image_url"]  # image is the last part
    url = user["content"][-1]["image_url"]["url"]
    assert url.startswith("data:image/jpeg;base64,")
    assert base64.b64decode(url.split(",", 1)[1]) == frame.read_bytes()


def test_imacs_repair_and_check_are_sent_to_the_vlm_with_their_frame(tmp_path):
    from PIL import Image

    from taravln_local.roles import PromptSet, Verifier

    frame = tmp_path / "frame_0'0.jpg"
    Image.new("RGB", (64, 36), (40, 120, 30)).save(frame, format="JPEG")
    verifier = Verifier(PromptSet())
    with ChatServer() as server, backend_for(server, roles=("stl", "decide", "repair", "check")) as backend:
        for stage in ("repair", "check"):
            [gen] = backend.chat([verifier.conversation(stage, "farm_1", "0'0", "walk to the barrel", frame)], GEN)
            assert gen.error is None
        bodies = [r.body for r in server.chat_requests]
    assert [b["model"] for b in bodies] == ["vlm-y", "vlm-y"]
    for body in bodies:
        user = body["messages"][-1]["content"]
        assert [p["type"] for p in user] == ["text", "image_url"]
        assert user[0]["text"] == "<instruction> walk to the barrel </instruction>"


def test_extra_body_is_merged_and_model_fallback(tmp_path):
    extra = tmp_path / "extra.json"
    # server options only: a sampling key (top_k, temperature, ...) is refused, tests/test_hostile_surfaces.py
    extra.write_text(json.dumps({"priority": 20, "chat_template_kwargs": {"enable_thinking": False}}))
    with ChatServer() as server:
        args = {"base_url": server.base_url, "model": "both", "extra_body": f"@{extra}", **FAST}
        with create(args, frozenset({"stl", "decide"})) as backend:
            backend.chat([conv(role="stl")], GEN)
            backend.chat([conv(role="decide")], GEN)
            desc = backend.describe()
        bodies = [r.body for r in server.chat_requests]
    assert [b["model"] for b in bodies] == ["both", "both"]
    assert all(b["priority"] == 20 and b["chat_template_kwargs"] == {"enable_thinking": False} for b in bodies)
    assert desc["models"] == {"decide": "both", "stl": "both"} and desc["extra_body"]["priority"] == 20


# ------------------------------------------------------------------------------------- concurrency
def test_batch_becomes_concurrent_requests_bounded_by_concurrency():
    slow = lambda body: Reply.slow(0.8, text=echo_user(body).text)  # noqa: E731
    with ChatServer(responder=slow) as server:
        with backend_for(server, concurrency="4") as backend:
            gens = backend.chat([conv(f"q{i}") for i in range(4)], GEN)
        assert server.max_in_flight == 4  # all four were in flight at once: one batch time
        assert [g.text for g in gens] == [f"echo: q{i}" for i in range(4)]
    with ChatServer(responder=slow) as server:
        with backend_for(server, concurrency="2") as backend:
            gens = backend.chat([conv(f"q{i}") for i in range(5)], GEN)
        assert server.max_in_flight == 2  # never more than concurrency
        assert len(server.chat_requests) == 5 and all(g.error is None for g in gens)


def test_order_preserved_when_later_requests_finish_first():
    def reverse_delay(body):
        i = int(body["messages"][-1]["content"][1:])
        return Reply.ok(f"answer {i}", delay_s=0.05 * (5 - i))

    with ChatServer(responder=reverse_delay) as server, backend_for(server, concurrency="6") as backend:
        gens = backend.chat([conv(f"q{i}") for i in range(6)], GEN)
    assert [g.text for g in gens] == [f"answer {i}" for i in range(6)]


# ------------------------------------------------------------------------------------- retries
def test_500_429_and_dropped_connection_recovered_within_budget():
    with ChatServer() as server, backend_for(server, concurrency="1", max_retries="4") as backend:
        server.push(Reply.status_code(500), Reply.rate_limited("0"), Reply.drop(), Reply.ok("finally"))
        [gen] = backend.chat([conv()], GEN)
        assert len(server.chat_requests) == 4
    assert gen.error is None and gen.text == "finally"
    assert gen.extra["tries"] == 4
    reasons = gen.extra["retry_reasons"]
    assert reasons[0].startswith("HTTP 500") and reasons[1].startswith("HTTP 429")
    assert "RemoteProtocolError" in reasons[2]


def test_timeout_is_retried():
    with ChatServer() as server, backend_for(server, timeout="0.3") as backend:
        server.push(Reply.slow(2.0), Reply.ok("in time"))
        [gen] = backend.chat([conv()], GEN)
        assert len(server.chat_requests) == 2
    assert gen.text == "in time" and gen.extra["retry_reasons"][0].startswith("timeout")


def test_retry_after_is_honoured():
    with ChatServer() as server, backend_for(server) as backend:
        server.push(Reply.rate_limited("1"), Reply.ok("after the wait"))
        [gen] = backend.chat([conv()], GEN)
        first, second = server.chat_requests
    assert gen.text == "after the wait"
    assert second.arrived_s - first.arrived_s >= 0.9  # a lower bound: the back-off alone would be ~0.01 s


def test_server_that_keeps_failing_gives_error_generations_not_exceptions():
    def fail_some(body):
        text = body["messages"][-1]["content"]
        return Reply.status_code(503) if text.startswith("bad") else echo_user(body)

    with ChatServer(responder=fail_some) as server, backend_for(server, max_retries="2") as backend:
        gens = backend.chat([conv("good 1"), conv("bad"), conv("good 2")], GEN)
        n = len(server.chat_requests)
    assert [g.text for g in gens] == ["echo: good 1", "", "echo: good 2"]
    assert n == 2 + 3  # the failing one was sent 1 + max_retries times
    err = gens[1].error
    assert err.startswith("openai: HTTP 503") and f"after 3 tries at {server.base_url}/chat/completions" in err
    assert gens[0].error is None and gens[2].error is None


def test_client_errors_other_than_429_are_not_retried():
    bad_request = lambda body: Reply.status_code(400, json.dumps({"error": {"message": "model not found"}}))  # noqa: E731
    with ChatServer(responder=bad_request) as server, backend_for(server) as backend:
        [gen] = backend.chat([conv()], GEN)
        assert len(server.chat_requests) == 1
    assert "HTTP 400" in gen.error and "model not found" in gen.error and "after 1 try" in gen.error


def test_connection_refused_gives_error_after_budget():
    with socket.socket() as s:  # a port that nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    args = {"base_url": f"http://127.0.0.1:{port}/v1", "model": "m", "max_retries": "1", **FAST}
    with create(args, frozenset({"translate"})) as backend:
        [gen] = backend.chat([conv()], GEN)
    assert gen.text == "" and "ConnectError" in gen.error and "after 2 tries" in gen.error


@pytest.mark.parametrize("reply, reason", [(Reply.malformed(), "body is not JSON"), (Reply.no_choices(), "no choices")])
def test_malformed_response_is_an_error_with_reason(reply, reason):
    with ChatServer() as server, backend_for(server) as backend:
        server.push(reply)
        [gen] = backend.chat([conv()], GEN)
        assert len(server.chat_requests) == 1  # a broken answer is not retried
    assert gen.text == "" and "malformed response" in gen.error and reason in gen.error


# ------------------------------------------------------------------------------------- api key
def test_api_key_sent_as_bearer_and_never_shown(monkeypatch):
    secret = "sk-test-DO-NOT-LEAK-123"
    monkeypatch.setenv("TARAVLN_TEST_KEY", secret)
    echo_headers = lambda body: Reply.status_code(400, "you sent Bearer " + secret)  # a server that echoes  # noqa: E731
    with ChatServer(api_key=secret) as server, backend_for(server, api_key_env="TARAVLN_TEST_KEY") as backend:
        [ok] = backend.chat([conv()], GEN)
        assert server.chat_requests[-1].headers["authorization"] == f"Bearer {secret}"
        server.responder = echo_headers
        [bad] = backend.chat([conv()], GEN)
        desc = backend.describe()
    assert ok.error is None
    assert secret not in json.dumps(desc) and "TARAVLN_TEST_KEY" not in json.dumps(desc)
    assert "HTTP 400" in bad.error and secret not in bad.error and "[REDACTED]" in bad.error
    assert bad.extra["redacted_secrets"] == 1


def test_absent_key_sends_no_authorization(monkeypatch):
    monkeypatch.delenv("TARAVLN_ABSENT_KEY", raising=False)
    with ChatServer(api_key="needed") as server, backend_for(server, api_key_env="TARAVLN_ABSENT_KEY") as backend:
        [gen] = backend.chat([conv()], GEN)
        [req] = server.chat_requests
    assert "authorization" not in req.headers
    assert "HTTP 401" in gen.error and "after 1 try" in gen.error


# ------------------------------------------------------------------------------------- args, parsing
def test_describe_and_bad_args():
    args = {"base_url": "http://127.0.0.1:9/v1/", "llm": "a", "vlm": "b", "concurrency": "3"}
    with create(args, frozenset({"translate", "stl", "decide"})) as backend:
        desc = backend.describe()
        assert backend.name == "openai" and backend.needs_language is True
    assert desc == {"backend": "openai", "base_url": "http://127.0.0.1:9/v1",
                    "models": {"decide": "b", "stl": "a", "translate": "a"}, "concurrency": 3,
                    "timeout_s": 120.0, "max_retries": 4, "backoff_s": 0.5, "max_response_bytes": 4 * 2**20,
                    "extra_body": {}, "server": None}
    bad = [({"model": "m", "concurency": "2"}, "unknown model_args"), ({"llm": "a"}, "no model for stage 'decide'"),
           ({"model": "m", "concurrency": "0"}, "concurrency must be an integer in [1, 1024], got 0"),
           # issue 29: an infinite size was an OverflowError traceback, an infinite timeout or backoff a hang
           ({"model": "m", "max_response_mb": "inf"}, "max_response_mb must be in [0.001, 4096], got inf"),
           ({"model": "m", "timeout": "nan"}, "timeout must be in [0.001, 86400], got nan"),
           ({"model": "m", "backoff": "1e999"}, "backoff must be in [0, 3600], got 1e999"),
           ({"model": "m", "concurrency": "9" * 30}, "concurrency must be an integer in [1, 1024]"),
           ({"model": "m", "timeout": "soon"}, "not a number"), ({"model": "m", "base_url": "127.0.0.1:8000"}, "http(s)"),
           ({"model": "m", "extra_body": '{"model": "x"}'}, "may not set"), ({"model": "m", "extra_body": "[1"}, "not JSON")]
    for args, message in bad:
        with pytest.raises(BackendError, match=re.escape(message)):
            create(args, frozenset({"translate", "decide"}))


def test_unreadable_frame_is_an_error_for_that_conversation_only(tmp_path):
    missing = Conversation(system="s", user=[TextPart("t"), ImagePart(tmp_path / "gone.jpg")], meta={"stage": "decide"})
    with ChatServer() as server, backend_for(server, roles=("decide",)) as backend:
        gens = backend.chat([missing, conv("fine", role="decide")], GEN)
        with pytest.raises(BackendError, match="stage 'stl' is not served"):
            backend.chat([conv(role="stl")], GEN)
        assert len(server.chat_requests) == 1
    assert "FileNotFoundError" in gens[0].error and gens[1].text == "echo: fine"


def test_think_is_stripped_and_raw_kept():
    with ChatServer() as server, backend_for(server) as backend:
        server.push(Reply.ok("<think>The tree is left.</think>\n<answer>turn left</answer>"))
        [gen] = backend.chat([conv()], GEN)
    assert gen.text == "<answer>turn left</answer>"
    assert gen.extra["raw_text"].startswith("<think>")


@pytest.mark.parametrize("raw, text", [
    ("plain", "plain"), ("<think>a</think>b", "b"), ("<think>a\nb</think> <think>c</think>d", "d"),
    ("reasoning only</think>answer", "answer"), ("<think>ran out of tokens", ""), ("x<think>y", "x"),
])
def test_strip_think(raw, text):
    assert strip_think(raw) == text


def test_retry_policy_and_retry_after_parsing():
    policy = RetryPolicy(max_retries=4, backoff_s=0.5, max_backoff_s=3.0)
    assert policy.max_tries == 5
    assert policy.delay(0, rng=lambda: 1.0) == 0.5 and policy.delay(0, rng=lambda: 0.0) == 0.25
    assert policy.delay(10, rng=lambda: 1.0) == 3.0  # capped
    assert policy.delay(0, retry_after_s=2.0, rng=lambda: 1.0) == 2.0
    assert policy.delay(0, retry_after_s=1e6, rng=lambda: 1.0) == 60.0  # the server's ask is capped too
    assert parse_retry_after({"retry-after": "3"}) == 3.0
    assert parse_retry_after({"retry-after-ms": "250", "retry-after": "9"}) == 0.25
    assert parse_retry_after({"retry-after": "Wed, 21 Oct 2015 07:28:00 GMT"}, now=0.0) > 1e9
    assert parse_retry_after({"retry-after": "soon"}) is None and parse_retry_after({}) is None


def test_import_does_not_load_httpx():
    code = "import sys, taravln_local.backends.openai_chat; print('httpx' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "False"


def test_backend_shared_across_threads():
    """Two runner threads may share one backend (e.g. --llm_model and --model on one server)."""
    with ChatServer() as server, backend_for(server, concurrency="4") as backend:
        results: dict[int, list[str]] = {}

        def work(k: int) -> None:
            results[k] = [g.text for g in backend.chat([conv(f"t{k}-{i}") for i in range(3)], GEN)]

        threads = [threading.Thread(target=work, args=(k,)) for k in range(3)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=30)
    assert results == {k: [f"echo: t{k}-{i}" for i in range(3)] for k in range(3)}


def test_a_frame_over_640x360_pixels_is_scaled_down_before_it_is_sent_and_a_dataset_frame_goes_as_is(tmp_path):
    """Issue 29 (Also): openai sent a 4096x4096 frame 0'0 as it was (16,384 visual tokens on a Qwen server)."""
    import base64
    import io

    from PIL import Image

    from taravln_local.messages import ImagePart

    def sent(path):
        return base64.b64decode(ImagePart(path).data_url().split(",", 1)[1])

    Image.new("RGB", (640, 360), (60, 120, 30)).save(tmp_path / "frame.jpg")
    Image.new("RGB", (4096, 4096), (90, 140, 60)).save(tmp_path / "huge.jpg")
    Image.new("RGB", (1280, 720), (90, 140, 60)).save(tmp_path / "hd.png")
    assert sent(tmp_path / "frame.jpg") == (tmp_path / "frame.jpg").read_bytes()  # byte for byte
    for name, size in (("huge.jpg", (480, 480)), ("hd.png", (640, 360))):
        with Image.open(io.BytesIO(sent(tmp_path / name))) as img:
            assert (img.format, img.size) == ("JPEG", size)
