"""Guided decoding over an OpenAI-compatible API: each server kind's own request field.

``--model_args server=vllm|sglang|llamacpp|openai`` names the engine behind ``base_url``; without it
the backend asks ``GET /models`` once (vLLM and SGLang name themselves in ``owned_by``, llama.cpp's
servers say ``llamacpp`` or ``me``, OpenAI ``openai``/``system``) and falls back to vLLM's field.

| server   | field sent with ``--guided on``                                   |
|----------|-------------------------------------------------------------------|
| vllm     | ``structured_outputs: {"regex": ...}`` (vLLM >= 0.12)              |
| vllm     | ``guided_regex: ...`` (vLLM < 0.12, told apart by ``GET /version``) |
| sglang   | ``regex: ...``                                                    |
| llamacpp | ``grammar: <GBNF>``                                               |
| openai   | ``response_format: {"type": "json_schema", ...}``; the JSON answer is written back as tags |

    fields = guided_fields("llamacpp", ANSWER_FORMATS["stl"])     # {"grammar": "root ::= ..."}
    guided_fields("vllm", fmt, vllm_version({"version": "0.11.2"}))  # {"guided_regex": "..."}
    text = tagged_answer("openai", ANSWER_FORMATS["stl"], raw)    # JSON -> <thought>..<subtask_list>..
"""

from __future__ import annotations

import json
import re
from typing import Any

SERVERS = ("vllm", "sglang", "llamacpp", "openai")
_OWNERS = {"vllm": "vllm", "sglang": "sglang", "llamacpp": "llamacpp", "me": "llamacpp", "llama.cpp": "llamacpp",
           "openai": "openai", "system": "openai", "openai-internal": "openai"}
FIELD_NAMES = {"vllm": "structured_outputs", "sglang": "regex", "llamacpp": "grammar", "openai": "response_format"}

#: vLLM read ``guided_regex`` (one of its ``guided_*`` fields) before 0.12, which removed them for
#: ``structured_outputs``. Later versions still accept ``guided_regex`` with HTTP 200 and ignore it (only
#: the server log says so), and older ones do not know ``structured_outputs``: the wrong field is an
#: unconstrained answer that looks like a guided one. So the version decides, from ``GET /version``.
VLLM_STRUCTURED_OUTPUTS_SINCE = (0, 12)
VLLM_LEGACY_FIELD = "guided_regex"
_VERSION = re.compile(r"v?(\d{1,6})\.(\d{1,6})(?:\.(\d{1,6}))?")


def vllm_version(payload: Any) -> tuple[int, ...] | None:
    """vLLM's ``GET /version`` answer (``{"version": "0.11.2"}``, ``"0.32.0+cpu"``) as numbers, else None."""
    version = payload.get("version") if isinstance(payload, dict) else None
    match = _VERSION.match(version.strip()) if isinstance(version, str) else None
    return tuple(int(g) for g in match.groups() if g is not None) if match else None


def is_legacy_vllm(version: tuple[int, ...] | None) -> bool:
    """True for a vLLM that reads ``guided_regex``; an unknown version is taken as a current one."""
    return version is not None and version[:2] < VLLM_STRUCTURED_OUTPUTS_SINCE


def field_name(server: str, version: tuple[int, ...] | None = None) -> str:
    """The request field that carries the grammar on ``server`` (vLLM: by its ``version``)."""
    return VLLM_LEGACY_FIELD if server == "vllm" and is_legacy_vllm(version) else FIELD_NAMES[server]


def guided_fields(server: str, answer_format: Any, version: tuple[int, ...] | None = None) -> dict[str, Any]:
    """The request-body fields that constrain one answer on ``server`` (``version``: vLLM's, if known)."""
    if server == "vllm":
        if is_legacy_vllm(version):
            return {VLLM_LEGACY_FIELD: answer_format.regex()}
        return {"structured_outputs": {"regex": answer_format.regex()}}
    if server == "sglang":
        return {"regex": answer_format.regex()}
    if server == "llamacpp":
        return {"grammar": answer_format.ebnf()}
    if server == "openai":
        return {"response_format": {"type": "json_schema", "json_schema": {
            "name": f"taravln_{answer_format.stage}", "schema": answer_format.json_schema(), "strict": True}}}
    raise ValueError(f"unknown server kind {server!r}; expected one of {SERVERS}")


def tagged_answer(server: str, answer_format: Any, text: str) -> str:
    """The answer as the parsers read it: unchanged, except OpenAI's JSON object written back as tags
    (an answer that is not the expected object -- not JSON, or JSON of another shape -- is returned as it
    came, and fails parsing visibly: a server's odd answer is the episode's outcome, never an exception)."""
    if server != "openai" or answer_format is None:
        return text
    try:
        answer = json.loads(text)
    except (json.JSONDecodeError, RecursionError):
        return text
    if not isinstance(answer, dict):
        return text
    try:
        return answer_format.from_json(answer)
    except (AttributeError, TypeError, ValueError, RecursionError):  # {"subtask_list": "x"}, items not objects, ...
        return text


def server_from_models(payload: Any) -> str | None:
    """The server kind a ``GET /models`` answer names, or None when it names none we know."""
    data = payload.get("data") if isinstance(payload, dict) else None
    for entry in data if isinstance(data, list) else []:
        owner = entry.get("owned_by") if isinstance(entry, dict) else None
        if isinstance(owner, str) and owner.lower() in _OWNERS:
            return _OWNERS[owner.lower()]
    return None
