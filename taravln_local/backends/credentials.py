"""API keys for server backends: where they may come from, and keeping them out of everything we store.

Why: ``model_args`` are written to ``run_config.json`` and ``results.json``, answers and errors to
``samples_a2a.jsonl`` -- files that are shared, committed and uploaded. So a key comes from the
environment only (the variable named by ``api_key_env``), never from ``model_args``, a URL or
``extra_body``; and a server that echoes the key back (in an answer, a reasoning field or an error
body) does not get it written down.

- :func:`looks_secret` -- is a model_arg / JSON field / query parameter name one that carries a secret?
  (``api_key``, ``token``, ``Authorization``, ``password``, ``x-api-key`` ...; not ``max_tokens``).
- :func:`looks_like_key` -- is a value shaped like a provider key (``sk-...``, ``hf_...``, ``Bearer ...``),
  whatever it is called? :func:`value_problem` adds a URL carrying credentials; both are asked of every
  door a value comes in by: a model_arg, each string inside ``extra_body`` (inline or ``@file``) and its keys,
  and each part of a URL (its path segments, query names and values, and fragment).
- :func:`refuse_url_credentials` -- a ``base_url`` with ``user:password@``, ``?api_key=...``, a signed-URL
  parameter (``?sig=``, ``X-Amz-Signature=``) or a key-shaped path segment is refused: stripping it silently
  would only turn into 401s, and a refused URL is never stored.
- :class:`Redactor` -- replaces the key's value by ``[REDACTED]`` in any text, counting replacements.
  In a model's answer, a value shorter than :data:`MIN_SECRET_CHARS` is taken for a placeholder, not a
  secret (vLLM's convention is ``OPENAI_API_KEY=EMPTY``): replacing ``EMPTY`` in answers would alter
  honest text for nothing. Our own error text is redacted whatever the key's length.
- :func:`warn_if_plain_http` -- a key about to travel unencrypted to another machine is logged once.

    looks_secret("api_key"), looks_secret("max_tokens")          # True, False
    redactor = Redactor("sk-live-0123456789")
    redactor.text("echo sk-live-0123456789")                     # ("echo [REDACTED]", 1)
"""

from __future__ import annotations

import ipaddress
import json
import logging
import re
import threading
import urllib.parse
from typing import Any

from taravln_local.backends.base import BackendError

log = logging.getLogger(__name__)

REDACTED = "[REDACTED]"
#: Shorter key values are placeholders (``EMPTY``), not redacted.
MIN_SECRET_CHARS = 8
# whole words of a name, split at _ - . and case changes
_SECRET_WORDS = {"key", "apikey", "token", "secret", "password", "passwd", "pwd", "authorization", "auth",
                 "bearer", "credential", "credentials", "cookie"}
# words of the query parameters that sign a URL (Azure SAS ``sig``, S3 ``X-Amz-Signature``, GCS
# ``X-Goog-Signature``, Azure Functions ``code``): in a query they are credentials too
_SIGNED_URL_WORDS = {"sig", "signature", "code"}
_WORD = re.compile(r"[A-Z]?[a-z0-9]+|[A-Z]+(?![a-z])")
_ENV_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
# values shaped like a provider key, whatever the key is called
_KEY_SHAPED = re.compile(r"^(sk-|hf_|ghp_|gho_|xox[bp]-|Bearer\s)\S{8,}")
# where a URL part is cut into pieces that could each be a key: /v1/sk-..., #token=sk-..., ;key:sk-...
_URL_PIECE_BREAKS = re.compile(r"[/=&;:,]")


def looks_secret(name: str) -> bool:
    """True for names that carry credentials: any word of it is key/token/secret/password/auth/..."""
    return any(word.lower() in _SECRET_WORDS for word in _WORD.findall(name))


def looks_like_key(value: object) -> bool:
    """True for a string shaped like a provider key (``sk-...``, ``hf_...``, ``ghp_...``, ``Bearer ...``)."""
    return isinstance(value, str) and _KEY_SHAPED.match(value.strip()) is not None


def value_problem(value: object) -> str | None:
    """Why ``value`` carries a credential (``"holds what looks like a key"``, ``"has credentials in its URL
    (query sig=...)"``), or None. The phrase never shows the value."""
    if not isinstance(value, str):
        return None
    if looks_like_key(value):
        return "holds what looks like a key"
    if "://" in value and (where := url_credentials(value.strip())) is not None:
        return f"has credentials in its URL ({where})"
    return None


