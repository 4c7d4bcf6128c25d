"""The report's bar charts: ``ablation.png`` (the paper's Figure 3) and ``latency.png``.

Drawn with matplotlib's object API on the Agg canvas (``Figure`` + ``FigureCanvasAgg``): no pyplot
state, no display, no backend switch, so a report can be built in any process, a test included.
Every figure is written by :func:`save`, which draws all its text as written (no mathtext, no TeX).

- :func:`ablation_chart`: two panels, SR↑ and NE↓, one bar per principle set, the value on every
  bar, the translator-off baseline as a dashed line across each panel (Figure 3's "- - -").
- :func:`latency_chart`: per-call p50 per stage and variant (a bar, the p95 as a whisker) on a log
  axis with the paper's 0.8-2.5 s translation cost as a shaded band, and decisions per second.

    ablation_chart(tables.ablation_runs(runs), Path("report/ablation.png"))
    latency_chart(runs, Path("report/latency.png"))   # None when no run has a profile
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from taravln_local.errors import UsageError
from taravln_local.outputs.results import OVERALL, Profile, ResultsConfig
from taravln_local.outputs.table import PAPER_TRANSLATION_S
from taravln_local.report import names
from taravln_local.report.inputs import RunInput
from taravln_local.report.seed_rows import Row
from taravln_local.report.literal_text import save_literal
from taravln_local.report.tables import decisions_per_s
from taravln_local.stages import STAGES

DPI = 110
STAGE_COLORS = {"translate": "#4c72b0", "stl": "#55a868", "decide": "#c44e52"}
BASELINE_COLOR, PRINCIPLE_COLOR, ALL_COLOR = "#9e9e9e", "#7fa7d9", "#1f4e9c"


def require_matplotlib() -> None:
    """One line instead of an ImportError traceback, checked before a report writes anything."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise UsageError("report draws its charts with matplotlib, which is not installed: "
                         "pip install 'taravln_local[report]' (or pip install matplotlib)") from None


def new_figure(width: float, height: float) -> Any:
    """A figure on the Agg canvas (importing matplotlib here keeps ``report`` imports light)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save(fig: Any, path: Path) -> Path:
    """The one way a report figure is written: every text in it drawn as written (:mod:`.literal_text`)."""
    return save_literal(fig, path, DPI)


#: seconds per call as a reader says them, largest unit first: 1 s, 20 ms, 5 µs
_SECOND_UNITS = ((1.0, "s"), (1e-3, "ms"), (1e-6, "µs"), (1e-9, "ns"))


def seconds_text(value: float) -> str:
    """A tick on a seconds axis: ``0.2 s`` is ``200 ms``, ``3e-06`` is ``3 µs`` (at most 3 significant digits)."""
    for scale, unit in _SECOND_UNITS:
        if value >= scale * 0.999 or scale == _SECOND_UNITS[-1][0]:
            return f"{value / scale:.3g} {unit}"
    return f"{value:g} s"  # unreachable: the last unit takes everything


def count_text(value: float) -> str:
    """A tick on a rate axis: ``2``, ``50``, ``3k``, ``1.2M`` (at most 3 significant digits)."""
    for scale, suffix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if value >= scale * 0.999:
            return f"{value / scale:.3g}{suffix}"
    return f"{value:.3g}"


def readable_log_axis(axis: Any, text: Any) -> None:
    """Ticks on a log axis that never overlap: matplotlib labels its minor ticks (``2x10^0``, ``3x10^0``, ...)
    when the axis spans under about two decades, and they run into each other; here only 1-2-5 ticks (a narrow
    axis) or whole decades (a wide one, at most 8 labels) are labelled, as plain text (``200 ms``, ``5k``)."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    low, high = sorted(axis.get_view_interval())
    decades = math.log10(high / low) if low > 0 else 99.0
    subs = (1.0, 2.0, 5.0) if decades <= 3.0 else (1.0,)
    axis.set_major_locator(LogLocator(base=10, subs=subs, numticks=9))
    axis.set_minor_locator(LogLocator(base=10, subs=tuple(range(2, 10)), numticks=12) if decades <= 6 else
                           LogLocator(base=10, subs=(1.0,), numticks=12))
    axis.set_major_formatter(FuncFormatter(lambda v, _pos: text(v)))
    axis.set_minor_formatter(NullFormatter())


