"""Run configuration: one dataclass, validated in ``__post_init__``, exposed through argparse,
loadable from a TOML/JSON file (``--config``), and written into results. How each field is declared
(help, choices, identity role, written form) is :mod:`taravln_local.config.fields`'s; the options
``run`` shares with ``score`` and ``sweep`` are declared once in :mod:`taravln_local.config.sections`;
which fields make a run's identity (the config hash) :mod:`taravln_local.config.identity` derives from them.

    cfg = RunConfig(dataset="demo", output_path="out/demo", model="random", guided="on")
    cfg.guided, cfg.to_dict()["guided"]   # (True, 'on'): a real bool, written as it always was

The switches (``translator``, ``early_stop``, ``resume``, ``bertscore``, ``guided``) are bools:
``--guided`` / ``--no-guided`` on the command line, also ``--guided on|off``; ``true`` or ``"on"`` in a
file. The generation settings are one argument per role (:mod:`taravln_local.config.gen_kwargs`).
"""

from __future__ import annotations

import argparse
import json
import tomllib
from dataclasses import InitVar, dataclass, fields
from pathlib import Path
from typing import Any, Sequence, TypeVar

from taravln_local.backends.registry import LANGUAGE_BACKENDS, MODEL_MAPPING
from taravln_local.config.fields import (LATER, LOCATION, ON_OFF, OUTPUT, OnOff, alias_clashes, check_fields,
                                         fold_aliases, input_keys, merge_layers, option, spec_of, split_list,
                                         WrittenWhenSet, written_config)
from taravln_local.config.sections import (DatasetOptions, GenerationOptions, OutputOptions, ScoringOptions,
                                           SelectionOptions)
from taravln_local.data.episode import SCENES as SCENE_NAMES
from taravln_local.data.selection import EpisodeSelection
from taravln_local.errors import UsageError
from taravln_local.config.gen_kwargs import GenKwargs
from taravln_local.config.methods import IMAC, METHODS, TARA, resolve
from taravln_local.config.model_args import POLICIES
from taravln_local.roles.prompt_set import PRINCIPLES as PRINCIPLE_NAMES
from taravln_local.roles.translator import VISION_MODES
from taravln_local.config.sampling_presets import resolve_presets
from taravln_local.config.secret_args import refuse_secrets
from taravln_local.stages import STL_FALLBACKS

Config = TypeVar("Config")


def _translator_off_by(method: str, translator: bool) -> str:
    """The setting the user gave that leaves the translator off: ``--method imac`` or ``agrivln`` runs none
    whatever ``--translator`` says, so the method is named first; else ``--translator off``."""
    if method != TARA:
        return f"--method {method} runs no translator"
    return "--translator off"


