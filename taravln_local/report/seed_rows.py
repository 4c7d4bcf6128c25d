"""A variant's repeats (``seeds`` of a sweep: one run per seed) folded into one table row.

Why fold: three repeats of one row side by side read as three methods; what a reader wants is the row's
mean and how far the seeds spread. So the report's method tables (comparison, ablation, per scene) show one
:class:`SeedRow` per variant: each metric the mean over its seeds, the spread as min-max across seeds (not a
standard deviation: with two or three seeds an sd says little, the extremes say what was seen), and each
seed's own number in the CSV. The paired table, the latency table and the episode timelines keep one row per
run: pairing and timing are per run.

Runs are repeats of one row when they have the same non-empty ``label`` (a sweep gives each repeat its
variant's name) and configs equal but for the seed and where/how fast they ran (:data:`NOT_COMPARED`), and at
least two different seeds. Anything else stays a row of its own.

    rows = fold_seeds(runs)          # [RunInput | SeedRow], in the order of each row's first run
    rows[1].seeds, rows[1].group("all").SR   # ([0, 1], 0.5): the mean of the two seeds' SR
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from statistics import fmean
from typing import Any, Union

from taravln_local.outputs.results import GroupMetrics, GroupSpans, IntervalMethod, ResultsConfig, RunResults
from taravln_local.record import EpisodeRecord
from taravln_local.report import names
from taravln_local.report.inputs import RunInput

#: config keys two repeats of one row may differ in: the seed, the folder, and where / how fast they ran
NOT_COMPARED = frozenset({"hash", "seed", "output_path", "batch_size", "resume", "progress", "offline",
                          "fail_fast", "export_upstream"})
#: the metrics a folded row averages (a :class:`GroupMetrics` field each)
FOLDED = ("SR", "NE", "ISR", "bertscore_f1", "bertscore_f1_clean", "bertscore_f1_mistaken")


def run_seed(run: RunInput) -> int | None:
    """The run's ``seed`` as its results.json config holds it (None when absent or not a number)."""
    value = run.config.to_json().get("seed")
    return value if isinstance(value, int) and not isinstance(value, bool) else None


def _fold_key(run: RunInput) -> tuple[str, str] | None:
    config = run.config.to_json()
    label = config.get("label")
    if run.config.command != "run" or not isinstance(label, str) or not label.strip() or run_seed(run) is None:
        return None
    rest = {k: v for k, v in config.items() if k not in NOT_COMPARED}
    return label.strip(), repr(sorted(rest.items(), key=lambda kv: kv[0]))


@dataclass
class SeedRow:
    """Several runs of one variant, one per seed, as one row; read like a :class:`RunInput` by the tables."""

    runs: list[RunInput]
    name: str = ""

    @property
    def seeds(self) -> list[int]:
        return [run_seed(r) or 0 for r in self.runs]

    @property
    def path(self) -> Path:
        """The variant's folder: the repeats' common parent (``<variant>`` above ``seed-<k>``)."""
        parents = {r.path.parent for r in self.runs}
        return parents.pop() if len(parents) == 1 else self.runs[0].path

    @property
    def model_config(self) -> ResultsConfig:
        return self.runs[0].model_config

    @property
    def config(self) -> ResultsConfig:
        return self.runs[0].config

    @property
    def results(self) -> RunResults:
        """The first repeat's: what the captions read of it (split source, limit, scenes) is alike in all."""
        return self.runs[0].results

    @property
    def records(self) -> list[EpisodeRecord]:
        return self.runs[0].records

    @property
    def by_id(self) -> dict[str, EpisodeRecord]:
        return self.runs[0].by_id

    @property
    def interval_method(self) -> IntervalMethod:
        return self.runs[0].interval_method

    @property
    def protocol(self) -> tuple[str | None, str | None]:
        return self.runs[0].protocol

    @property
    def dataset_path(self) -> str | None:
        return self.runs[0].dataset_path

    @property
    def instruction_field(self) -> str:
        return self.runs[0].instruction_field  # a config key: alike in every repeat

    def per_seed(self, group: str, metric: str) -> list[float | None]:
        """One number per seed, in seed order of :attr:`runs`."""
        out = []
        for r in self.runs:
            g = r.group(group)
            out.append(getattr(g, metric) if g is not None else None)
        return out

    def group(self, name: str) -> GroupMetrics | None:
        """The group's mean over the seeds (a metric that some seed lacks: None); n the fewest any seed scored
        (all alike unless some aborted), aborted summed over the seeds."""
        groups = [r.group(name) for r in self.runs]
        if any(g is None for g in groups):
            return None
        means: dict[str, Any] = {}
        for metric in FOLDED:
            values = self.per_seed(name, metric)
            means[metric] = None if any(v is None for v in values) else fmean(values)  # type: ignore[arg-type]
        return GroupMetrics(**means, n=min(g.n for g in groups if g is not None),
                            aborted=sum(g.aborted for g in groups if g is not None))

    def spans(self, name: str) -> GroupSpans | None:
        """None: a row over several seeds has no bootstrap interval of its own; its spread is the seeds'."""
        return None

    def spread(self, group: str, metric: str) -> tuple[float, float] | None:
        """(min, max) of the metric across the seeds, None when some seed has no value."""
        values = self.per_seed(group, metric)
        if any(v is None for v in values):
            return None
        return min(values), max(values)  # type: ignore[type-var]


Row = Union[RunInput, SeedRow]


def fold_seeds(runs: list[RunInput]) -> list[Row]:
    """The table rows of ``runs``: each variant's repeats as one :class:`SeedRow` (see the module docstring),
    every other run as itself, in the order of each row's first run."""
    groups: dict[object, list[RunInput]] = {}
    for i, run in enumerate(runs):
        key = _fold_key(run)
        groups.setdefault(key if key is not None else i, []).append(run)
    rows: list[Row] = []
    for members in groups.values():
        seeds = [run_seed(r) for r in members]
        if len(members) > 1 and len(set(seeds)) == len(seeds):
            ordered = sorted(members, key=lambda r: run_seed(r) or 0)
            rows.append(SeedRow(ordered, names.method_name(ordered[0].model_config)))
        else:
            rows += members
    return rows


def all_seeds(rows: list[Row]) -> list[int]:
    """Every seed of the folded rows, sorted (the CSV's per-seed columns); [] when nothing was folded."""
    return sorted({s for r in rows if isinstance(r, SeedRow) for s in r.seeds})


def seeds_text(rows: list[Row]) -> str | None:
    """The caption's phrase on folded rows, or None when there are none."""
    folded = [r for r in rows if isinstance(r, SeedRow)]
    if not folded:
        return None
    counts = sorted({len(r.runs) for r in folded})
    which = "; ".join(f"{r.name}: seeds {', '.join(map(str, r.seeds))}" for r in folded)
    return (f"a row over several seeds ({which}) gives the mean of {' or '.join(map(str, counts))} seeds' "
            "numbers, its spread as the min-max across seeds (the 'seeds' columns) and each seed's numbers in "
            "the CSV; it has no 95% interval of its own, and its aborted count is summed over its seeds")
