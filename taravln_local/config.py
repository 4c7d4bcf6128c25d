"""Run configuration: one dataclass, validated in ``__post_init__``, exposed through argparse,
loadable from a TOML/JSON file (``--config``), and written into results. Which of its fields make a
run's identity (the config hash) is :mod:`taravln_local.identity`'s business.

The choices of ``--model``, ``--protocol``, ``--protocol_variant`` and ``--complexity`` are read from
their owners (the backend registry, the protocols, the aggregation), never repeated here.

    cfg = RunConfig(dataset="demo", output_path="out/demo", model="random")
    cfg.to_dict()["protocol"]   # 'faithful'
"""

from __future__ import annotations

import argparse
import json
import tomllib
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from taravln_local.backends.registry import LANGUAGE_BACKENDS, MODEL_MAPPING
from taravln_local.data.episode import SCENES as SCENE_NAMES
from taravln_local.data.load import INSTRUCTION_FIELDS
from taravln_local.errors import UsageError
from taravln_local.protocol.aggregate import COMPLEXITY_CHOICES
from taravln_local.protocol.scoring import PROTOCOLS, VARIANTS
from taravln_local.roles.prompt_set import PRINCIPLES as PRINCIPLE_NAMES
from taravln_local.runner.language_stages import STL_FALLBACKS
from taravln_local.secret_args import refuse_secrets


def _opt(default: Any, help: str, choices: tuple[str, ...] | None = None, takes: str | None = None) -> Any:
    """A config field. ``takes="list"``: a comma-separated flag, also written as a list in a config file;
    ``takes="table"``: ``k=v,k=v`` options, also written as a table (TOML) or an object (JSON);
    ``takes="paths"``: one or more values after the flag (``--inputs A B``), kept as a list of strings."""
    return field(default=default, metadata={"help": help, "choices": choices, "takes": takes})


def check_fields(obj: Any, required: tuple[str, ...]) -> None:
    """Shared ``__post_init__`` checks: value types (config files can hold any), required fields set,
    values within their declared choices."""
    for f in fields(obj):
        setattr(obj, f.name, coerce_value(f, getattr(obj, f.name)))
    for name in required:
        if not getattr(obj, name):
            raise UsageError(f"--{name} is required")
    for f in fields(obj):
        choices = f.metadata.get("choices")
        value = getattr(obj, f.name)
        if choices and value is not None and value not in choices:
            raise UsageError(f"--{f.name} must be one of {', '.join(choices)}; got {value!r}")


_TYPE_WORDS = {"str": "a string", "int": "an integer", "bool": "true or false"}


def coerce_value(f: Any, value: Any) -> Any:
    """``value`` checked against field ``f``'s declared type; lists and tables joined where the flag takes them.

    The command line already gives the right types; a config file can give anything (``batch_size = "abc"``,
    ``principles = 5``), and each wrong type is one line naming the key, not a traceback later.

        scenes = ["farm", "forest"]          -> "farm,forest"
        model_args = {dtype = "bfloat16"}    -> "dtype=bfloat16"
    """
    base = str(f.type).replace(" | None", "").strip()
    if value is None:
        if "None" in str(f.type) or f.default is None:
            return None
        raise UsageError(f"{f.name}: a value is required (got null)")
    takes = f.metadata.get("takes")
    if takes == "paths":
        items = [value] if isinstance(value, str) else value
        if not isinstance(items, (list, tuple)) or not items or not all(isinstance(v, str) and v for v in items):
            raise UsageError(f"{f.name} must be one or more paths; got {value!r}")
        return list(items)
    if takes == "list" and isinstance(value, (list, tuple)):
        if not all(isinstance(v, str) and "," not in v for v in value):
            raise UsageError(f"{f.name}: a list must hold strings without commas; got {value!r}")
        return ",".join(v.strip() for v in value)
    if takes == "table" and isinstance(value, dict):
        return _join_table(f.name, value)
    ok = {"str": isinstance(value, str), "bool": isinstance(value, bool),
          "int": isinstance(value, int) and not isinstance(value, bool)}.get(base, True)
    if not ok:
        also = {"list": " or a list of strings", "table": " or a table of options"}.get(takes or "", "")
        raise UsageError(f"{f.name} must be {_TYPE_WORDS.get(base, base)}{also}; got {value!r} "
                         f"({type(value).__name__})")
    return value


