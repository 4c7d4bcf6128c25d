"""Secrets never reach a config file: model_args that look like credentials are refused.

``run_config.json`` and ``results.json`` record the whole config, ``model_args`` included, so a key passed
as ``api_key=sk-...`` (or a ``base_url`` with ``user:pass@``) would be written to disk and shared with
the results. Keys come from the environment only: the ``openai`` backend reads the variable named by
``api_key_env`` (default ``OPENAI_API_KEY``). The check runs while the config is validated, before any
file is written. What counts as a secret-looking name is :func:`taravln_local.backends.credentials.looks_secret`'s
call (the openai backend refuses the same names again, for callers that build backends directly).

    refuse_secrets("model_args", "base_url=http://127.0.0.1:8000/v1,api_key_env=MY_KEY")   # fine
    refuse_secrets("model_args", "api_key=sk-abc")     # UsageError naming api_key and api_key_env
"""

from __future__ import annotations

import re

from taravln_local.backends.base import BackendError, parse_model_args
from taravln_local.backends.credentials import looks_secret, url_credentials
from taravln_local.errors import UsageError

# values shaped like a provider key, whatever the key is called
_SECRET_VALUE = re.compile(r"^(sk-|hf_|ghp_|gho_|xox[bp]-|Bearer\s)\S{8,}")


def secret_problems(items: dict[str, str]) -> list[str]:
    """One phrase per model_arg that looks like it carries a credential."""
    problems = []
    for key, value in items.items():
        if looks_secret(key) and not key.lower().endswith("_env"):  # api_key_env names a variable
            problems.append(f"{key}= names a secret")
        elif _SECRET_VALUE.match(value.strip()):
            problems.append(f"{key}= holds what looks like a key")
        elif "://" in value and (where := url_credentials(value.strip())) is not None:
            problems.append(f"{key}= has credentials in its URL ({where})")
    return problems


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
