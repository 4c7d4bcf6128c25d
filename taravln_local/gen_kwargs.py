"""Generation settings of one role as one ``k=v`` argument, as lm-evaluation-harness's ``--gen_kwargs``.

    --gen_kwargs max_new_tokens=192          # the navigator's decisions
    --llm_gen_kwargs max_new_tokens=512      # the translator and the subtask list
    gen_kwargs = {max_new_tokens = 192}      # the same in a config file (or "max_new_tokens=192")

A role's settings are a :class:`GenKwargs`. The written config (``results.json``, ``run_config.json``, the
hash) keeps the flat keys the budgets had before this argument existed -- ``max_new_tokens`` and
``llm_max_new_tokens`` -- so existing runs keep their hashes, and those keys are still read from config
files, experiment files and the command line (``--max_new_tokens 192``).

Sampling (issue 20) is five more settings: ``temperature``, ``top_p``, ``top_k``, ``repetition_penalty`` and
``seed``. Unset, a setting is neither written nor hashed (so greedy runs keep their hashes); set, it is
written as ``temperature`` / ``llm_temperature`` and reaches
:class:`~taravln_local.backends.base.GenerationConfig` by its name. ``seed`` is written as ``sampling_seed``
(``llm_sampling_seed``): the bare name is the run's ``--seed``, which a role without its own seed samples
with. ``preset=greedy|card|authors`` names a set of values (:mod:`taravln_local.sampling_presets`); it is
resolved into explicit settings when the run's config is made and never written, so a preset and the values
it stands for are one config. ``temperature=0`` is greedy: it drops the other sampling settings.

    --gen_kwargs temperature=0.7,top_p=0.8,seed=3
    --llm_gen_kwargs preset=authors              # what the authors' client sent (docs/evaluator.md)

    GenKwargs(256).updated("--gen_kwargs", {"max_new_tokens": "64"})   # GenKwargs(max_new_tokens=64)
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Mapping, Union

from taravln_local.config_fields import Form, split_table
from taravln_local.errors import UsageError

Setting = Union[int, float, str]
_PARSE = {"int": int, "float": float, "str": str}


#: settings written under another name than their own: ``seed`` is the run's ``--seed`` in the config block
WRITTEN_AS = {"seed": "sampling_seed"}
#: the settings that only mean something when sampling (``temperature > 0``)
SAMPLING_ONLY = ("top_p", "top_k", "seed")
PRESETS = ("greedy", "card", "authors")
_RANGES = (("temperature", lambda v: v >= 0, ">= 0"), ("top_p", lambda v: 0 < v <= 1, "in (0, 1]"),
           ("top_k", lambda v: v >= 0, ">= 0 (0: no top-k)"), ("repetition_penalty", lambda v: v > 0, "> 0"),
           ("seed", lambda v: v >= 0, ">= 0"))


@dataclass(frozen=True)
class GenKwargs:
    """One role's generation settings; None means unset (the backend's own default, not written)."""

    max_new_tokens: int
    temperature: float | None = None
    top_p: float | None = None
    top_k: int | None = None
    repetition_penalty: float | None = None
    seed: int | None = None
    preset: str | None = None  # resolved into the settings above by sampling_presets; never written

    @classmethod
    def names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls) if f.name != "preset")

    @property
    def sampled(self) -> bool:
        return bool(self.temperature)

    def settings(self) -> dict[str, Setting]:
        """The settings that are set, by name (what :class:`GenerationConfig` takes); the preset is not one."""
        return {name: getattr(self, name) for name in self.names() if getattr(self, name) is not None}

    def updated(self, where: str, table: Mapping[str, object]) -> GenKwargs:
        """These settings with ``table``'s (text from a flag, or typed values from a config file)."""
        known = {f.name: str(f.type) for f in fields(self)}
        unknown = sorted(set(table) - set(known))
        if unknown:
            raise UsageError(f"{where}: unknown settings {unknown}; the settings are {', '.join(known)}")
        out = replace(self, **{k: _typed(f"{where} {k}", known[k], v) for k, v in table.items()})
        out.check(where)
        return out

    def check(self, where: str) -> None:
        """Each value within its range; a sampling setting needs a temperature (or a preset giving one)."""
        if self.preset is not None and self.preset not in PRESETS:
            raise UsageError(f"{where} preset must be one of {', '.join(PRESETS)}; got {self.preset!r}")
        for name, ok, span in _RANGES:
            value = getattr(self, name)
            if value is not None and not ok(value):
                raise UsageError(f"{where} {name} must be {span}; got {value}")
        loose = [n for n in SAMPLING_ONLY if getattr(self, n) is not None]
        if loose and self.temperature is None and self.preset is None:
            raise UsageError(f"{where}: {', '.join(loose)}: sampling settings, which need temperature > 0 "
                             f"(or preset=card|authors)")

    def canonical(self) -> GenKwargs:
        """One spelling per setting: ``temperature=0`` is greedy, so the sampling-only settings go with it."""
        if self.temperature == 0:
            return replace(self, temperature=None, **{n: None for n in SAMPLING_ONLY})
        return self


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
        return {self.prefix + WRITTEN_AS.get(k, k): v for k, v in value.settings().items()}

    def aliases(self, name: str) -> dict[str, str]:
        return {self.prefix + WRITTEN_AS.get(k, k): k for k in GenKwargs.names()}

    def merge(self, name: str, base: object, more: object) -> dict[str, object]:
        return {**as_table(name, base), **as_table(name, more)}
