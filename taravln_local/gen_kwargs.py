"""Generation settings of one role as one ``k=v`` argument, as lm-evaluation-harness's ``--gen_kwargs``.

    --gen_kwargs max_new_tokens=192          # the navigator's decisions
    --llm_gen_kwargs max_new_tokens=512      # the translator and the subtask list
    gen_kwargs = {max_new_tokens = 192}      # the same in a config file (or "max_new_tokens=192")

A role's settings are a :class:`GenKwargs`. The written config (``results.json``, ``run_config.json``, the
hash) keeps the flat keys the budgets had before this argument existed -- ``max_new_tokens`` and
``llm_max_new_tokens`` -- so existing runs keep their hashes, and those keys are still read from config
files, experiment files and the command line (``--max_new_tokens 192``).

A setting added later (issue 20: sampling) is one line in :class:`GenKwargs`, ``temperature: float | None
= None``: unset, it is neither written nor hashed; set, it is written as ``temperature`` /
``llm_temperature`` and reaches :class:`~taravln_local.backends.base.GenerationConfig` by its name. (A
setting may not take the name of a run option: ``seed`` is the run's ``--seed``.)

    GenKwargs(256).updated("--gen_kwargs", {"max_new_tokens": "64"})   # GenKwargs(max_new_tokens=64)
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Mapping, Union

from taravln_local.config_fields import Form, split_table
from taravln_local.errors import UsageError

Setting = Union[int, float, str]
_PARSE = {"int": int, "float": float, "str": str}


@dataclass(frozen=True)
class GenKwargs:
    """One role's generation settings; None means unset (the backend's own default, not written)."""

    max_new_tokens: int

    @classmethod
    def names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))

    def settings(self) -> dict[str, Setting]:
        """The settings that are set, by name (what :class:`GenerationConfig` takes)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) is not None}

    def updated(self, where: str, table: Mapping[str, object]) -> GenKwargs:
        """These settings with ``table``'s (text from a flag, or typed values from a config file)."""
        known = {f.name: str(f.type) for f in fields(self)}
        unknown = sorted(set(table) - set(known))
        if unknown:
            raise UsageError(f"{where}: unknown settings {unknown}; the settings are {', '.join(known)}")
        return replace(self, **{k: _typed(f"{where} {k}", known[k], v) for k, v in table.items()})


def _typed(where: str, annotation: str, value: object) -> Setting | None:
    base = annotation.replace(" | None", "").strip()
    if value is None and "None" in annotation:
        return None
    if isinstance(value, str):
        try:
            return _PARSE[base](value.strip())
        except ValueError:
            pass
    elif base == "str" or isinstance(value, bool):
        pass
    elif isinstance(value, int) or (base == "float" and isinstance(value, float)):
        return _PARSE[base](value)
    raise UsageError(f"{where} must be {'an integer' if base == 'int' else 'a number' if base == 'float' else 'text'}"
                     f"; got {value!r}")


def as_table(name: str, value: object) -> dict[str, object]:
    """A ``--gen_kwargs`` value as a table: ``"k=v,k=v"`` text, a table (TOML/JSON) or a :class:`GenKwargs`."""
    if value is None:
        return {}
    if isinstance(value, GenKwargs):
        return dict(value.settings())
    if isinstance(value, str):
        return dict(split_table(name, value))
    if isinstance(value, dict) and all(isinstance(k, str) for k in value):
        return dict(value)
    raise UsageError(f"{name} must be k=v,k=v settings or a table of them; got {value!r} ({type(value).__name__})")


@dataclass(frozen=True)
class GenKwargsForm(Form):
    """A :class:`GenKwargs` field: read from text or a table over the role's defaults, written (and read
    back) as flat keys -- the setting's name after ``prefix``."""

    prefix: str  # "" for the navigator, "llm_" for the translator and the subtask list

    def read(self, name: str, value: object, default: object) -> GenKwargs:
        if isinstance(value, GenKwargs):
            return value
        assert isinstance(default, GenKwargs)
        return default.updated(f"--{name}", as_table(name, value))

    def write(self, name: str, value: object) -> dict[str, object]:
        assert isinstance(value, GenKwargs)
        return {self.prefix + k: v for k, v in value.settings().items()}

    def aliases(self, name: str) -> dict[str, str]:
        return {self.prefix + k: k for k in GenKwargs.names()}

    def merge(self, name: str, base: object, more: object) -> dict[str, object]:
        return {**as_table(name, base), **as_table(name, more)}
