"""The paired table: every other input against one baseline row, over the same episodes (issue 20, item 5).

Why a table of its own: Table 1 puts runs side by side, but two runs on the same episodes are paired
data, and the honest question is "how many episodes did B solve that the baseline did not, and is
ΔSR's interval clear of 0?". Each row is :func:`~taravln_local.protocol.paired.compare_runs` of one
input against the baseline: ΔSR, ΔNE, ΔISR (run minus baseline) with paired-bootstrap 95% intervals,
:data:`~.table_model.ZERO_MARK` after an interval that includes 0, SR's discordant counts and the
exact McNemar p.

The baseline is ``--baseline LABEL`` (a run's name as the report shows it, its folder as given, or the
folder's name), else the first input. An input over a different episode set than the baseline is
refused for this table with one line (in the table's notes, on the page and on stderr), never matched
on the common episodes; the rest of the report is written as usual. So is a pair holding an SR other
than 0 / 1 or a NaN NE or ISR count (:class:`~taravln_local.protocol.intervals.NonFiniteValue`; ``report``
refuses such a folder when it reads it, so only a caller of its own gets here) -- never a traceback
after Table 1 was written. A NaN BERTScore is no obstacle: no Δ is made of it.

    baseline = pick_baseline(runs, "T-araVLN (oracle)")
    table, refused = paired_table(runs, baseline)   # table is None when no input could be paired
"""

from __future__ import annotations

import logging
from typing import Any

from taravln_local.errors import UsageError
from taravln_local.protocol.intervals import NonFiniteValue
from taravln_local.protocol.paired import EpisodeSetMismatch, PairedComparison, compare_runs
from taravln_local.report.inputs import RunInput
from taravln_local.report.sampling_text import sampling_text
from taravln_local.report.table_model import ZERO_MARK, Column, IntervalCell, Table
from taravln_local.report.tables import CSV_ONLY, dataset_text, protocol_text

log = logging.getLogger(__name__)
NAME = "table_paired"
TITLE = "Paired comparison against the baseline"
DELTAS = (("SR", ".3f"), ("NE", ".3f"), ("ISR", ".3f"))  # Δ of each, B minus the baseline
SHOWN = frozenset({"md", "html", "tex"})  # an interval cell: the CSV has its bounds as numbers instead


def pick_baseline(runs: list[RunInput], label: str | None) -> RunInput:
    """The run named ``label`` (its report name, its folder as given, or the folder's name); the first when None."""
    if label is None:
        return runs[0]
    for how in (lambda r: r.name, lambda r: str(r.path), lambda r: r.path.name):
        found = [r for r in runs if how(r) == label]
        if len(found) == 1:
            return found[0]
    raise UsageError(f"--baseline {label!r} names no single input; the inputs are: "
                     + "; ".join(f"{r.name} ({r.path})" for r in runs))


def _columns() -> list[Column]:
    cols = [Column("method", "Run"), Column("folder", "folder", forms=CSV_ONLY), Column("n", "n", fmt="d")]
    for metric, fmt in DELTAS:
        cols += [Column(f"{metric}_delta", f"Δ{metric}", fmt=f"+{fmt}"),
                 Column(f"{metric}_delta_low", f"Δ{metric} low", forms=CSV_ONLY),
                 Column(f"{metric}_delta_high", f"Δ{metric} high", forms=CSV_ONLY),
                 Column(f"{metric}_delta_includes_zero", f"Δ{metric} includes 0", forms=CSV_ONLY),
                 Column(f"{metric}_delta_ci", f"Δ{metric} 95% CI", fmt=fmt, forms=SHOWN, beside=f"{metric}_delta")]
    return cols + [Column("only_baseline", "only baseline solved", fmt="d"),
                   Column("only_run", "only run solved", fmt="d"),
                   Column("mcnemar_p", "McNemar p", fmt=".3g"),
                   Column("excluded", "aborted in either", fmt="d")]


def _row(run: RunInput, c: PairedComparison) -> list[Any]:
    row: list[Any] = [run.name, str(run.path), c.n]
    for metric, _ in DELTAS:
        d = getattr(c, metric)
        if d is None:
            row += [None] * 5
        else:
            row += [d.point, d.low, d.high, d.includes_zero, IntervalCell(d.low, d.high, mark_zero=True)]
    return row + [c.only_a, c.only_b, c.mcnemar_p, c.excluded]


def paired_table(runs: list[RunInput], baseline: RunInput) -> tuple[Table | None, list[str]]:
    """The table of every other input against ``baseline`` (None when none could be paired), and one line
    per input refused for it (logged on stderr too)."""
    method = baseline.interval_method
    rows, refused = [], []
    for run in runs:
        if run is baseline:
            continue
        try:
            rows.append(_row(run, compare_runs(baseline.records, run.records, method.seed, method.resamples)))
        except (EpisodeSetMismatch, NonFiniteValue) as exc:
            refused.append(f"{run.name} (B) against the baseline {baseline.name} (A): {exc}")
            log.warning(refused[-1])
    if not rows:
        return None, refused
    caption = (f"Each run against the baseline {baseline.name} over the episodes both scored "
               f"(Δ = run minus baseline; NE lower is better); {protocol_text(runs)}; {dataset_text(runs)}; "
               f"{sampling_text(runs)}. "
               f"95% intervals by a paired percentile bootstrap over episodes ({method.resamples} resamples, "
               f"seed {method.seed}); {ZERO_MARK}: the interval includes 0, no difference told apart from none. "
               "SR's discordant episodes (only the baseline solved / only the run solved) and the exact two-sided "
               "McNemar p (binomial, 1/2); episodes aborted in either run are in no Δ.")
    return Table(NAME, TITLE, _columns(), rows, caption, list(refused)), refused