def short_principle_label(config: ResultsConfig) -> str:
    """An x tick: ``Baseline``, ``+IR``, ``+IR+ER``, ``All five``."""
    kind = names.principle_set_name(config)
    if kind == names.BASELINE:
        return "Baseline"
    if kind == names.ALL_PRINCIPLES:
        return "All five"
    return "".join(f"+{p}" for p in names.principle_list(config)) or "none"


def ablation_chart(rows: list[Row], path: Path) -> Path:
    """Figure 3: SR and NE per principle set; ``rows`` in table order (baseline first)."""
    ticks = [short_principle_label(r.model_config) for r in rows]
    ticks = [t if ticks.count(t) == 1 else f"{t}\n{r.name}" for t, r in zip(ticks, rows)]
    kinds = [names.principle_set_name(r.model_config) for r in rows]
    baseline = next((r for r, k in zip(rows, kinds) if k == names.BASELINE), None)
    colors = [{names.BASELINE: BASELINE_COLOR, names.ALL_PRINCIPLES: ALL_COLOR}.get(k, PRINCIPLE_COLOR) for k in kinds]
    fig = new_figure(max(7.5, 1.3 * len(rows) + 2.5), 3.8)
    axes = fig.subplots(1, 2)
    for ax, (key, title, ylabel) in zip(axes, (("SR", "Success Rate ↑", "SR"),
                                               ("NE", "Navigation Error ↓", "NE (m)"))):
        values = [_all_metric(r, key) for r in rows]
        heights = [v if v is not None else 0.0 for v in values]
        bars = ax.bar(range(len(rows)), heights, color=colors, edgecolor="#333333", linewidth=0.6, width=0.7)
        for bar, v in zip(bars, values):
            ax.annotate("n/a" if v is None else f"{v:.2f}", (bar.get_x() + bar.get_width() / 2, bar.get_height()),
                        xytext=(0, 2), textcoords="offset points", ha="center", va="bottom", fontsize=8)
        top = max(heights, default=0.0)
        ax.set_ylim(0, max(1.0, top) * 1.15 if key == "SR" else (top * 1.2 if top > 0 else 1.0))
        base = _all_metric(baseline, key) if baseline is not None else None
        if base is not None:
            ax.axhline(base, color="#333333", linestyle="--", linewidth=1.0, zorder=3)
        ax.set_xticks(range(len(rows)), ticks, fontsize=8, rotation=30 if len(rows) > 6 else 0,
                      ha="right" if len(rows) > 6 else "center")
        ax.set_title(title, fontsize=10)
        ax.set_ylabel(ylabel, fontsize=9)
        ax.tick_params(axis="y", labelsize=8)
        ax.spines[["top", "right"]].set_visible(False)
    if baseline is None:
        fig.suptitle("no translator-off run among the inputs: no baseline line", fontsize=9)
    else:
        from matplotlib.lines import Line2D

        fig.legend(handles=[Line2D([], [], color="#333333", linestyle="--", label="baseline (translator off)")],
                   loc="outside lower center", fontsize=8, frameon=False)
    return save(fig, path)


def _all_metric(run: Row, key: str) -> float | None:
    """SR or NE over the whole set, None when the run has no such number."""
    g = run.group(OVERALL)
    return getattr(g, key) if g is not None else None


def _latency_rows(runs: list[RunInput]) -> list[tuple[str, Profile]]:
    return [(r.name, r.results.profile) for r in runs if r.results.profile is not None]