@dataclass
class RunConfig:
    dataset: str = DatasetOptions.dataset.field()
    output_path: str = OutputOptions.output_path.field()
    model: str = option(None, "backend for the navigator (and for translator/STL unless --llm_model)",
                        tuple(MODEL_MAPPING), role=OUTPUT)
    model_args: str = option("", "backend options k=v,k=v (e.g. llm=...,vlm=...,dtype=bfloat16,quant=4bit)",
                             takes="table", role=OUTPUT)
    llm_model: str | None = option(None, "separate backend for the translator and the subtask list",
                                   LANGUAGE_BACKENDS, role=OUTPUT)
    llm_model_args: str = option("", "options of --llm_model, k=v,k=v", takes="table", role=OUTPUT)
    # unset: the method's own (on for tara, off for agrivln and imac), resolved before anything reads it
    translator: bool = option(None, "off gives the AgriVLN baseline (instruction straight to the subtask list) "
                              "(default: on; off for --method agrivln / imac, where on is refused)",
                              role=OUTPUT, form=ON_OFF)
    principles: str = option(",".join(PRINCIPLE_NAMES), "translation principles, any subset of IR,ER,HL,RR,RM "
                             "(empty string: none)", takes="list", role=OUTPUT)
    translator_vision: str = option("off", "first_frame: the translator reads frame 0'0 with the instruction, on a "
                                    "VLM (the navigator's, or --llm_model when that names one) -- our extension, "
                                    "not the paper's", VISION_MODES, role=LATER,
                                    form=WrittenWhenSet("off"))
    protocol: str = ScoringOptions.protocol.field()
    # unset: the method's own revision (imac for --method imac, else tara), resolved before anything reads it
    protocol_variant: str = ScoringOptions.protocol_variant.field(
        default=None, help="evaluator revision: tara (T-araVLN), agrivln (AgriVLN 2026), imac (IMAC/MDE-AgriVLN), "
        "agrivln-2025 (AgriVLN v1) -- its scoring and decide horizon (default: tara; imac with --method imac)")
    instruction_field: str = DatasetOptions.instruction_field.field()
    early_stop: bool = option(True, "stop calling the VLM once an episode's outcome is decided (same metrics)",
                              role=OUTPUT, form=ON_OFF)
    batch_size: int = option(8, "episodes stepped together; one backend batch per step", role=LOCATION)
    scenes: str | None = SelectionOptions.scenes.field()
    episodes: str | None = SelectionOptions.episodes.field()
    limit: int | None = SelectionOptions.limit.field()
    seed: int = GenerationOptions.seed.field()
    resume: bool = OutputOptions.resume.field()
    bertscore_model: str | None = ScoringOptions.bertscore_model.field()
    bertscore_layers: int | None = ScoringOptions.bertscore_layers.field()
    bertscore: bool = ScoringOptions.bertscore.field()
    complexity: str = ScoringOptions.complexity.field()
    stl_fallback: str = option("abort", "an unparsable subtask list aborts the episode (as upstream), or becomes "
                               "one subtask holding the whole instruction (recorded per episode)", STL_FALLBACKS,
                               role=OUTPUT)
    guided: bool = GenerationOptions.guided.field()
    gen_kwargs: GenKwargs = GenerationOptions.gen_kwargs.field()
    llm_gen_kwargs: GenKwargs = GenerationOptions.llm_gen_kwargs.field()
    export_upstream: bool = OutputOptions.export_upstream.field()
    progress: str = OutputOptions.progress.field()
    offline: bool = option(False, "set the Hugging Face offline variables before any model library loads",
                           role=LOCATION)
    label: str | None = OutputOptions.label.field()
    fail_fast: bool = OutputOptions.fail_fast.field()
    follow_links: bool = DatasetOptions.follow_links.field()
    # added after runs existed: last, so the config blocks written before keep their key order
    method: str = option("tara", "pipeline: tara (translator, subtask list, navigator), agrivln (no translator; "
                         "= --translator off), imac (IMAC-AgriVLN: the VLM repairs the instruction on frame 0'0 and "
                         "checks the current subtask on every frame; no translator)", METHODS, role=LATER)
    # the budgets' keywords from before --gen_kwargs, for Python callers: folded into the two fields above
    max_new_tokens: InitVar[int | None] = None
    llm_max_new_tokens: InitVar[int | None] = None

    def __post_init__(self, max_new_tokens: int | None, llm_max_new_tokens: int | None) -> None:
        legacy = {"max_new_tokens": max_new_tokens, "llm_max_new_tokens": llm_max_new_tokens}
        folded = fold_aliases(RunConfig, {"gen_kwargs": self.gen_kwargs, "llm_gen_kwargs": self.llm_gen_kwargs,
                                          **{k: v for k, v in legacy.items() if v is not None}})
        self.gen_kwargs, self.llm_gen_kwargs = folded["gen_kwargs"], folded["llm_gen_kwargs"]
        check_fields(self, ("dataset", "output_path", "model"))
        given = (self.method, self.translator)  # what the user set: a refusal names it, not what resolve made
        self.method, self.translator, self.protocol_variant = resolve(self.method, self.translator,
                                                                      self.protocol_variant)
        if self.method == IMAC and self.model in POLICIES:
            raise UsageError(f"--method imac needs a VLM for its repair and check calls; --model {self.model} is "
                             "an action policy")
        if self.batch_size < 1:
            raise UsageError(f"--batch_size must be >= 1; got {self.batch_size}")
        if self.limit is not None and self.limit < 1:
            raise UsageError(f"--limit must be >= 1; got {self.limit}")
        unknown = [p for p in self.principle_list if p not in PRINCIPLE_NAMES]
        if unknown:
            raise UsageError(f"--principles: unknown {unknown}; choose from {','.join(PRINCIPLE_NAMES)}")
        if self.translator_vision != "off":
            if self.model in POLICIES:
                raise UsageError(f"--translator_vision {self.translator_vision}: --model {self.model} is an action "
                                 "policy, which runs no translator")
            if not self.translator:
                raise UsageError(f"--translator_vision {self.translator_vision} needs the translator; "
                                 f"it is off ({_translator_off_by(*given)})")
        bad_scenes = [s for s in self.scene_list or [] if s not in SCENE_NAMES]
        if bad_scenes:
            raise UsageError(f"--scenes: unknown {bad_scenes}; choose from {','.join(SCENE_NAMES)}")
        for name in ("model_args", "llm_model_args"):
            refuse_secrets(name, getattr(self, name))
        self.gen_kwargs, self.llm_gen_kwargs = resolve_presets(self)  # explicit values before anything hashes
        for name in ("gen_kwargs", "llm_gen_kwargs"):  # a card's values, or a GenKwargs a caller built, ranged too
            getattr(self, name).check_ranges(f"--{name}")

    @property
    def principle_list(self) -> list[str]:
        items = [p.upper() for p in split_list(self.principles)]
        return [p for p in PRINCIPLE_NAMES if p in items] + [p for p in items if p not in PRINCIPLE_NAMES]

    @property
    def scene_list(self) -> list[str] | None:
        return split_list(self.scenes) or None

    @property
    def episode_list(self) -> list[str] | None:
        return split_list(self.episodes) or None

    @property
    def selection(self) -> EpisodeSelection:
        return EpisodeSelection.of(self.scenes, self.episodes, self.limit)

    def to_dict(self) -> dict[str, Any]:
        """The written config: the switches as "on"/"off", the generation settings as their flat keys."""
        return written_config(self)


