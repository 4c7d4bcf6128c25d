"""Experiment files: one file per experiment of the paper, one ``[[variant]]`` table per row of its table.

The keys are ``run``'s keys (:class:`~taravln_local.config.RunConfig` fields). Top-level keys are shared by
every variant; each ``[[variant]]`` has a ``name`` (the row's name in reports: it becomes ``RunConfig.label``,
which is not part of the config hash) and the keys it sets for itself. A variant's key replaces the shared
one whole (a variant's ``model_args`` is its entire ``model_args``, not merged into the shared one), but for
``gen_kwargs`` / ``llm_gen_kwargs``, which merge setting by setting, as their flat keys (``max_new_tokens``) do.
The command line of ``sweep`` wins over both, for every variant. So a variant's config is

    RunConfig defaults < top-level keys < the variant's keys < command-line options of ``sweep``

and it writes into ``<output_path>/<slug of its name>`` (``--output_path`` of ``sweep``, else the file's
top-level ``output_path``). Variants do not set ``output_path`` or ``label``: the folder and the name follow
from ``name``, so two rows can never share a folder (names whose slugs collide are refused).

    # eval/ablation_principles.toml
    dataset = "/data/A2A"
    output_path = "out/ablation_principles"
    model = "hf"
    model_args = "vlm=qwen2.5-vl-7b-instruct,dtype=bfloat16"

    [[variant]]
    name = "Baseline"
    translator = "off"

    [[variant]]
    name = "+ Inessential Removal (IR)"
    principles = "IR"

    experiment = load_experiment("eval/ablation_principles.toml", overrides={"dataset": "/mnt/A2A"})
    [(v.name, v.slug, v.config.output_path) for v in experiment.variants]
    # [('Baseline', 'baseline', 'out/ablation_principles/baseline'), ('+ Inessential Removal (IR)',
    #   'inessential-removal-ir', 'out/ablation_principles/inessential-removal-ir')]

Every variant is validated here, before anything runs: a typo in the fifth row is one line naming the file,
the row and the key, not a failure an hour into the sweep.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from taravln_local.config import RunConfig, read_config_table
from taravln_local.config_fields import input_keys, merge_layers
from taravln_local.errors import UsageError

VARIANT_TABLE = "variant"
#: set by the sweep from the variant's name, never written in a variant
DERIVED = {"output_path": "each variant writes into <output_path>/<slug of its name>",
           "label": "a variant's name is its label"}
#: the sweep's folder for the report over all its variants; no variant may take it
REPORT_FOLDER = "report"
MAX_SLUG = 80  # characters of a variant's folder name


@dataclass(frozen=True)
class Variant:
    name: str
    slug: str
    config: RunConfig


@dataclass(frozen=True)
class Experiment:
    path: Path
    output_path: Path
    variants: list[Variant]


def slug(name: str) -> str:
    """A folder name for a variant: lower case, runs of anything but ``a-z 0-9 . _ -`` become one ``-``.

    >>> slug("T-araVLN (Qwen2.5-7B-Instruct)")
    't-aravln-qwen2.5-7b-instruct'
    >>> slug("+ Inessential Removal (IR)")
    'inessential-removal-ir'

    A slug longer than :data:`MAX_SLUG` characters keeps its first 71 and an 8-digit digest of the name, so a
    300-character name still gives a folder name every file system takes, and two long names two folders.
    """
    out = re.sub(r"[^a-z0-9._-]+", "-", name.lower())
    out = re.sub(r"-{2,}", "-", out).strip("-.")
    if len(out) <= MAX_SLUG:
        return out
    # a file system takes 255 bytes per name: a long one keeps its start and a digest of the whole name
    digest = hashlib.sha256(name.encode("utf-8", "surrogatepass")).hexdigest()[:8]
    return f"{out[:MAX_SLUG - 9].rstrip('-.')}-{digest}"


def _check_keys(where: str, table: dict[str, Any], known: set[str]) -> None:
    unknown = sorted(set(table) - known)
    if unknown:
        raise UsageError(f"{where}: unknown keys {unknown} (the keys are run's options)")
    derived = sorted(set(table) & set(DERIVED))
    if derived:
        raise UsageError(f"{where}: {derived[0]!r} cannot be set per variant: {DERIVED[derived[0]]}")


def load_experiment(path: str | Path, output_path: str | Path | None = None,
                    overrides: dict[str, Any] | None = None) -> Experiment:
    """Read and validate an experiment file; ``output_path`` and ``overrides`` come from the command line."""
    path = Path(path)
    data = read_config_table(path)
    if "run" in data and VARIANT_TABLE not in data:
        raise UsageError(f"--config: {path} is a single run's config (a [run] table, no [[variant]] tables); "
                         f"run it with: python -m taravln_local.eval run --config {path}")
    tables = data.pop(VARIANT_TABLE, None)
    if not tables or not isinstance(tables, list) or not all(isinstance(t, dict) for t in tables):
        raise UsageError(f"--config: {path}: an experiment needs one [[variant]] table per row "
                         "(each with a name and the options it sets)")
    root = output_path if output_path is not None else data.pop("output_path", None)
    data.pop("output_path", None)
    if not root:
        raise UsageError(f"--output_path is required (or output_path at the top of {path})")
    known = input_keys(RunConfig)
    _check_keys(f"--config: {path}", data, known)
    overrides = dict(overrides or {})
    variants: list[Variant] = []
    by_slug: dict[str, str] = {}
    for i, table in enumerate(tables, 1):
        table = dict(table)
        name = table.pop("name", None)
        if not isinstance(name, str) or not name.strip():
            raise UsageError(f"--config: {path}: variant {i} needs a name (a non-empty string)")
        name = name.strip()
        where = f"--config: {path}: variant {name!r}"
        _check_keys(where, table, known)
        folder = slug(name)
        if not folder:
            raise UsageError(f"{where}: the name has no letter or digit to name its folder by")
        if folder == REPORT_FOLDER:
            raise UsageError(f"{where}: its folder would be {folder!r}, where the sweep writes its report; rename it")
        if folder in by_slug:
            raise UsageError(f"{where}: its folder {folder!r} is also variant {by_slug[folder]!r}'s; rename one")
        by_slug[folder] = name
        derived = {"label": name, "output_path": str(Path(root) / folder)}
        values = merge_layers(RunConfig, data, table, overrides, derived)
        try:
            cfg = RunConfig(**values)  # model_args are parsed here too
        except UsageError as exc:
            raise UsageError(f"{where}: {exc}") from None
        variants.append(Variant(name, folder, cfg))
    return Experiment(path, Path(root), variants)
