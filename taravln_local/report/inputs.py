"""One ``report`` input: an output folder's ``results.json`` and the records behind it, checked to agree.

A report is only as good as the numbers it copies, so it never trusts ``results.json`` alone: the
records of ``samples_a2a.jsonl`` (read with the same :class:`~taravln_local.outputs.samples.SamplesFile`
the runner writes with) go through the same :func:`~taravln_local.protocol.aggregate.aggregate` that
wrote ``results.json``, and the two must be equal, number for number. A folder whose results were
edited by hand, or whose samples file changed after the results were written (a resumed run killed
before its summary), is refused with one line naming the first number that differs. Before that, each
record's scores must be ones a scorer writes (:mod:`.record_check`: SR 0 or 1, NE 0 to 10 km, ISR
``0 <= done <= total``): a folder re-made from hand-edited records agrees with them and is refused too.

The 95% intervals are recomputed from the records too, with the ``interval_method`` (seed, resamples)
the file records, and must equal its ``intervals`` block; a folder written before intervals existed
gets them computed here with the default seed and resamples, so every report shows them.

Which records: those written under ``config.hash`` (a folder can hold older runs' lines), restricted
to the run's selection (``scenes``, ``episodes``, ``limit``) in file order -- exactly the list, in the
order, that ``run`` and ``score`` aggregated, so even float sums come out bit-identical.

    run = read_input(Path("out/tara"))
    run.group("all").SR                      # 0.63 -- equal to aggregate(run.records)["results"]["all"]["SR"]
    run.records[0].episode_id, run.protocol  # ('farm_1', ('faithful', 'tara'))
    run.spans("all").SR.low                  # the 95% interval, as results.json's intervals.all.SR.low
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from taravln_local.data.load import INSTRUCTION_FIELDS, episode_sort_key
from taravln_local.data.selection import EpisodeSelection
from taravln_local.errors import UsageError
from taravln_local.outputs.layout import RESULTS_NAME, SAMPLES_NAME
from taravln_local.outputs.results import (GroupMetrics, GroupSpans, IntervalMethod, ResultsConfig, ResultsFileError,
                                           RunResults, interval_blocks)
from taravln_local.outputs.run_folder import RunFolder
from taravln_local.protocol.aggregate import COMPLEXITY_CHOICES, aggregate
from taravln_local.report.profile_check import plausible_profile
from taravln_local.report.record_check import plausible_records
from taravln_local.record import EpisodeRecord

log = logging.getLogger(__name__)
MAX_RESAMPLES = 100_000


@dataclass
class RunInput:
    """A checked input folder. ``name`` is filled in by :mod:`.names` once all inputs are known."""

    path: Path
    results: RunResults
    records: list[EpisodeRecord]
    name: str = ""
    by_id: dict[str, EpisodeRecord] = field(default_factory=dict, repr=False)
    intervals: dict[str, GroupSpans] = field(default_factory=dict, repr=False)  # per group, from the records

    def __post_init__(self) -> None:
        self.by_id = {r.episode_id: r for r in self.records}

    @property
    def config(self) -> ResultsConfig:
        return self.results.config

    def group(self, name: str) -> GroupMetrics | None:
        """One block of ``results`` (``all``, ``low``, ``high`` or a scene), or None."""
        return self.results.group(name)

    def spans(self, name: str) -> GroupSpans | None:
        """The 95% intervals of one group (recomputed from the records, equal to results.json's), or None."""
        return self.intervals.get(name)

    @property
    def interval_method(self) -> IntervalMethod:
        """How the intervals were made: the file's ``interval_method``, else the defaults they were made with."""
        return self.results.interval_method or IntervalMethod()

    @property
    def model_config(self) -> ResultsConfig:
        """The config that says what ran (models, translator, principles, label): the folder's own for a
        ``run``; for a ``score`` output, the config of the run it scored (``config.source.run_config``),
        or, for the authors' layout, only a label naming their runs folder."""
        if self.config.command != "score":
            return self.config
        source = self.config.source
        if source is not None and source.run_config is not None:
            return source.run_config
        return ResultsConfig(label=f"authors' runs/{(source.exp if source else None) or '?'}", model=None)

    @property
    def protocol(self) -> tuple[str | None, str | None]:
        return self.config.protocol, self.config.protocol_variant

    @property
    def instruction_field(self) -> str:
        """The info.json field the model read: ``instruction``, or an A2A-MI copy (``MIa`` ...); for a ``score``
        output its ``--instruction_field``, else its run's."""
        return self.config.instruction_field or self.model_config.instruction_field or "instruction"

    @property
    def dataset_path(self) -> str | None:
        return self.config.dataset_path


def select_records(by_id: dict[str, EpisodeRecord], config: ResultsConfig) -> list[EpisodeRecord]:
    """The records a run aggregated: its ``scenes`` / ``episodes`` / ``limit`` selection, in file order.

    ``limit`` takes the first N episodes in the dataset's order (:func:`episode_sort_key`, what
    ``discover_episodes`` sorts by); a finished run holds all of them, so ordering the records gives
    the same N without the dataset.
    """
    selection = EpisodeSelection.of(config.scenes, config.episodes, config.limit)
    keep = set(selection.choose(sorted(by_id, key=episode_sort_key)))
    return [r for r in by_id.values() if r.episode_id in keep]


def protocol_difference(config: ResultsConfig, records: list[EpisodeRecord]) -> str | None:
    """``config.protocol`` / ``protocol_variant`` against the protocol each record was scored under (a
    faithful folder relabelled corrected would be mixed into a corrected table), or None when they agree."""
    for record in records:
        for key in ("protocol", "protocol_variant"):
            own = getattr(record, key)
            if own is not None and own != getattr(config, key):
                return (f"config.{key}: {getattr(config, key)!r} in {RESULTS_NAME}, {own!r} in the record of "
                        f"{record.episode_id}")
    return None


def _same_number(written: Any, computed: Any) -> bool:
    """Equal numbers (an int and a float alike), NaN equal to NaN: a NaN BERTScore mean is the records' own."""
    if isinstance(written, bool) or isinstance(computed, bool) or not (
            isinstance(written, (int, float)) and isinstance(computed, (int, float))):
        return False
    return written == computed or (isinstance(written, float) and isinstance(computed, float)
                                   and math.isnan(written) and math.isnan(computed))


def first_difference(written: Any, computed: Any, where: str = "results") -> str | None:
    """``"results.all.SR: 0.5 in results.json, 0.4167 from the records"`` for the first unequal leaf, or None."""
    if isinstance(written, dict) and isinstance(computed, dict):
        for key in list(computed) + [k for k in written if k not in computed]:
            found = first_difference(written.get(key), computed.get(key), f"{where}.{key}")
            if found:
                return found
        return None
    if isinstance(written, (list, tuple)) and isinstance(computed, (list, tuple)) and len(written) == len(computed):
        for i, (a, b) in enumerate(zip(written, computed)):
            found = first_difference(a, b, f"{where}[{i}]")
            if found:
                return found
        return None
    if written == computed and type(written) is type(computed) or _same_number(written, computed):
        return None
    return f"{where}: {written!r} in {RESULTS_NAME}, {computed!r} from the records"


def read_input(path: Path) -> RunInput:
    """Read and check one folder; :class:`UsageError` (one line) when it cannot be used."""
    path = Path(path)
    if not path.is_dir():
        raise UsageError(f"--inputs {path}: not a folder")
    folder = RunFolder(path)
    try:
        results = folder.read_results()
    except ResultsFileError as exc:
        raise UsageError(f"--inputs {exc}") from None
    if not folder.has_records():
        raise UsageError(f"--inputs {path}: no {SAMPLES_NAME}; the report recomputes every number from it")
    config = results.config
    try:
        by_id = folder.records(config.hash)
    except OSError as exc:
        raise UsageError(f"--inputs {path}: {SAMPLES_NAME} cannot be read ({exc.strerror or exc})") from None
    records = select_records(by_id, config)
    complexity = config.complexity  # run's default when the file has none
    if complexity not in COMPLEXITY_CHOICES:
        raise UsageError(f"--inputs {path}: config.complexity {complexity!r} is not one of {COMPLEXITY_CHOICES}")
    try:
        plausible_records(records)  # before any mean: agreement alone lets a consistent hand edit through
    except UsageError as exc:
        raise UsageError(f"--inputs {path}: {SAMPLES_NAME}: {exc}") from None
    check_agreement(path, results, records, complexity)
    try:
        dropped = plausible_profile(results.profile)  # copied, not recomputed: what no run writes is unknown
    except UsageError as exc:
        raise UsageError(f"--inputs {path}: {RESULTS_NAME}: {exc}") from None
    if dropped:
        log.warning("--inputs %s: %s: profile values no run writes are shown as unknown: %s", path, RESULTS_NAME,
                    ", ".join(dropped[:6]) + (f" and {len(dropped) - 6} more" if len(dropped) > 6 else ""))
    return RunInput(path, results, records, intervals=checked_intervals(path, results, records, complexity))


def check_agreement(path: Path, results: RunResults, records: list[EpisodeRecord], complexity: str) -> None:
    """Refuse a folder whose ``results.json`` is not what its records aggregate to, or whose labels (the
    protocol and variant, ``unsplit``, ``n-samples.limit``) are not what its records and config say."""
    try:
        computed = aggregate(records, complexity)
    except (TypeError, ValueError, OverflowError) as exc:  # a hand-edited record: NE "far", ISR {} ...
        raise UsageError(f"--inputs {path}: {SAMPLES_NAME} holds values no run writes ({exc})") from None
    aborted = sum(1 for r in records if not r.ok)
    counts, config = results.n_samples, results.config
    diff = (first_difference(results.groups_json(), computed["results"])
            or first_difference(counts.effective, len(records) - aborted, "n-samples.effective")
            or first_difference(counts.aborted, aborted, "n-samples.aborted")
            or first_difference(results.complexity_source, computed["complexity_source"], "complexity_source")
            or first_difference(results.unsplit, computed["unsplit"], "unsplit")
            or first_difference(counts.limit, config.limit if config.command == "run" else None, "n-samples.limit")
            or protocol_difference(config, records))
    if diff:
        raise UsageError(f"--inputs {path}: {RESULTS_NAME} disagrees with {SAMPLES_NAME} ({diff}); "
                         "re-create it with `score --runs` on the folder")


def checked_intervals(path: Path, results: RunResults, records: list[EpisodeRecord],
                      complexity: str) -> dict[str, GroupSpans]:
    """The intervals of ``records`` made as ``interval_method`` says; refused when results.json's differ."""
    method = results.interval_method or IntervalMethod()
    if not 2 <= method.resamples <= MAX_RESAMPLES:  # a hand-edited file must not make the report draw for hours
        raise UsageError(f"--inputs {path}: interval_method.resamples is {method.resamples}; expected 2 to "
                         f"{MAX_RESAMPLES}")
    try:
        computed = interval_blocks(records, complexity, method.seed, method.resamples)["intervals"]
    except UsageError as exc:
        if results.intervals is None:  # an older file (no intervals) whose means hold a NaN: shown without them
            log.warning("--inputs %s: no 95%% intervals (%s)", path, exc)
            return {}
        raise UsageError(f"--inputs {path}: {exc}") from None
    if results.intervals is not None:
        written = {name: g.to_json() for name, g in results.intervals.items()}
        diff = first_difference(written, computed, "intervals")
        if diff:
            raise UsageError(f"--inputs {path}: {RESULTS_NAME} disagrees with {SAMPLES_NAME} ({diff}); "
                             "re-create it with `score --runs` on the folder")
    return {name: GroupSpans.from_json(g, f"intervals.{name}") for name, g in computed.items()}


def read_inputs(paths: list[Path]) -> list[RunInput]:
    """All inputs, each checked; the same folder twice is refused (it would be two rows of one run)."""
    seen: dict[Path, Path] = {}
    for p in paths:
        key = Path(p).resolve()
        if key in seen:
            raise UsageError(f"--inputs: {p} is given twice (as {seen[key]})")
        seen[key] = Path(p)
    if not paths:
        raise UsageError("--inputs: at least one output folder is needed")
    return [read_input(Path(p)) for p in paths]


#: config keys ``report --group_by`` splits the method tables by
GROUP_KEYS = ("instruction_field",)


def instruction_groups(runs: list[RunInput], group_by: str | None) -> list[tuple[str | None, list[RunInput]]]:
    """``[(None, runs)]`` when every run read one instruction field; else, with ``group_by`` set, one
    ``(field, runs)`` per field (instruction, MIa, MIn, MIv order; input order within one). Runs that read
    different instructions in one table without ``group_by`` are refused: a mistake-injected run is no rival
    of a clean one."""
    if group_by is not None and group_by not in GROUP_KEYS:
        raise UsageError(f"--group_by must be one of {', '.join(GROUP_KEYS)}; got {group_by!r}")
    by_field: dict[str, list[RunInput]] = {}
    for r in runs:
        by_field.setdefault(r.instruction_field, []).append(r)
    if len(by_field) == 1:
        return [(None, runs)]
    if group_by is None:
        listed = "; ".join(f"{f}: {', '.join(str(r.path) for r in rs)}" for f, rs in by_field.items())
        raise UsageError(f"--inputs mix instruction fields ({listed}); runs that read different instructions are "
                         "not comparable in one table -- pass --group_by instruction_field (a table per field) or "
                         "report them separately")
    order = {f: i for i, f in enumerate(INSTRUCTION_FIELDS)}
    return sorted(by_field.items(), key=lambda kv: order.get(kv[0], len(order)))


def comparable_key(run: RunInput) -> tuple[str | None, str | None, str | None]:
    """``(protocol, protocol_variant, dataset_path)``: runs with equal keys can share one table."""
    return (*run.protocol, run.dataset_path)


def check_comparable(runs: list[RunInput]) -> None:
    """One table holds one protocol, one protocol variant and one dataset; anything else is refused."""
    for i, what in enumerate(("protocols", "protocol variants", "datasets")):
        values = {}
        for r in runs:
            values.setdefault(comparable_key(r)[i], []).append(str(r.path))
        if len(values) > 1:
            listed = "; ".join(f"{v}: {', '.join(ps)}" for v, ps in values.items())
            raise UsageError(f"--inputs mix {what} ({listed}); numbers under different {what} are not "
                             "comparable in one table -- report them separately")