def _stage_p50_p95(profile: Profile, stage: str) -> tuple[float, float] | None:
    """A stage's per-call p50 and p95 (p95 never below p50), None without calls or a p50."""
    st = profile.stage(stage)
    if st is None or not st.calls or not st.latency_s.p50:
        return None
    p50 = st.latency_s.p50
    return p50, max(st.latency_s.p95 or p50, p50)


def latency_chart(runs: list[RunInput], path: Path) -> Path | None:
    """Per-call latency per stage (log axis, the paper's band) and decisions/s; None without profiles."""
    rows = _latency_rows(runs)
    if not rows:
        return None
    height = max(3.0, 0.62 * len(rows) * len(STAGES) / 2 + 1.6)
    fig = new_figure(11.0, height)
    left, right = fig.subplots(1, 2, width_ratios=[2.2, 1], sharey=True)
    bar_h = 0.8 / len(STAGES)
    lo, hi = PAPER_TRANSLATION_S
    left.axvspan(lo, hi, color="#f2c14e", alpha=0.35, label=f"paper: API translator {lo}-{hi} s")
    smallest = []
    for s_i, stage in enumerate(STAGES):
        ys, p50s, p95s = [], [], []
        for r_i, (_, prof) in enumerate(rows):
            spread = _stage_p50_p95(prof, stage)
            if spread is not None:
                ys.append(r_i + (s_i - (len(STAGES) - 1) / 2) * bar_h)
                p50s.append(spread[0])
                p95s.append(spread[1])
        for r_i, (_, prof) in enumerate(rows):
            st = prof.stage(stage)
            if st is None or not st.calls:
                left.annotate(f"no {stage} calls", (0, r_i + (s_i - (len(STAGES) - 1) / 2) * bar_h),
                              xycoords=("axes fraction", "data"), xytext=(4, 0), textcoords="offset points",
                              va="center", fontsize=7, color="#888888", style="italic")
        if not ys:
            continue
        smallest += p50s
        left.barh(ys, p50s, height=bar_h * 0.9, color=STAGE_COLORS[stage], label=f"{stage} p50 (whisker: p95)",
                  xerr=[[0] * len(p50s), [b - a for a, b in zip(p50s, p95s)]],
                  error_kw={"elinewidth": 0.8, "capsize": 2, "ecolor": "#333333"})
    left.set_xscale("log")
    if smallest:
        left.set_xlim(min(smallest + [lo]) / 3, max(hi * 3, max(smallest) * 3))
    readable_log_axis(left.xaxis, seconds_text)
    left.set_xlabel("seconds per call (log scale)", fontsize=9)
    left.set_yticks(range(len(rows)), [n for n, _ in rows], fontsize=8)
    left.invert_yaxis()
    fig.legend(*left.get_legend_handles_labels(), loc="outside upper center", ncols=4, fontsize=8, frameon=False)
    left.set_title("Latency per call, by stage", fontsize=10)
    rates = [decisions_per_s(prof) for _, prof in rows]
    right.barh(range(len(rows)), [v or 0 for v in rates], height=0.5, color=STAGE_COLORS["decide"])
    for y, v in enumerate(rates):
        text = "n/a" if v is None else f"{v:,.0f}" if v >= 100 else f"{v:.3g}"
        right.annotate(text, (v or 0, y), xytext=(3, 0), textcoords="offset points", va="center", fontsize=8)
    if any(rates):
        right.set_xscale("log")
        positive = [v for v in rates if v]
        right.set_xlim(min(positive) / 3, max(positive) * 8)
        readable_log_axis(right.xaxis, count_text)
    right.set_xlabel("decisions per second (log scale)", fontsize=9)
    right.set_title("Navigator throughput", fontsize=10)
    for ax in (left, right):
        ax.tick_params(axis="x", labelsize=8)
        ax.spines[["top", "right"]].set_visible(False)
    return save(fig, path)