def secret_fields(data: Any, path: str = "") -> list[str]:
    """Dotted paths of every place in a JSON value (``extra_body``) that carries a credential, at any depth:
    a secret-looking key (``headers.Authorization``), a string value :func:`value_problem` refuses
    (``priority`` holding ``sk-...``, a URL with ``?sig=``), or a key that is itself key-shaped (named
    ``<a key-shaped name>``: a path never shows a secret).

    Walked with an explicit stack, in document order: a value nested deeper than Python's stack is
    scanned like any other (a recursive walk raised ``RecursionError`` on it)."""
    found: list[str] = []
    stack: list[tuple[str, Any]] = [(path, data)]
    while stack:
        here, value = stack.pop()
        children: list[tuple[str, Any]] = []
        if isinstance(value, dict):
            for key, item in value.items():
                shown = "<a key-shaped name>" if value_problem(str(key)) else str(key)
                child = f"{here}.{shown}" if here else shown
                if looks_secret(str(key)) or shown != str(key):
                    found.append(child)
                children.append((child, item))
        elif isinstance(value, list):
            children = [(f"{here}[{i}]", item) for i, item in enumerate(value)]
        elif value_problem(value) is not None:
            found.append(here or "(the value)")
        stack.extend(reversed(children))  # the first child is scanned next: document order
    return found


def arg_problems(args: dict[str, str], allowed: tuple[str, ...] = ()) -> list[str]:
    """One phrase per ``model_args`` entry that carries a credential, in the order given: a secret-looking
    name (``api_key=``; not ``api_key_env``, which names a variable, nor a name in ``allowed``), a value
    :func:`value_problem` refuses, or a JSON value (an inline ``extra_body``) with a credential inside."""
    problems = []
    for key, value in args.items():
        if key not in allowed and looks_secret(key) and not key.lower().endswith("_env"):
            problems.append(f"{key}= names a secret")
        elif (why := value_problem(value)) is not None:
            problems.append(f"{key}= {why}")
        elif (inside := _json_secret_fields(value)):
            problems.append(f"{key}= carries credentials inside ({', '.join(inside)})")
    return problems


def _json_secret_fields(value: str) -> list[str]:
    """:func:`secret_fields` of a value that is a JSON object or array; [] for anything else."""
    if not isinstance(value, str) or not value.lstrip().startswith(("{", "[")):
        return []
    try:
        data = json.loads(value)
    except (ValueError, RecursionError):
        return []  # not JSON: whoever reads it refuses it
    return secret_fields(data)


def refuse_secret_args(backend: str, args: dict[str, str], allowed: tuple[str, ...]) -> None:
    """BackendError naming (not showing) every ``model_args`` key that looks like it holds a credential, by its
    name or by its value (:func:`arg_problems`: the check ``--model_args`` gets before a run, for callers that
    build backends directly)."""
    bad = sorted(k for k in args if k not in allowed and looks_secret(k))
    if bad:
        raise BackendError(f"{backend}: model_args may not carry credentials ({', '.join(bad)}); put the key in "
                           f"an environment variable and pass its name: api_key_env=NAME (default OPENAI_API_KEY)")
    problems = [p for p in arg_problems(args, allowed) if not p.startswith("base_url=")]  # base_url: its own line
    if problems:
        raise BackendError(f"{backend}: model_args may not carry credentials ({'; '.join(problems)}); put the key "
                           f"in an environment variable and pass its name: api_key_env=NAME "
                           f"(default OPENAI_API_KEY)")


def check_env_name(backend: str, name: str) -> str:
    """``api_key_env`` names a variable; a value that is not a variable name is most likely the key itself."""
    if not _ENV_NAME.match(name):
        raise BackendError(f"{backend}: api_key_env must name an environment variable (e.g. OPENAI_API_KEY), "
                           f"not hold the key; got a value of {len(name)} characters that is not a variable name")
    return name


def url_credentials(url: str) -> str | None:
    """Where ``url`` carries credentials, without their values, or None: ``user:password@host``; ``query
    api_key=...`` (a secret-looking or signed-URL parameter name, or a key-shaped value); ``a path segment
    that looks like a key`` (``/v1/sk-...``); ``the #fragment`` (a key-shaped piece, or a secret-looking
    name: ``#access_token=...``)."""
    try:
        parts = urllib.parse.urlsplit(url)
    except ValueError:  # an invalid IPv6 host: whoever reads the URL refuses it
        return None
    if "@" in parts.netloc:
        return "user:password@host"
    names = set()
    for name, value in urllib.parse.parse_qsl(parts.query, keep_blank_values=True):
        if looks_like_key(name):
            names.add("<a key-shaped name>")
        elif _names_query_secret(name) or looks_like_key(value):
            names.add(name)
    if names:
        return f"query {', '.join(sorted(names))}=..."
    if _has_key_piece(parts.path):
        return "a path segment that looks like a key"
    fragment_names = [k for k, _ in urllib.parse.parse_qsl(parts.fragment, keep_blank_values=True)]
    if _has_key_piece(parts.fragment) or any(_names_query_secret(k) for k in fragment_names):
        return "the #fragment"
    return None


