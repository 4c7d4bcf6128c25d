"""Run identity: which settings make two runs the same run, its hash, and what differs when not.

A run's config hash covers everything that determines an episode's outputs -- models, prompts,
protocol, generation budgets, the dataset folder -- and deliberately not what only decides *which*
episodes run or *where and how fast* (batch size, scenes, ``--limit``, a server's port, a request
timeout). So a run can be resumed with another batch size, extended to more episodes, or pointed at a
vLLM server on a new port; a change that would change outputs is refused with the differing keys.

Which config fields are location/speed-only is each field's own declaration (its identity role, in
:mod:`taravln_local.config.sections` or ``config.py``); which ``--model_args`` keys are is each backend's
(``LOCATION_ARGS`` in its module, read through the registry).

    h = config_hash(cfg, {"dataset_path": "/data/A2A", "prompt_hashes": prompts.hashes(cfg.principle_list)})
    config_diff(old_config, new_config)      # ['protocol']
    score_hash(source_hash, "corrected", "tara", "auto")
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

from taravln_local.backends.base import parse_model_args
from taravln_local.backends.registry import location_args
from taravln_local.config.run_config import RunConfig
from taravln_local.config.fields import LATER, LOCATION, identity_roles, written_defaults
from taravln_local.config.methods import hashed_method

# Each RunConfig field declares its role where it is declared (config_fields.OUTPUT / LOCATION / LATER);
# the two lists below follow from those declarations, in field order.
_ROLES = identity_roles(RunConfig)
#: RunConfig fields that never change what an episode's outputs are: where, which episodes, how fast
NON_OUTPUT_FIELDS = tuple(name for name, role in _ROLES.items() if role == LOCATION)
#: fields added after runs already existed, with the (written) default that reproduces those runs: hashed only
#: when set to something else, so adding an option never makes an existing folder "a different config"
LATER_FIELDS = written_defaults(RunConfig, LATER)
_MODEL_ARGS = (("model", "model_args"), ("llm_model", "llm_model_args"))


def _digest(blob: Any) -> str:
    return hashlib.sha256(json.dumps(blob, sort_keys=True, default=str).encode()).hexdigest()[:16]


def output_config(config: dict[str, Any]) -> dict[str, Any]:
    """The output-determining part of a ``RunConfig.to_dict()``: model_args parsed, location keys out."""
    keyed = {k: v for k, v in config.items()
             if k not in NON_OUTPUT_FIELDS and not (k in LATER_FIELDS and v == LATER_FIELDS[k])}
    if "method" in keyed and not hashed_method(config):  # agrivln is --translator off by name: hashed as before
        del keyed["method"]
    for backend_key, args_key in _MODEL_ARGS:
        if args_key in keyed:
            keyed[args_key] = output_model_args(config.get(backend_key), parse_model_args(keyed[args_key]))
    return keyed


def output_model_args(backend: str | None, args: dict[str, str]) -> dict[str, str]:
    """A backend's parsed ``--model_args`` without its location/speed-only keys, sorted by key: the part
    that decides outputs (hashed here; also what makes two sweep backends one, ``sweep.models.pool_key``)."""
    drop = location_args(backend)
    return {k: v for k, v in sorted(args.items()) if k not in drop}


def config_hash(config: dict[str, Any], extra: dict[str, Any]) -> str:
    """16 hex digits over :func:`output_config` plus ``extra`` (prompt hashes, dataset path)."""
    return _digest({"config": output_config(config), "extra": extra})


def config_diff(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """Output-determining keys whose values differ between two configs (model_args by key)."""
    a, b = output_config(old), output_config(new)
    out = []
    for key in sorted(set(a) | set(b)):
        if isinstance(a.get(key), dict) and isinstance(b.get(key), dict):
            out += [f"{key}.{k}" for k in sorted(set(a[key]) | set(b[key])) if a[key].get(k) != b[key].get(k)]
        elif a.get(key) != b.get(key):
            out.append(key)
    return out


def score_hash(source: str, protocol: str, variant: str, complexity: str) -> str:
    """The identity of a ``score`` output: what was scored (a run's config hash, or the authors'
    runs folder) and how. Scoring a run of ours with the run's own settings keeps the run's hash."""
    return _digest({"source": source, "protocol": protocol, "variant": variant, "complexity": complexity})