# a generation setting written under a run option's name (``seed``) would overwrite it in the config block
if alias_clashes(RunConfig):
    raise TypeError(f"generation settings named like run options: {alias_clashes(RunConfig)}")


def config_block(cfg: Any, dataset_path: Path | str, **extra: Any) -> dict[str, Any]:
    """What a folder's ``results.json`` ``config`` and ``run_config.json`` ``config`` hold: the written
    config (a config, or its ``to_dict()`` made already), the resolved dataset folder, then ``extra`` in the
    order given (hash, command, prompt hashes)."""
    written = cfg if isinstance(cfg, dict) else cfg.to_dict()
    return {**written, "dataset_path": str(dataset_path), **extra}


# ----------------------------------------------------------------------------------------- files
class _DuplicateKey(ValueError):
    """A JSON object that names a key twice (``str()`` names the key)."""


def _refuse_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """``object_pairs_hook`` for a JSON config: TOML refuses a key given twice, ``json.loads`` keeps the last one
    silently (``{"seed": 1, "seed": 2}`` ran seed 2), so a JSON file refuses it too, at any depth."""
    seen: set[str] = set()
    for key, _ in pairs:
        if key in seen:
            raise _DuplicateKey(key)
        seen.add(key)
    return dict(pairs)


def read_config_table(path: Path) -> dict[str, Any]:
    """A ``--config`` file's top-level table (TOML, or JSON by extension); unreadable, unparsable, a key given
    twice or not a table (a JSON list) is one line."""
    try:
        text = Path(path).read_text(encoding="utf-8")
        data = (json.loads(text, object_pairs_hook=_refuse_duplicate_keys) if Path(path).suffix == ".json"
                else tomllib.loads(text))
    except FileNotFoundError:
        raise UsageError(f"--config: file not found: {path}") from None
    except OSError as exc:
        raise UsageError(f"--config: {path}: cannot read ({exc.strerror or exc})") from None
    except _DuplicateKey as exc:
        raise UsageError(f"--config: {path}: key {str(exc)!r} is given twice; give each key once") from None
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise UsageError(f"--config: {path}: cannot parse ({exc})") from None
    except RecursionError:
        raise UsageError(f"--config: {path}: cannot parse (nested deeper than Python's stack)") from None
    except ValueError:  # an integer of more than 4,300 digits: both parsers hand it to int(), which refuses it
        raise UsageError(f"--config: {path}: cannot parse (an integer of more than 4,300 digits; no option takes "
                         "one)") from None
    if not isinstance(data, dict):
        raise UsageError(f"--config: {path}: the top level must be a table of options (an object in JSON); "
                         f"got {type(data).__name__}")
    return data