def _join_table(name: str, table: dict[str, Any]) -> str:
    items = []
    for key, v in table.items():
        if isinstance(v, bool):
            v = "1" if v else "0"
        if not isinstance(v, (str, int, float)) or "," in str(v) or "=" in str(key) or "," in str(key):
            raise UsageError(f"{name}.{key}: option values must be strings or numbers without commas; got {v!r}")
        items.append(f"{key}={v}")
    return ",".join(items)


@dataclass
class RunConfig:
    dataset: str = _opt(None, "A2A dataset folder ({place}_{id}/...) or 'demo' for the bundled synthetic set")
    output_path: str = _opt(None, "output folder (samples_a2a.jsonl, results.json, profile.json)")
    model: str = _opt(None, "backend for the navigator (and for translator/STL unless --llm_model)",
                      tuple(MODEL_MAPPING))
    model_args: str = _opt("", "backend options k=v,k=v (e.g. llm=...,vlm=...,dtype=bfloat16,quant=4bit)",
                           takes="table")
    llm_model: str | None = _opt(None, "separate backend for the translator and the subtask list",
                                 LANGUAGE_BACKENDS)
    llm_model_args: str = _opt("", "options of --llm_model, k=v,k=v", takes="table")
    translator: str = _opt("on", "'off' gives the AgriVLN baseline (instruction straight to the subtask list)",
                           ("on", "off"))
    principles: str = _opt(",".join(PRINCIPLE_NAMES), "translation principles, any subset of IR,ER,HL,RR,RM "
                           "(empty string: none)", takes="list")
    protocol: str = _opt("faithful", "evaluation protocol: the authors' code bit-exact, or the corrected one",
                         PROTOCOLS)
    protocol_variant: str = _opt("tara", "evaluator revision: tara (T-araVLN), agrivln (AgriVLN 2026), imac "
                                 "(IMAC/MDE-AgriVLN), agrivln-2025 (AgriVLN v1) -- its scoring and decide horizon",
                                 VARIANTS)
    instruction_field: str = _opt("instruction", "info.json field the model reads: the instruction, or an A2A-MI "
                                  "mistake-injected copy (MIa, MIn, MIv)", INSTRUCTION_FIELDS)
    early_stop: str = _opt("on", "stop calling the VLM once an episode's outcome is decided (same metrics)",
                           ("on", "off"))
    batch_size: int = _opt(8, "episodes stepped together; one backend batch per step")
    scenes: str | None = _opt(None, "comma-separated scenes to run (default: all)", takes="list")
    episodes: str | None = _opt(None, "comma-separated episode ids to run (default: all)", takes="list")
    limit: int | None = _opt(None, "run only the first N episodes -- for testing only, recorded in results")
    seed: int = _opt(0, "seed for sampling backends and the random baseline")
    resume: str = _opt("on", "skip episodes already in samples_a2a.jsonl under the same config", ("on", "off"))
    bertscore_model: str | None = _opt(None, "BERTScore encoder id or local path (default: bert-score's English default)")
    bertscore_layers: int | None = _opt(None, "encoder layer for BERTScore (required for a local path)")
    bertscore: str = _opt("on", "compute BERTScore of original vs translated instruction", ("on", "off"))
    complexity: str = _opt("auto", "subtask count for low/high: labelled (info.json subtask_count), "
                           "STL length, or auto (labelled where the episode has it)", COMPLEXITY_CHOICES)
    stl_fallback: str = _opt("abort", "an unparsable subtask list aborts the episode (as upstream), or becomes "
                             "one subtask holding the whole instruction (recorded per episode)", STL_FALLBACKS)
    guided: str = _opt("off", "grammar-constrained answers for the translator, the subtask list and the navigator, "
                       "in each backend's native form (hf: xgrammar; openai: per server=)", ("off", "on"))
    max_new_tokens: int = _opt(256, "generation budget of one navigator decision")
    llm_max_new_tokens: int = _opt(1024, "generation budget of the translator and the subtask list")
    export_upstream: bool = _opt(False, "also write runs/<exp>/<episode>/*.json in the authors' layout under OUT")
    progress: str = _opt("auto", "progress bar on stderr (auto: only on a TTY outside CI)", ("auto", "on", "off"))
    offline: bool = _opt(False, "set the Hugging Face offline variables before any model library loads")
    label: str | None = _opt(None, "the name of this run in reports and tables (default: made from the config)")
    fail_fast: bool = _opt(False, "stop at the first internal error (a bug) with its traceback, instead of "
                           "recording the episode, going on, and exiting 3 at the end")
    follow_links: bool = _opt(False, "follow symlinks that leave the dataset root (default: the episode aborts)")

    def __post_init__(self) -> None:
        check_fields(self, ("dataset", "output_path", "model"))
        if self.batch_size < 1:
            raise UsageError(f"--batch_size must be >= 1; got {self.batch_size}")
        if self.limit is not None and self.limit < 1:
            raise UsageError(f"--limit must be >= 1; got {self.limit}")
        unknown = [p for p in self.principle_list if p not in PRINCIPLE_NAMES]
        if unknown:
            raise UsageError(f"--principles: unknown {unknown}; choose from {','.join(PRINCIPLE_NAMES)}")
        bad_scenes = [s for s in self.scene_list or [] if s not in SCENE_NAMES]
        if bad_scenes:
            raise UsageError(f"--scenes: unknown {bad_scenes}; choose from {','.join(SCENE_NAMES)}")
        for name in ("model_args", "llm_model_args"):
            refuse_secrets(name, getattr(self, name))

    @property
    def principle_list(self) -> list[str]:
        items = [p.strip().upper() for p in (self.principles or "").split(",") if p.strip()]
        return [p for p in PRINCIPLE_NAMES if p in items] + [p for p in items if p not in PRINCIPLE_NAMES]

    @property
    def scene_list(self) -> list[str] | None:
        return [s.strip() for s in self.scenes.split(",") if s.strip()] if self.scenes else None

    @property
    def episode_list(self) -> list[str] | None:
        return [e.strip() for e in self.episodes.split(",") if e.strip()] if self.episodes else None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def read_config_table(path: Path) -> dict[str, Any]:
    """A ``--config`` file's top-level table (TOML, or JSON by extension); unreadable, unparsable or not a
    table (a JSON list) is one line."""
    try:
        text = Path(path).read_text(encoding="utf-8")
        data = json.loads(text) if Path(path).suffix == ".json" else tomllib.loads(text)
    except FileNotFoundError:
        raise UsageError(f"--config: file not found: {path}") from None
    except OSError as exc:
        raise UsageError(f"--config: {path}: cannot read ({exc.strerror or exc})") from None
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise UsageError(f"--config: {path}: cannot parse ({exc})") from None
    if not isinstance(data, dict):
        raise UsageError(f"--config: {path}: the top level must be a table of options (an object in JSON); "
                         f"got {type(data).__name__}")
    return data


