"""Experiment files: one file per experiment of the paper, one ``[[variant]]`` table per row of its table.

The keys are ``run``'s keys (:class:`~taravln_local.config.run_config.RunConfig` fields). Top-level keys are shared by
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

Repeats: ``seeds = [0, 1, 2]`` at the top (or in a variant, for that row; ``sweep --seeds 0,1,2`` wins over
both) runs each variant once per seed, into ``<output_path>/<slug>/seed-<k>``. Each repeat is an ordinary
run whose ``seed`` (the run's ``--seed``: what a role without its own seed samples with, and the random
baseline's seed) is ``k``, so its config hash is its own and it resumes on its own. A repeat cannot also set
``seed`` or a role's ``seed=`` (every repeat would draw the same answers): that is refused here.

    seeds = [0, 1]
    [(v.key, v.config.seed) for v in load_experiment("eval/x.toml").variants]
    # [('baseline/seed-0', 0), ('baseline/seed-1', 1), ...]

Every variant is validated here, before anything runs: a typo in the fifth row is one line naming the file,
the row and the key, not a failure an hour into the sweep -- its ``model_args`` too, each number within its range
(``registry.check_args``: nothing loaded or started).
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from taravln_local.config.run_config import RunConfig, read_config_table
from taravln_local.config.fields import input_keys, merge_layers, split_list
from taravln_local.errors import BackendError, UsageError
from taravln_local.config.ranges import SEED, NumberError, read_number, shown
from taravln_local.runner.backend_pair import check_requests
from taravln_local.runner.wiring import generation_configs

VARIANT_TABLE = "variant"
#: the key of an experiment file (top level or a variant) that repeats each variant once per seed
SEEDS_KEY = "seeds"
#: a repeat's folder under its variant's
SEED_FOLDER = "seed-{}"
#: set by the sweep from the variant's name, never written in a variant
DERIVED = {"output_path": "each variant writes into <output_path>/<slug of its name>",
           "label": "a variant's name is its label"}
#: the sweep's folder for the report over all its variants; no variant may take it
REPORT_FOLDER = "report"
MAX_SLUG = 80  # characters of a variant's folder name


@dataclass(frozen=True)
class Variant:
    """One run of the sweep: a row of the file (``name``, ``slug``), once per seed when it repeats."""

    name: str
    slug: str
    config: RunConfig
    seed: int | None = None  # the repeat's seed; None: the row runs once, into its slug's folder

    @property
    def key(self) -> str:
        """The run's folder under the sweep's root, distinct per run: ``baseline`` or ``baseline/seed-1``."""
        return self.slug if self.seed is None else f"{self.slug}/{SEED_FOLDER.format(self.seed)}"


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


def parse_seeds(where: str, value: object) -> list[int] | None:
    """``[0, 1, 2]`` (a file) or ``"0,1,2"`` (a flag) as distinct seeds, each an integer in ``[0, 2^63-1]``
    (:data:`~taravln_local.config.ranges.SEED`, the run's ``--seed`` range); None when not given.

    >>> parse_seeds("--seeds", "0, 2")
    [0, 2]
    """
    if value is None:
        return None
    items = split_list(value) if isinstance(value, str) else value
    if not isinstance(items, (list, tuple)) or not items:
        raise UsageError(f"{where} must be a non-empty list of seeds (e.g. [0, 1, 2]); got {shown(value)}")
    seeds: list[int] = []
    for item in items:
        try:
            seeds.append(int(read_number(item, SEED)))
        except NumberError:  # "²" passes str.isdigit but not int(); 5,000 digits pass neither range nor int()
            raise UsageError(f"{where}: {shown(item)} is not a seed ({SEED.text()})") from None
    if len(set(seeds)) != len(seeds):
        raise UsageError(f"{where}: {seeds} names a seed twice (two repeats would be one run)")
    return seeds


def _check_repeatable(where: str, layers: tuple[dict[str, Any], ...], cfg: RunConfig) -> None:
    """A repeated row takes its seed from the repeat: one set by hand would make every repeat the same."""
    if any("seed" in layer for layer in layers):
        raise UsageError(f"{where}: 'seed' and '{SEEDS_KEY}' are both set; {SEEDS_KEY} gives each repeat its seed")
    fixed = [role for role, gen in (("gen_kwargs", cfg.gen_kwargs), ("llm_gen_kwargs", cfg.llm_gen_kwargs))
             if gen.seed is not None]
    if fixed:
        raise UsageError(f"{where}: {fixed[0]} sets seed={getattr(cfg, fixed[0]).seed}, so every repeat of "
                         f"'{SEEDS_KEY}' would sample alike; drop it (a role without a seed samples with the run's)")


def _runs_of(where: str, name: str, folder: str, root: Path, layers: tuple[dict[str, Any], ...],
             seeds: list[int] | None) -> list[Variant]:
    """The runs of one row: one into ``root/folder``, or one per seed into ``root/folder/seed-<k>``."""
    def build(seed: int | None) -> Variant:
        run_folder = root / folder if seed is None else root / folder / SEED_FOLDER.format(seed)
        derived = {"label": name, "output_path": str(run_folder)} | ({} if seed is None else {"seed": seed})
        try:
            cfg = RunConfig(**merge_layers(RunConfig, *layers, derived))  # model_args are parsed here too
            check_requests(cfg, generation_configs(cfg))  # every model_arg in range, before any variant runs
        except (UsageError, BackendError) as exc:
            raise UsageError(f"{where}: {exc}") from None
        if seed is not None:
            _check_repeatable(where, layers, cfg)
        return Variant(name, folder, cfg, seed)
    return [build(None)] if seeds is None else [build(k) for k in seeds]


def load_experiment(path: str | Path, output_path: str | Path | None = None,
                    overrides: dict[str, Any] | None = None, seeds: list[int] | None = None) -> Experiment:
    """Read and validate an experiment file; ``output_path``, ``overrides`` and ``seeds`` (``--seeds``) come
    from the command line."""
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
    shared_seeds = parse_seeds(f"--config: {path}: {SEEDS_KEY}", data.pop(SEEDS_KEY, None))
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
        own_seeds = parse_seeds(f"{where}: {SEEDS_KEY}", table.pop(SEEDS_KEY, None))
        _check_keys(where, table, known)
        folder = slug(name)
        if not folder:
            raise UsageError(f"{where}: the name has no letter or digit to name its folder by")
        if folder == REPORT_FOLDER:
            raise UsageError(f"{where}: its folder would be {folder!r}, where the sweep writes its report; rename it")
        if folder in by_slug:
            raise UsageError(f"{where}: its folder {folder!r} is also variant {by_slug[folder]!r}'s; rename one")
        by_slug[folder] = name
        row_seeds = seeds if seeds is not None else own_seeds if own_seeds is not None else shared_seeds
        variants += _runs_of(where, name, folder, Path(root), (data, table, overrides), row_seeds)
    return Experiment(path, Path(root), variants)