def _names_query_secret(name: str) -> bool:
    """A query parameter name that carries a credential: a secret-looking name, or one that signs the URL."""
    return looks_secret(name) or any(w.lower() in _SIGNED_URL_WORDS for w in _WORD.findall(name))


def _has_key_piece(text: str) -> bool:
    """Whether a URL part (percent-decoded), cut at ``/ = & ; : ,``, has a key-shaped piece."""
    return any(looks_like_key(piece) for piece in _URL_PIECE_BREAKS.split(urllib.parse.unquote(text)))


def refuse_url_credentials(backend: str, url: str) -> None:
    """BackendError for ``user:password@`` or a secret-looking query parameter in ``url`` (not echoed)."""
    where = url_credentials(url)
    if where == "user:password@host":
        raise BackendError(f"{backend}: base_url may not carry credentials (user:password@host); give the host "
                           f"alone and the key through api_key_env=NAME (an environment variable)")
    if where is not None:
        raise BackendError(f"{backend}: base_url may not carry credentials ({where}); "
                           f"give the key through api_key_env=NAME (an environment variable)")


def refuse_url_fragment(backend: str, url: str) -> None:
    """BackendError for a ``base_url`` with a ``#fragment`` (not echoed): the request URL is ``base_url +
    "/chat/completions"``, so every request went to the part before ``#`` (a POST to ``/v1``)."""
    if "#" in url:
        raise BackendError(f"{backend}: base_url may not have a #fragment (every request would go to the URL before "
                           f"the '#'); give the server's URL alone, e.g. http://127.0.0.1:8000/v1")


def check_key_value(backend: str, env_name: str, key: str) -> None:
    """A key with whitespace or control characters cannot be a header value; httpx's error would show it."""
    if any(c.isspace() or ord(c) < 32 or ord(c) == 127 for c in key):
        raise BackendError(f"{backend}: the key in ${env_name} contains whitespace or control characters "
                           f"(a trailing newline?); its value is not shown")


class Redactor:
    """Replaces one secret value in text; a no-op for an absent key, or one shorter than ``min_chars``."""

    def __init__(self, secret: str | None, min_chars: int = MIN_SECRET_CHARS):
        self._secret = secret if secret and len(secret) >= min_chars else None

    def text(self, text: str) -> tuple[str, int]:
        if not self._secret or not isinstance(text, str) or self._secret not in text:
            return text, 0
        return text.replace(self._secret, REDACTED), text.count(self._secret)

    def value(self, value: Any) -> tuple[Any, int]:
        """Strings, and strings inside lists and dicts (``Generation.extra``), redacted; lists and dicts are
        copied, anything else kept. Iterative: a server's JSON nested 100,000 deep is no ``RecursionError``."""
        root = [value]
        count = 0
        stack: list[tuple[Any, Any]] = [(root, 0)]  # (container, key) of each value still to visit
        while stack:
            holder, key = stack.pop()
            item = holder[key]
            if isinstance(item, str):
                holder[key], n = self.text(item)
                count += n
            elif isinstance(item, list):
                holder[key] = copied = list(item)
                stack.extend((copied, i) for i in range(len(copied)))
            elif isinstance(item, dict):
                holder[key] = copied = dict(item)
                stack.extend((copied, k) for k in copied)
        return root[0], count


def is_loopback(url: str) -> bool:
    """The URL's host is this machine (127.0.0.0/8, ::1, localhost): nothing sent there crosses a network."""
    host = (urllib.parse.urlsplit(url).hostname or "").lower().rstrip(".")
    if host == "localhost" or host.endswith(".localhost"):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


_warned: set[str] = set()
_warned_lock = threading.Lock()


def warn_if_plain_http(backend: str, url: str, env_name: str) -> bool:
    """Log once per host and process when a key would go over ``http://`` to another machine. True if logged."""
    parts = urllib.parse.urlsplit(url)
    if parts.scheme != "http" or is_loopback(url):
        return False
    host = parts.hostname or ""
    with _warned_lock:
        if host in _warned:
            return False
        _warned.add(host)
    log.warning("%s: the API key from $%s is sent unencrypted (http://) to %s; use https:// or a tunnel",
                backend, env_name, host)
    return True