def load_config_file(path: str, cls: type | None = None) -> dict[str, Any]:
    """Read ``--config FILE`` (TOML, or JSON by extension); keys are RunConfig field names."""
    data = read_config_table(Path(path))
    data = data.get("run", data)  # allow a [run] table
    if not isinstance(data, dict):
        raise UsageError(f"--config: {path}: run must be a table of options (an object in JSON); "
                         f"got {type(data).__name__}")
    known = {f.name for f in fields(cls or RunConfig)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise UsageError(f"--config: {path}: unknown keys {unknown}")
    return data


def add_arguments(parser: argparse.ArgumentParser, cls: type = RunConfig, skip: tuple[str, ...] = ()) -> None:
    """One ``--name`` per dataclass field (but those in ``skip``), help and choices from the field metadata."""
    for f in fields(cls):
        if f.name in skip:
            continue
        kwargs: dict[str, Any] = {"help": f.metadata.get("help"), "default": argparse.SUPPRESS}
        if f.metadata.get("choices"):
            kwargs["choices"] = f.metadata["choices"]
        if f.metadata.get("takes") == "paths":
            kwargs["nargs"] = "+"
        if f.type in ("bool", bool):
            kwargs["action"] = "store_true"
        elif f.type in ("int", "int | None", int):
            kwargs["type"] = int
        parser.add_argument(f"--{f.name}", **kwargs)


def config_from_args(ns: argparse.Namespace, cls: type = RunConfig) -> Any:
    """Defaults < --config file < command line."""
    values: dict[str, Any] = {}
    if getattr(ns, "config", None):
        values.update(load_config_file(ns.config, cls))
    names = {f.name for f in fields(cls)}
    values.update({k: v for k, v in vars(ns).items() if k in names})
    return cls(**values)