def load_config_file(path: str, cls: type | None = None) -> dict[str, Any]:
    """Read ``--config FILE`` (TOML, or JSON by extension); keys are the config class's field names (and the
    written keys they are read back from, e.g. ``max_new_tokens``)."""
    data = read_config_table(Path(path))
    data = _run_table(path, data)
    if not isinstance(data, dict):
        raise UsageError(f"--config: {path}: run must be a table of options (an object in JSON); "
                         f"got {type(data).__name__}")
    unknown = sorted(set(data) - input_keys(cls or RunConfig))
    if unknown:
        raise UsageError(f"--config: {path}: unknown keys {unknown}")
    return data


def _run_table(path: str, data: dict[str, Any]) -> Any:
    """The options of a file: its ``[run]`` table when it has one (eval/*.toml), else the file's top level.

    A key beside a ``[run]`` table is refused, not dropped: in TOML every key above ``[run]`` lies beside it,
    so ``gen_kwargs = {temperature = 0.7}`` written there silently gave a greedy run."""
    if "run" not in data:
        return data
    stray = sorted(k for k in data if k != "run")
    if stray:
        raise UsageError(f"--config: {path}: keys beside the [run] table are not read: {stray}; put them inside "
                         "[run] (in TOML: below the [run] line), or drop the [run] header and give every key at "
                         "the top level")
    return data["run"]


# -------------------------------------------------------------------------------------- argparse
class OnOffAction(argparse.Action):
    """``--guided`` / ``--no-guided``, and ``--guided on|off``, the spelling from before it was a bool."""

    def __init__(self, option_strings: Sequence[str], dest: str, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, nargs="?", choices=("on", "off"), metavar="on|off", **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        if option_string is not None and option_string.startswith("--no-"):
            if values is not None:
                parser.error(f"{option_string} takes no value")
            setattr(namespace, self.dest, False)
        else:
            setattr(namespace, self.dest, values != "off")


def _help_with_default(f: Any) -> str | None:
    """The field's help, ending in its default when that says something (not None, "", False) and the help
    does not already name one: argparse's own default is SUPPRESS (a config file may set the value), so
    ``--help`` and docs/cli.md would otherwise never show it. An on/off switch shows its default as on/off."""
    spec = spec_of(f)
    text, default = spec.help, f.default
    if text is None or default is None or default is False or default == "" or "default" in text:
        return text
    if isinstance(spec.form, OnOff):
        default = "on" if default else "off"
    return f"{text} (default: {str(default).replace('%', '%%')})"


def add_arguments(parser: argparse.ArgumentParser, cls: type = RunConfig, skip: tuple[str, ...] = ()) -> None:
    """One ``--name`` per dataclass field (but those in ``skip``), help and choices from its declaration;
    a form's aliases (``--max_new_tokens``) are read but not listed."""
    for f in fields(cls):
        if f.name in skip:
            continue
        spec = spec_of(f)
        kwargs: dict[str, Any] = {"help": _help_with_default(f), "default": argparse.SUPPRESS}
        flags = [f"--{f.name}"]
        if spec.choices:
            kwargs["choices"] = spec.choices
        if spec.takes == "paths":
            kwargs["nargs"] = "+"
        if isinstance(spec.form, OnOff):
            flags.append(f"--no-{f.name}")
            kwargs["action"] = OnOffAction
        elif f.type in ("bool", bool):
            kwargs["action"] = "store_true"
        elif f.type in ("int", "int | None", int):
            kwargs["type"] = int
        parser.add_argument(*flags, **kwargs)
        for alias in spec.form.aliases(f.name) if spec.form is not None else ():
            parser.add_argument(f"--{alias}", default=argparse.SUPPRESS, help=argparse.SUPPRESS)


def config_from_args(ns: argparse.Namespace, cls: type[Config] = RunConfig) -> Config:  # type: ignore[assignment]
    """Defaults < --config file < command line."""
    from_file = load_config_file(ns.config, cls) if getattr(ns, "config", None) else {}
    keys = input_keys(cls)
    given = {k: v for k, v in vars(ns).items() if k in keys}
    return cls(**merge_layers(cls, from_file, given))
