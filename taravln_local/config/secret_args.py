"""Secrets never reach a config file: model_args that look like credentials are refused.

``run_config.json`` and ``results.json`` record the whole config, ``model_args`` included, so a key passed
as ``api_key=sk-...`` (or a ``base_url`` with ``user:pass@``) would be written to disk and shared with
the results. Keys come from the environment only: the ``openai`` backend reads the variable named by
``api_key_env`` (default ``OPENAI_API_KEY``). The check runs while the config is validated, before any
file is written. What counts as a secret is :mod:`taravln_local.backends.credentials`' call: a secret-looking
name, a key-shaped value (``sk-...``), a URL with ``user:pass@``, a secret-looking or signed-URL query parameter
(``?key=``, ``?sig=``), a key-shaped path segment or a fragment holding one, and any of these inside a JSON value
(an inline ``extra_body``). The openai backend refuses the same again, for callers that build backends directly,
and checks an ``extra_body=@file`` when it reads the file -- also before anything is written.

    refuse_secrets("model_args", "base_url=http://127.0.0.1:8000/v1,api_key_env=MY_KEY")   # fine
    refuse_secrets("model_args", "api_key=sk-abc")     # UsageError naming api_key and api_key_env
"""

from __future__ import annotations

from taravln_local.backends.base import BackendError, parse_model_args
from taravln_local.backends.credentials import arg_problems
from taravln_local.errors import UsageError


def secret_problems(items: dict[str, str]) -> list[str]:
    """One phrase per model_arg that looks like it carries a credential (:func:`~taravln_local.backends.
    credentials.arg_problems`: by its name, its value, a part of its URL, or a string inside its JSON)."""
    return arg_problems(items)


def refuse_secrets(name: str, text: str | None) -> None:
    """Raise :class:`UsageError` when ``--name`` (``k=v,k=v``) carries a credential."""
    try:
        items = parse_model_args(text)
    except BackendError as exc:
        raise UsageError(f"--{name}: {exc}") from None
    problems = secret_problems(items)
    if problems:
        raise UsageError(f"--{name}: {'; '.join(problems)}. Secrets are never written to run_config.json or "
                         "results.json: put the key in an environment variable and pass its name "
                         "(api_key_env=VAR for the openai backend)")
