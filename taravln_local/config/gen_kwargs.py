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
with. ``preset=greedy|card|authors`` names a set of values (:mod:`taravln_local.config.sampling_presets`); it is
resolved into explicit settings when the run's config is made and never written, so a preset and the values
it stands for are one config. ``temperature=0`` is greedy: it drops the other sampling settings.

    --gen_kwargs temperature=0.7,top_p=0.8,seed=3
    --llm_gen_kwargs preset=authors              # what the authors' client sent (docs/evaluator.md)

Every setting has a documented range (:data:`RANGES`, issue 29), checked with its type before anything is
written -- a value outside it, NaN or an infinity (``inf``, ``1e999``, TOML ``inf``, JSON ``Infinity``) is one
line naming the setting and its range: ``max_new_tokens`` in [1, 32768]; ``temperature`` 0 (greedy) or in
[0.01, 100] (:data:`MIN_TEMPERATURE`); ``top_p`` in (0, 1]; ``top_k`` in [0, 1048576] (0: none);
``repetition_penalty`` in [0.01, 100]; ``seed`` in [0, 2^63-1], the run's ``--seed`` range. A setting given
twice in one ``k=v`` text (``temperature=0.5,temperature=0.9``) is refused too.

    GenKwargs(256).updated("--gen_kwargs", {"max_new_tokens": "64"})   # GenKwargs(max_new_tokens=64)
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Mapping, Union

from taravln_local.config.fields import Form, split_table
from taravln_local.errors import UsageError
from taravln_local.config.ranges import SEED, NumberError, Span, read_number, shown

Setting = Union[int, float, str]


#: settings written under another name than their own: ``seed`` is the run's ``--seed`` in the config block
WRITTEN_AS = {"seed": "sampling_seed"}
#: the settings that only mean something when sampling (``temperature > 0``)
SAMPLING_ONLY = ("top_p", "top_k", "seed")
PRESETS = ("greedy", "card", "authors")
#: the longest answer a role may ask for: Qwen3's card recommends 32,768 output tokens for hard problems; hf
#: reserves the KV cache for the whole budget, so an unbounded one is a reservation no machine has
MAX_NEW_TOKENS = 32_768
#: the smallest sampling temperature: vLLM raises a smaller one to this itself, and far below it (~1e-37) logits
#: divided by it overflow float32, so hf's sampler would draw the last vocabulary id every time; below it, give
#: temperature=0 (greedy, what a temperature tending to 0 means)
MIN_TEMPERATURE = 0.01
MAX_TEMPERATURE = 100.0
#: above every vocabulary (Gemma 3: 262,144 tokens); 0 is "no top-k"
MAX_TOP_K = 2**20
#: each setting's documented range (docs/cli.md, --gen_kwargs), checked before anything is written
RANGES: dict[str, Span] = {
    "max_new_tokens": Span(1, MAX_NEW_TOKENS, integer=True),
    "temperature": Span(MIN_TEMPERATURE, MAX_TEMPERATURE, also=0.0),
    "top_p": Span(0.0, 1.0, low_open=True),
    "top_k": Span(0, MAX_TOP_K, integer=True),
    # the penalty divides (or multiplies) every seen token's logit: outside this it pushes them past float32's range
    "repetition_penalty": Span(0.01, 100.0),
    "seed": SEED,
}
_NOTES = {"temperature": " (0: greedy)", "top_k": " (0: no top-k)"}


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
        out = replace(self, **{k: _typed(f"{where} {k}", k, known[k], v) for k, v in table.items()})
        out.check(where)
        return out

    def check(self, where: str) -> None:
        """Each value within its range; a sampling setting needs a temperature (or a preset giving one)."""
        if self.preset is not None and self.preset not in PRESETS:
            raise UsageError(f"{where} preset must be one of {', '.join(PRESETS)}; got {shown(self.preset)}")
        self.check_ranges(where)
        loose = [n for n in SAMPLING_ONLY if getattr(self, n) is not None]
        if loose and self.temperature is None and self.preset is None:
            raise UsageError(f"{where}: {', '.join(loose)}: sampling settings, which need temperature > 0 "
                             f"(or preset=card|authors)")

    def check_ranges(self, where: str) -> None:
        """Each set value within its :data:`RANGES` (also what a preset or a model card filled in)."""
        for name, span in RANGES.items():
            value = getattr(self, name)
            if value is not None and not span.holds(value):
                raise UsageError(f"{where} {name} must be {span.text()}{_NOTES.get(name, '')}; got {shown(value)}")

    def canonical(self) -> GenKwargs:
        """One spelling per setting: ``temperature=0`` is greedy, so the sampling-only settings go with it."""
        if self.temperature == 0:
            return replace(self, temperature=None, **{n: None for n in SAMPLING_ONLY})
        return self


def _typed(where: str, name: str, annotation: str, value: object) -> Setting | None:
    """A setting's value from text (a flag) or a TOML / JSON value: the declared type, a number finite and
    within :data:`RANGES` (one line naming the setting and its range otherwise)."""
    base = annotation.replace(" | None", "").strip()
    if value is None and "None" in annotation:
        return None
    if base == "str":
        if isinstance(value, str):
            return value.strip()
        raise UsageError(f"{where} must be text; got {shown(value)}")
    try:
        return read_number(value, RANGES[name])
    except NumberError as exc:
        if exc.kind_error:
            raise UsageError(f"{where} {exc}") from None
        raise UsageError(f"{where} must be {RANGES[name].text()}{_NOTES.get(name, '')}; got {shown(value)}") from None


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
