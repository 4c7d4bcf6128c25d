"""The report's tables, in the paper's layouts, built from checked inputs (:mod:`.inputs`).

- :func:`comparison_table` -- Table 1: a row per method; column groups A2A (low), A2A (high), A2A,
  each SR↑ NE↓ (ISR↑ and BERTScore where any run has them); the caption says the protocol, n per
  group and the aborted episodes.
- :func:`ablation_table` -- Table 2: SR↑ NE↓ BERTScore over the whole set, a row per principle set,
  the translator-off baseline first and all five principles last.
- :func:`per_scene_table` -- SR↑ NE↓ per scene, a row per method.
- :func:`latency_table` -- per-stage p50 / p95 per call and decisions per second, from ``profile``.

Every number is the one in ``results.json`` (which :func:`~.inputs.read_input` checked against the
records); nothing here computes a metric. Beside each point the Markdown and HTML forms give its 95%
interval (``[0.606, 0.654]``, the printed table's form) and the CSV its bounds (``all_SR_low``,
``all_SR_high``); LaTeX keeps the paper's layout, points only.

    runs = read_inputs([Path("out/random"), Path("out/tara")]); assign_names(runs)
    to_markdown(comparison_table(runs))
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any, Sequence

from taravln_local.data.episode import SCENES
from taravln_local.data.load import INSTRUCTION_FIELDS
from taravln_local.outputs.results import Profile, StageProfile
from taravln_local.outputs.table import PAPER_TRANSLATION_S, method_text
from taravln_local.protocol.revisions import ALL_WRONG, REVISIONS, revision
from taravln_local.report import names
from taravln_local.report.inputs import RunInput
from taravln_local.report.sampling_text import sampling_text
from taravln_local.report.seed_rows import Row, SeedRow, all_seeds, fold_seeds, seeds_text
from taravln_local.report.table_model import Column, IntervalCell, Table
from taravln_local.stages import STAGES

TARA = revision("tara")

SPLITS = (("low", "A2A (low)"), ("high", "A2A (high)"), ("all", "A2A"))
# key in results -> (header, better, Markdown format, LaTeX format)
METRICS = {"SR": ("SR", "max", ".3f", ".2f"), "NE": ("NE", "min", ".3f", ".2f"),
           "ISR": ("ISR", "max", ".3f", ".2f"), "bertscore_f1": ("BERTScr.", None, ".4f", ".4f"),
           "bertscore_f1_clean": ("BERTScore (clean)", None, ".4f", ".4f"),
           "bertscore_f1_mistaken": ("BERTScore (mistaken)", None, ".4f", ".4f")}
CLEAN_NOTE = ("BERTScore (clean): an A2A-MI run's translation (or repaired instruction) against the clean "
              "instruction, where the model read a mistake-injected one (--instruction_field).")
CSV_ONLY = frozenset({"csv"})
NOT_TEX = frozenset({"md", "csv", "html"})
SHOWN_NOT_TEX = frozenset({"md", "html"})  # an interval cell: the CSV has its bounds as numbers instead


def assign_names(runs: list[RunInput]) -> None:
    """Give every run its display name (``config.label`` or one made from the config; distinct)."""
    for run, name in zip(runs, names.unique_names([r.model_config for r in runs], [r.path.name for r in runs])):
        run.name = name


def _metric(run: Row, group: str, key: str) -> object:
    """One number of one group (a :data:`METRICS` key, ``n`` or ``aborted``), None when the group is absent."""
    g = run.group(group)
    return getattr(g, key) if g is not None else None


def _metrics_present(runs: Sequence[Row], groups: list[str]) -> list[str]:
    """SR and NE always; ISR, BERTScore and BERTScore (clean) only when some run has a value for them in some
    group."""
    out = ["SR", "NE"]
    for key in ("ISR", "bertscore_f1", "bertscore_f1_clean"):
        if any(_metric(r, g, key) is not None for r in runs for g in groups):
            out.append(key)
    return out


def _metric_columns(prefix: str, group: str | None, metrics: list[str],
                    headers: dict[str, str] | None = None, seeds: list[int] | None = None) -> list[Column]:
    """A column per metric (``headers`` overrides :data:`METRICS`' header of some), each followed by its
    interval's bounds (CSV); then each metric's 95% interval (Markdown: after the points, so the points
    keep the paper's layout; HTML: in the point's cell; LaTeX shows the points alone); with ``seeds`` (some row folds repeats,
    :mod:`.seed_rows`) each metric's min-max across seeds and its per-seed numbers (CSV); then n and aborted."""
    cols, intervals, spreads = [], [], []
    for m in metrics:
        header, better, fmt, tex_fmt = METRICS[m]
        header = (headers or {}).get(m, header)
        cols += [Column(f"{prefix}_{m}", header, group, better, fmt, tex_fmt),
                 Column(f"{prefix}_{m}_low", f"{header} low", group, forms=CSV_ONLY),
                 Column(f"{prefix}_{m}_high", f"{header} high", group, forms=CSV_ONLY)]
        intervals.append(Column(f"{prefix}_{m}_ci", f"{header} 95% CI", group, fmt=fmt, forms=SHOWN_NOT_TEX,
                                beside=f"{prefix}_{m}"))
        if seeds:
            spreads += [Column(f"{prefix}_{m}_seeds", f"{header} seeds", group, fmt=fmt, forms=SHOWN_NOT_TEX),
                        Column(f"{prefix}_{m}_seed_min", f"{header} seed min", group, forms=CSV_ONLY),
                        Column(f"{prefix}_{m}_seed_max", f"{header} seed max", group, forms=CSV_ONLY)]
            spreads += [Column(f"{prefix}_{m}_seed_{k}", f"{header} seed {k}", group, forms=CSV_ONLY) for k in seeds]
    return cols + intervals + spreads + [Column(f"{prefix}_n", "n", group, forms=CSV_ONLY),
                                         Column(f"{prefix}_aborted", "aborted", group, forms=CSV_ONLY)]


def _metric_cells(run: Row, group: str, metrics: list[str], seeds: list[int] | None = None) -> list[Any]:
    """The cells of :func:`_metric_columns`: points with their bounds, the intervals, the seeds' spread and
    numbers (with ``seeds``), n and aborted."""
    points: list[Any] = []
    intervals: list[IntervalCell | None] = []
    for m in metrics:
        spans = run.spans(group)
        span = spans.metric(m) if spans is not None else None
        bounded = span is not None and span.low is not None and span.high is not None
        points += [_metric(run, group, m), span.low if bounded else None, span.high if bounded else None]
        intervals.append(IntervalCell(span.low, span.high) if bounded else None)
    spreads = [cell for m in metrics for cell in _seed_cells(run, group, m, seeds)] if seeds else []
    return points + intervals + spreads + [_metric(run, group, "n"), _metric(run, group, "aborted")]


def _seed_cells(run: Row, group: str, metric: str, seeds: list[int]) -> list[Any]:
    """The spread (an interval-like cell), its bounds, and one number per seed; empty cells for a plain run."""
    if not isinstance(run, SeedRow):
        return [None] * (3 + len(seeds))
    spread = run.spread(group, metric)
    by_seed = dict(zip(run.seeds, run.per_seed(group, metric)))
    lead = [IntervalCell(*spread), *spread] if spread is not None else [None, None, None]
    return lead + [by_seed.get(k) for k in seeds]


def interval_text(runs: Sequence[Row]) -> str:
    """How the intervals were made (one phrase when every run made them alike, else per run)."""
    methods = {method_text(r.interval_method) for r in runs}
    how = next(iter(methods)) if len(methods) == 1 else "; ".join(f"{r.name}: {method_text(r.interval_method)}"
                                                                   for r in runs)
    return f"95% intervals (in the Markdown, HTML and CSV forms): {how}"


# --------------------------------------------------------------------------------------- captions
def protocol_text(runs: Sequence[Row]) -> str:
    """``protocol faithful, variant tara (evaluation from 4.0 s)`` -- one for all runs (checked before).

    A revision whose window or SR threshold is not T-araVLN's says so too (docs/evaluator.md §5):
    ``variant agrivln-2025 (evaluation from 0.0 s, 2 s window all wrong, SR under 3 m)``."""
    protocol, variant = runs[0].protocol
    rev = REVISIONS.get(variant)
    if rev is None:
        return f"protocol {protocol}, variant {variant}"
    rules = [f"evaluation from {rev.start:.1f} s"]
    if (rev.window, rev.rule) != (TARA.window, TARA.rule):
        rules.append(f"{rev.window:g} s window {'all wrong' if rev.rule == ALL_WRONG else 'accuracy < 0.5'}")
    if rev.sr_threshold != TARA.sr_threshold:
        rules.append(f"SR under {rev.sr_threshold:g} m")
    return f"protocol {protocol}, variant {variant} ({', '.join(rules)})"


def dataset_text(runs: Sequence[Row]) -> str:
    path = runs[0].dataset_path
    return f"dataset {Path(path).name}" if path else "dataset unknown"


def split_text(runs: Sequence[Row]) -> str:
    sources = {r.results.complexity_source for r in runs}
    words = {"label": "the labelled subtask count", "stl": "each run's subtask list (STL) length",
             "mixed": "the labelled count where present, else the STL length", "none": "nothing (no counts)"}
    if len(sources) == 1:
        return f"low = 2 subtasks, high = 3 or more, by {words.get(next(iter(sources)), 'an unknown count')}"
    return ("low = 2 subtasks, high = 3 or more, by " + "; ".join(
        f"{r.name}: {words.get(r.results.complexity_source or '', '?')}" for r in runs))


def counts_text(runs: Sequence[Row], groups: list[str], labels: list[str]) -> str:
    """n per group (once when all runs agree) and every aborted episode count that is not zero."""
    ns = {tuple(_metric(r, g, "n") for g in groups) for r in runs}
    head = " / ".join(labels)
    if len(ns) == 1:
        n_part = f"scored episodes n ({head}): {' / '.join(str(v) for v in next(iter(ns)))}"
    else:
        n_part = f"scored episodes n ({head}): " + "; ".join(
            f"{r.name} {' / '.join(str(_metric(r, g, 'n')) for g in groups)}" for r in runs)
    aborted = [(r.name, [_metric(r, g, "aborted") or 0 for g in groups]) for r in runs]
    hit = [(name, a) for name, a in aborted if any(a)]
    if not hit:
        a_part = "aborted episodes: none"
    else:
        a_part = f"aborted episodes ({head}): " + "; ".join(f"{name} {' / '.join(map(str, a))}" for name, a in hit)
    unsplit = [(r.name, r.results.unsplit) for r in runs if r.results.unsplit]
    if unsplit and ("low" in groups or "high" in groups):
        a_part += ("; in neither low nor high (no subtask count, aborted ones included): "
                   + "; ".join(f"{name} {n}" for name, n in unsplit))
    return f"{n_part}; {a_part}"


def coverage_notes(runs: Sequence[Row]) -> list[str]:
    """Warnings a reader must see: limited runs, runs over different episode sets."""
    notes = []
    limited = [r.name for r in runs if r.results.n_samples.limit]
    if limited:
        notes.append(f"LIMITED runs (--limit, not comparable to the paper): {', '.join(limited)}")
    sets = {frozenset(r.by_id) for r in runs}
    if len(sets) > 1:
        notes.append("the runs cover different episodes: "
                     + "; ".join(f"{r.name} {len(r.records)}" for r in runs))
    return notes


# ----------------------------------------------------------------------------------------- tables
def comparison_table(runs: list[RunInput]) -> Table:
    """Table 1's layout: # | Method | LLM for T. | (low | high | all) x (SR NE [ISR] [BERTScr.])."""
    groups = [g for g, _ in SPLITS]  # low, high, all
    folded = fold_seeds(runs)
    metrics, seeds = _metrics_present(folded, groups), all_seeds(folded)
    columns = [Column("index", "#"), Column("method", "Method"), Column("llm", "LLM for T."),
               Column("navigator", "Navigator", forms=NOT_TEX), Column("folder", "folder", forms=CSV_ONLY)]
    columns += [Column("seeds", "seeds", forms=NOT_TEX)] if seeds else []
    for key, title in SPLITS:
        columns += _metric_columns(key, title, metrics, seeds=seeds)
    rows = []
    for i, r in enumerate(folded, 1):
        row: list[Any] = [i, r.name, names.translator_llm(r.model_config) or "-",
                          names.navigator_vlm(r.model_config) or "-", str(r.path)]
        row += [_seeds_cell(r)] if seeds else []
        for key, _ in SPLITS:
            row += _metric_cells(r, key, metrics, seeds)
        rows.append(row)
    caption = (f"Comparison on the low-complexity portion, the high-complexity portion and the whole of the "
               f"{dataset_text(folded)} ({split_text(folded)}); {protocol_text(folded)}; "
               f"{counts_text(folded, ['low', 'high', 'all'], ['low', 'high', 'all'])}; "
               f"{_tail_text(folded)}.")
    notes = ["↑ and ↓: higher and lower is better; BERTScore is not ranked: it shows how much the translator "
             "rewrote, not how well."]
    if "bertscore_f1_clean" in metrics:
        notes.append(CLEAN_NOTE)
    return Table("table_comparison", "Table 1 -- comparison", columns, rows, caption,
                 coverage_notes(folded) + notes)


def _seeds_cell(row: Row) -> str | None:
    """The seeds a folded row averages, space-separated (``0 1 2``); None for a run of its own."""
    return " ".join(map(str, row.seeds)) if isinstance(row, SeedRow) else None


def _tail_text(rows: Sequence[Row]) -> str:
    """The caption's last phrases: how each row decoded, the intervals, and the folded seeds where some row has them."""
    return "; ".join(t for t in (sampling_text(rows), interval_text(rows), seeds_text(list(rows))) if t)


def ablation_runs(runs: list[RunInput]) -> list[Row]:
    """The runs of Table 2 (no policies), baseline first, in principle order; [] when there is no ablation.

    An ablation needs two different principle sets among the language-model runs (the translator off
    counts as the empty set): a translator-off run beside a translator-on one, or principle variants.
    """
    lm = [r for r in fold_seeds(runs) if not names.is_policy(r.model_config)]
    sets = {names.principle_set_name(r.model_config) for r in lm}
    if len(sets) < 2:
        return []
    return sorted(lm, key=lambda r: names.principle_order(r.model_config))  # stable: input order within a set


def ablation_labels(rows: list[Row]) -> list[str]:
    """Row names: the principle set, with the run's name where two rows share a set."""
    sets = [names.principle_set_name(r.model_config) for r in rows]
    return [s if sets.count(s) == 1 else f"{s} -- {r.name}" for s, r in zip(sets, rows)]


def ablation_table(rows_in: list[Row]) -> Table:
    """Table 2 over :func:`ablation_runs`' rows (computed once by the caller, who also charts them)."""
    metrics, seeds = ["SR", "NE", "bertscore_f1"], all_seeds(rows_in)
    if any(_metric(r, "all", "bertscore_f1_clean") is not None for r in rows_in):
        metrics.append("bertscore_f1_clean")
    columns = [Column("index", "#"), Column("principles", "Translation Principle"),
               Column("method", "Run", forms=NOT_TEX), Column("folder", "folder", forms=CSV_ONLY)]
    columns += [Column("seeds", "seeds", forms=NOT_TEX)] if seeds else []
    columns += _metric_columns("all", None, metrics, headers={"bertscore_f1": "BERTScore"}, seeds=seeds)
    rows = [[i, label, r.name, str(r.path)] + ([_seeds_cell(r)] if seeds else []) + _metric_cells(r, "all", metrics, seeds)
            for i, (r, label) in enumerate(zip(rows_in, ablation_labels(rows_in)), 1)]
    caption = (f"Ablation of the translation principles on the whole of the {dataset_text(rows_in)}; "
               f"{protocol_text(rows_in)}; {counts_text(rows_in, ['all'], ['all'])}; {_tail_text(rows_in)}. "
               "'+' adds one principle to the baseline (the translator off).")
    return Table("table_ablation", "Table 2 -- translation principles", columns, rows, caption,
                 coverage_notes(rows_in))


REPAIR_METRICS = ["bertscore_f1_mistaken", "bertscore_f1_clean", "SR"]
REPAIR_HEADERS = {"bertscore_f1_mistaken": "BERTScore mistaken vs clean",
                  "bertscore_f1_clean": "BERTScore translated vs clean"}


def repair_rows(runs: list[RunInput]) -> list[Row]:
    """The rows of the repair table: the runs that read an A2A-MI field, by field (``MIa``, ``MIn``, ``MIv``)
    and in input order within one; [] when none did."""
    order = {f: i for i, f in enumerate(INSTRUCTION_FIELDS)}
    rows = [r for r in fold_seeds(runs) if r.instruction_field != "instruction"]
    return sorted(rows, key=lambda r: order.get(r.instruction_field, len(order)))  # stable


def repair_table(rows_in: list[Row]) -> Table:
    """Per mistake class (the instruction field read): the mistaken instruction's BERTScore against the clean
    one, the translation's (or the repaired instruction's) against the clean one, and SR; nothing ranked."""
    seeds = all_seeds(rows_in)
    columns = [Column("index", "#"), Column("instruction_field", "Mistake"), Column("method", "Run"),
               Column("folder", "folder", forms=CSV_ONLY)]
    columns += [Column("seeds", "seeds", forms=NOT_TEX)] if seeds else []
    # rows of different mistake classes are no rivals: no column is ranked (no arrows, no bold)
    columns += [replace(c, better=None) for c in _metric_columns("all", None, REPAIR_METRICS,
                                                                 headers=REPAIR_HEADERS, seeds=seeds)]
    rows = [[i, r.instruction_field, r.name, str(r.path)] + ([_seeds_cell(r)] if seeds else [])
            + _metric_cells(r, "all", REPAIR_METRICS, seeds) for i, r in enumerate(rows_in, 1)]
    caption = (f"Per A2A-MI mistake class (the instruction field each run read; the class each field carries: "
               f"docs/evaluator.md §5.2) on the whole of the {dataset_text(rows_in)}: BERTScore F1 of the "
               "mistake-injected instruction against the clean one (what the mistake costs before any repair), of "
               "the run's translation or repaired instruction against the clean one (above the first: the run gave "
               f"back part of what the mistake took), and SR; {protocol_text(rows_in)}; "
               f"{counts_text(rows_in, ['all'], ['all'])}; {_tail_text(rows_in)}. A run that scored no BERTScore "
               "(the translator off, --bertscore off) shows '-'; nothing is ranked across mistake classes.")
    return Table("table_repair", "Repair of A2A-MI mistakes", columns, rows, caption, coverage_notes(rows_in))


def scenes_of(runs: Sequence[Row]) -> list[str]:
    present = {k for r in runs for k in r.results.scene_names()}
    return [s for s in SCENES if s in present] + sorted(present - set(SCENES))


def per_scene_table(runs: list[RunInput]) -> Table:
    folded = fold_seeds(runs)
    scenes, seeds = scenes_of(folded), all_seeds(folded)
    columns = [Column("method", "Method")]
    for s in scenes:
        columns += _metric_columns(s, s, ["SR", "NE"], seeds=seeds)
    rows = []
    for r in folded:
        row: list[Any] = [r.name]
        for s in scenes:
            row += _metric_cells(r, s, ["SR", "NE"], seeds)
        rows.append(row)
    caption = f"SR↑ and NE↓ per scene; {protocol_text(folded)}; {dataset_text(folded)}; {_tail_text(folded)}."
    return Table("per_scene", "Per scene", columns, rows, caption, coverage_notes(folded))


def decisions_per_s(profile: Profile | None) -> float | None:
    """Navigator decisions per second of decide-batch time (what a deployment's control loop gets)."""
    decide = profile.decide if profile is not None else None
    if decide is None or not decide.calls or not decide.batch_seconds:
        return None
    return decide.calls / decide.batch_seconds


def _latency_cells(st: StageProfile | None) -> list[Any]:
    """calls, p50, p95 (only when there were calls) and the latency kind of one stage."""
    if st is None:
        return [None, None, None, None]
    lat = st.latency_s
    return [st.calls, lat.p50 if st.calls else None, lat.p95 if st.calls else None, st.latency_kind]


def latency_table(runs: list[RunInput]) -> Table:
    columns = [Column("method", "Method")]
    for stage in STAGES:
        columns += [Column(f"{stage}_calls", "calls", stage, fmt="d"),
                    Column(f"{stage}_p50_s", "p50 s", stage, fmt=".3g"),
                    Column(f"{stage}_p95_s", "p95 s", stage, fmt=".3g"),
                    Column(f"{stage}_latency_kind", "kind", stage, forms=CSV_ONLY)]
    columns += [Column("decisions_per_s", "decisions/s", fmt=",.1f"), Column("wall_s", "wall s", fmt=".3g"),
                Column("device", "device")]
    rows, missing = [], []
    for r in runs:
        profile = r.results.profile
        if profile is None:
            missing.append(r.name)
        row: list[Any] = [r.name]
        for stage in STAGES:
            row += _latency_cells(profile.stage(stage) if profile is not None else None)
        row += [decisions_per_s(profile), profile.wall_s if profile else None, profile.device if profile else None]
        rows.append(row)
    lo, hi = PAPER_TRANSLATION_S
    caption = (f"Seconds per call (p50 / p95) per stage and navigator decisions per second of decide time. "
               f"A batched backend's per-call time is its batch's wall time shared out (kind 'amortized' in the "
               f"CSV); a server's is measured per request. The paper's API translator took {lo}-{hi} s per "
               "instruction. Copied from each results.json's profile (timings cannot be recomputed from the "
               "records); a value no run writes is shown as unknown (-).")
    notes = [f"no profile (folders written by `score`, not `run`): {', '.join(missing)}"] if missing else []
    return Table("latency", "Latency", columns, rows, caption, notes)
